"""Each stage of the closed loop on its own: events, allocation, measurement, estimation, recording, planning, moving.

The stages are called directly on small states built here, and checked against what they
must do by an independent route (brute force over combinations, the models' own functions,
plain arithmetic), not against the loop that composes them (``tests/test_golden.py`` does
that).
"""

from __future__ import annotations

import logging
import math

import casadi as ca
import numpy as np
import pytest

from helpers import PAPER_NOISE, close_scenario
from models import hybrid_fim, predict
from planner import MyopicPlanner, permissible_combinations
from planner.closed_loop import stages
from planner.closed_loop.faults import EventSchedule, Faults
from planner.closed_loop.recorder import Recorder, info_stats
from planner.closed_loop.state import LoopState, TeamState
from planner.scenario.events import GpsNoise, MeasurementOutlier, SensorDropout, UavLost
from planner.scenario.layout import layout_of
from planner.steering.safety import SafetyLayer


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def _loop(scenario, planner=None):
    layout = layout_of(scenario)
    teams = [TeamState.start(t, sl, scenario.noise, "l2", 3.0) for t, sl in zip(scenario.teams, layout.slices)]
    planner = planner or MyopicPlanner(scenario)
    loop = LoopState(
        scenario=scenario, positions=np.array(scenario.uav_positions), headings=np.array(scenario.uav_headings),
        active=np.ones(layout.n_uavs, dtype=bool), teams=teams, planner=planner, template=planner,
        plan_teams=np.arange(layout.n_teams), plan_uavs=np.arange(layout.n_uavs), safety=SafetyLayer(scenario),
    )
    return loop, layout


def _no_faults(loop):
    return Faults(lost=(), dropped={}, outliers=(), gps_sigma=None, reported=loop.positions)


# ---------------------------------------------------------------------------- 1. events


def test_schedule_says_what_falls_due_at_each_index():
    events = (UavLost(step=4, uav=1), SensorDropout(uav=0, start=2, stop=5, kind="AOA"), SensorDropout(uav=0, start=3, stop=4),
              MeasurementOutlier(step=3, uav=2, sigmas=50.0), GpsNoise(sigma=3.0, start=1, stop=3), GpsNoise(sigma=4.0, start=2, stop=3, uav=2))
    rng = np.random.default_rng(7)
    schedule = EventSchedule(events, 3, rng)
    P = np.zeros((3, 2))
    f0 = schedule.due(0, P)
    assert f0.lost == () and f0.dropped == {} and f0.outliers == () and f0.gps_sigma is None and f0.reported is P
    f2 = schedule.due(2, P)
    assert f2.dropped == {0: frozenset({"AOA"})}
    np.testing.assert_allclose(f2.gps_sigma, [3.0, 3.0, 5.0])  # variances add: 9 + 16
    assert schedule.due(3, P).dropped == {0: None} and schedule.due(3, P).outliers == ((2, 50.0),)
    assert schedule.due(4, P).lost == (1,)
    # GPS noise comes from its own stream: the first noisy index draws from it first.
    again = EventSchedule(events, 3, np.random.default_rng(7))
    np.testing.assert_allclose(again.due(1, P).reported, 3.0 * np.random.default_rng(7).standard_normal((3, 2)))


def test_losing_a_uav_takes_it_out_of_its_team_and_replans_the_rest():
    scenario = close_scenario(("AOA", "AOA", "AOA"))
    loop, layout = _loop(scenario)
    faults = Faults(lost=(1,), dropped={}, outliers=(), gps_sigma=None, reported=loop.positions)
    stages.take_losses(loop, faults, 10, scenario.noise, layout, cumulative=False)
    assert loop.teams[0].uavs.tolist() == [0, 2] and loop.teams[0].kinds == ("AOA", "AOA")
    assert not loop.active[1] and loop.active[[0, 2]].all()
    assert loop.plan_uavs.tolist() == [0, 2] and not loop.full_plan
    assert loop.planner is not None and loop.planner.layout.n_uavs == 2
    assert loop.event_log == [{"step": 10, "message": "UAV 1 lost; its team goes on with ('AOA', 'AOA')"}]
    # Losing one more leaves one AOA UAV: no combination localizes, nothing is planned.
    stages.take_losses(loop, Faults((0,), {}, (), None, loop.positions), 11, scenario.noise, layout, cumulative=False)
    assert not loop.teams[0].can_localize and loop.planner is None and loop.plan_uavs.size == 0


# ---------------------------------------------------------------------------- 2. allocation


def test_allocation_is_eq21_over_the_permissible_combinations_and_avoids_dropped_kinds():
    scenario = close_scenario("dynamic")
    loop, _ = _loop(scenario)
    team = loop.teams[0]
    P = loop.positions
    best = max(permissible_combinations(3), key=lambda c: np.linalg.det(hybrid_fim(P, c, team.estimate, PAPER_NOISE)))
    assert stages.allocate_sensors(team, P, {}, PAPER_NOISE, use_prior=False) == best
    out = {0: frozenset({best[0]})}
    chosen = stages.allocate_sensors(team, P, out, PAPER_NOISE, use_prior=False)
    assert chosen[0] != best[0]
    allowed = [c for c in permissible_combinations(3) if c[0] != best[0]]
    assert chosen == max(allowed, key=lambda c: np.linalg.det(hybrid_fim(P, c, team.estimate, PAPER_NOISE)))
    # With a prior, det(prior + FIM) is maximised.
    team.info_est = np.diag([1e3, 1e-9]) * np.trace(hybrid_fim(P, best, team.estimate, PAPER_NOISE))
    with_prior = stages.allocate_sensors(team, P, {}, PAPER_NOISE, use_prior=True)
    assert with_prior == max(permissible_combinations(3), key=lambda c: np.linalg.det(team.info_est + hybrid_fim(P, c, team.estimate, PAPER_NOISE)))
    fixed = _loop(close_scenario(("SC", "SC", "AOA")))[0].teams[0]
    assert stages.allocate_sensors(fixed, P, out, PAPER_NOISE, use_prior=False) == ("SC", "SC", "AOA")


# ---------------------------------------------------------------------------- 3. measurement


def test_measurement_is_the_model_plus_correlated_noise_from_the_run_stream():
    scenario = close_scenario(("TDOA", "TDOA", "AOA"))
    loop, layout = _loop(scenario)
    team = loop.teams[0]
    obs = stages.measure(team, ("TDOA", "TDOA", "AOA"), loop.positions, _no_faults(loop), np.random.default_rng(3), layout.noise_vector, 0)
    values, cov, _ = predict(loop.positions, ("TDOA", "TDOA", "AOA"), team.emitter, PAPER_NOISE)
    draws = np.random.default_rng(3).standard_normal(2)
    np.testing.assert_allclose(obs.record.values, values + np.linalg.cholesky(cov) @ draws, rtol=0, atol=1e-12)
    assert obs.members.tolist() == [0, 1, 2]
    np.testing.assert_allclose(obs.fim, hybrid_fim(loop.positions, ("TDOA", "TDOA", "AOA"), team.emitter, PAPER_NOISE), rtol=1e-12)


def test_measurement_drops_what_is_out_and_what_cannot_measure_alone():
    scenario = close_scenario(("TDOA", "TDOA", "AOA"))
    loop, layout = _loop(scenario)
    team = loop.teams[0]
    # TDOA out on UAV 0: UAV 1 is a lone TDOA and measures nothing; the AOA UAV alone remains.
    faults = Faults(lost=(), dropped={0: frozenset({"TDOA"})}, outliers=(), gps_sigma=None, reported=loop.positions)
    obs = stages.measure(team, ("TDOA", "TDOA", "AOA"), loop.positions, faults, np.random.default_rng(0), layout.noise_vector, 0)
    assert obs.members.tolist() == [2] and obs.record.sensors == ("AOA",)
    everything_out = Faults((), {0: None, 1: None, 2: None}, (), None, loop.positions)
    assert stages.measure(team, ("TDOA", "TDOA", "AOA"), loop.positions, everything_out, np.random.default_rng(0), layout.noise_vector, 0) is None


def test_an_outlier_moves_only_its_uavs_raw_observation():
    scenario = close_scenario(("AOA", "AOA", "AOA"))
    loop, layout = _loop(scenario)
    team = loop.teams[0]
    clean = stages.measure(team, ("AOA",) * 3, loop.positions, _no_faults(loop), np.random.default_rng(1), layout.noise_vector, 0)
    wild = Faults((), {}, ((1, 100.0),), None, loop.positions)
    hit = stages.measure(team, ("AOA",) * 3, loop.positions, wild, np.random.default_rng(1), layout.noise_vector, 0)
    r = np.hypot(*(loop.positions[1] - team.emitter))
    expected = 100.0 * PAPER_NOISE.sigma_aoa * r ** (PAPER_NOISE.gamma / 2)
    np.testing.assert_allclose(hit.record.values - clean.record.values, [0.0, expected, 0.0], atol=1e-15)


def test_gps_noise_reaches_the_estimator_but_not_the_truth():
    scenario = close_scenario(("AOA", "AOA", "AOA"))
    loop, layout = _loop(scenario)
    reported = loop.positions + [[10.0, 0.0], [0.0, -5.0], [3.0, 3.0]]
    faults = Faults((), {}, (), np.full(3, 5.0), reported)
    obs = stages.measure(loop.teams[0], ("AOA",) * 3, loop.positions, faults, np.random.default_rng(2), layout.noise_vector, 0)
    np.testing.assert_allclose(obs.record.uav_positions, reported)  # what the estimator is told
    np.testing.assert_allclose(obs.fim, hybrid_fim(loop.positions, ("AOA",) * 3, loop.teams[0].emitter, PAPER_NOISE))  # what was flown


# ---------------------------------------------------------------------------- 4. estimation


def test_estimation_updates_the_estimate_and_adds_the_information():
    scenario = close_scenario(("AOA", "AOA", "AOA"))
    loop, layout = _loop(scenario)
    team = loop.teams[0]
    for k in range(3):
        obs = stages.measure(team, ("AOA",) * 3, loop.positions, _no_faults(loop), np.random.default_rng(k), layout.noise_vector, k)
        stages.estimate(team, obs)
    F = hybrid_fim(loop.positions, ("AOA",) * 3, team.emitter, PAPER_NOISE)
    np.testing.assert_allclose(team.info_true, 3 * F, rtol=1e-12)
    assert team.estimator_ok and np.hypot(*(team.estimate - team.emitter)) < 5 * math.sqrt(np.trace(np.linalg.inv(3 * F)))
    np.testing.assert_allclose(team.info_est, np.linalg.inv(team.estimator.estimate.covariance), rtol=1e-9)
    before = team.estimate.copy()
    stages.estimate(team, None)  # nothing measured: nothing changes
    np.testing.assert_array_equal(team.estimate, before)


# ---------------------------------------------------------------------------- 5. recording


def test_recorder_keeps_rows_and_computes_areas_from_the_cumulative_information():
    scenario = close_scenario(("AOA", "AOA", "AOA"))
    loop, layout = _loop(scenario)
    rec = Recorder(2, 3, 1, np.array(["AOA"] * 3))
    team = loop.teams[0]
    team.allocated = ("AOA",) * 3
    rec.begin(0)
    rec.team(0, 0, team, None)  # nothing measured yet: infinite areas
    assert math.isinf(rec.area_1sigma[0, 0]) and math.isinf(rec.instant_area_1sigma[0, 0])
    obs = stages.measure(team, team.allocated, loop.positions, _no_faults(loop), np.random.default_rng(0), layout.noise_vector, 1)
    stages.estimate(team, obs)
    rec.begin(1)
    rec.team(1, 0, team, obs)
    F = obs.fim
    assert rec.area_1sigma[1, 0] == pytest.approx(math.pi / math.sqrt(np.linalg.det(F)), rel=1e-12)
    assert rec.crlb_trace[1, 0] == pytest.approx(np.trace(np.linalg.inv(F)), rel=1e-12)
    assert rec.measured[1].all() and not rec.measured[0].any()
    assert info_stats(np.diag([1.0, 0.0])) == (math.inf, math.inf)
    rec.index(1, loop, np.array([team.emitter]))
    assert rec.squared_error[1, 0] == pytest.approx(np.sum((team.estimate - team.emitter) ** 2))


# ---------------------------------------------------------------------------- 6-8. planning, certification, moving


def test_planning_moves_every_planned_uav_one_step_within_the_turn_limit():
    scenario = close_scenario(("SC", "SC", "SC"))
    loop, layout = _loop(scenario)
    for team in loop.teams:
        team.allocated = team.kinds
    step = stages.plan(loop, _no_faults(loop), "myopic", False, layout, 0)
    assert step.planned.all() and not step.loitering.any()
    np.testing.assert_allclose(np.hypot(*(step.positions - loop.positions).T), layout.step_length, rtol=1e-12)
    turn = np.angle(np.exp(1j * (step.headings - loop.headings)))
    assert np.all(np.abs(turn) <= layout.max_turn + 1e-12)
    direct = MyopicPlanner(scenario).plan(loop.positions, loop.headings, loop.estimates, ("SC",) * 3)
    np.testing.assert_array_equal(step.positions, direct.positions)  # far from everything: the layer keeps the step
    assert stages.certify(step, loop, _no_faults(loop)) is step and not step.unsafe.any()


def test_teams_that_cannot_localize_loiter_at_the_turn_limit():
    scenario = close_scenario(("AOA", "AOA", "AOA"))
    loop, layout = _loop(scenario)
    stages.take_losses(loop, Faults((0, 1), {}, (), None, loop.positions), 0, scenario.noise, layout, cumulative=False)
    step = stages.plan(loop, _no_faults(loop), "myopic", False, layout, 0)
    assert step.loitering.tolist() == [False, False, True] and step.singular.tolist() == [True]
    assert abs(np.angle(np.exp(1j * (step.headings[2] - loop.headings[2])))) == pytest.approx(layout.max_turn)


def test_a_non_finite_plan_holds_the_heading():
    scenario = close_scenario(("SC", "SC", "SC"))

    class Broken(MyopicPlanner):
        def _plan(self, P, H, S, kinds, priors):
            plan = super()._plan(P, H, S, kinds, priors)
            positions = plan.positions.copy()
            positions[1] = np.nan
            return type(plan)(positions, plan.headings, plan.gradients, plan.objective, plan.singular, plan.keep_out_active, plan.solve_time)

    loop, layout = _loop(scenario, Broken(scenario))
    for team in loop.teams:
        team.allocated = team.kinds
    step = stages.plan(loop, _no_faults(loop), "myopic", False, layout, 0)
    assert step.headings[1] == loop.headings[1] and loop.held_steps == 1
    np.testing.assert_allclose(step.positions[1], loop.positions[1] + layout.step_length * np.array([np.cos(loop.headings[1]), np.sin(loop.headings[1])]))


def test_moving_flies_the_commanded_displacement_from_the_true_position():
    scenario = close_scenario(("SC", "SC", "SC"))
    loop, layout = _loop(scenario)
    truth = loop.positions.copy()
    reported = truth + [[20.0, 0.0], [0.0, 0.0], [-7.0, 4.0]]
    faults = Faults((), {}, (), np.array([5.0, 0.0, 5.0]), reported)
    commanded = reported + [[30.0, 0.0], [0.0, 30.0], [0.0, -30.0]]
    step = stages.StepPlan(positions=commanded, headings=np.array([0.0, 1.5, -1.5]), planned=np.ones(3, dtype=bool),
                           loitering=np.zeros(3, dtype=bool), keep_out_active=np.zeros(3, dtype=bool), singular=np.zeros(1, dtype=bool))
    stages.move(loop, step, faults)
    np.testing.assert_allclose(loop.positions, truth + [[30.0, 0.0], [0.0, 30.0], [0.0, -30.0]])
    np.testing.assert_array_equal(loop.headings, [0.0, 1.5, -1.5])


@pytest.mark.parametrize("kinds", [("SC", "SC", "SC"), ("SC", "SC", "AOA"), ("TDOA", "TDOA", "AOA"), ("AOA",), ("TDOA", "TDOA", "SC", "AOA")])
def test_the_measurement_kernel_gives_the_models_numbers_bit_for_bit(kinds):
    """One buffered call for values, covariance and hybrid FIM equals the models' plain calls exactly; each thread has its own."""
    import threading

    from models.fim import build_fim
    from models.measure import build_measurement_model

    rng = np.random.default_rng(len(kinds))
    noise = PAPER_NOISE.as_vector()
    kernel = stages._measure_kernel(kinds)
    for _ in range(5):
        P, s = rng.uniform(-2e4, 2e4, (len(kinds), 2)), rng.uniform(-1e3, 1e3, 2)
        values, cov, fim = kernel(P, s, noise)
        v0, c0, _ = build_measurement_model(kinds)(P, s, noise)
        m = np.asarray(v0).size
        np.testing.assert_array_equal(values, np.asarray(v0).ravel())
        np.testing.assert_array_equal(cov.reshape(m, m), ca.densify(c0).full())
        np.testing.assert_array_equal(fim, np.asarray(build_fim(kinds)(P, s, noise)))
    assert stages._measure_kernel(kinds) is kernel  # kept for the thread
    other = []
    worker = threading.Thread(target=lambda: other.append(stages._measure_kernel(kinds)))
    worker.start()
    worker.join()
    assert other[0] is not kernel  # a kernel's buffers are never shared between threads
