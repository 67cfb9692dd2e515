"""The safety layer's guarantees, measured on executed chords by code independent of the layer.

Every run here is checked by ``tests/safety_oracles.py`` (parametric segment crossings,
winding numbers, calculus on the closest approach of linear motions), never by the layer's
own geometry. The pieces of the argument (the lockstep escape bound, the 2-SAT solver) are
checked against simulation and brute force.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import PAPER_NOISE
from planner import MyopicPlanner, RecedingHorizonPlanner, Scenario, Team, Threat, load_scenario, simulate
from planner.scenario import NoFlyZone
from planner.steering.safety import SafetyLayer, pair_bounds, solve_2sat, turn_centres
from safety_oracles import check_run, closest_approach_linear, inside, min_pairwise_chord_distance

from conftest import SCENARIOS


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def _team(emitter, guess, uavs, sensors, *, beta=5.0, hard_radius=5000.0, headings=None):
    return Team(emitter=emitter, initial_guess=guess, uav_positions=uavs, sensors=sensors, beta=beta, hard_radius=hard_radius, uav_headings=headings)


# ---------------------------------------------------------------------------- the argument's pieces


def test_lockstep_escape_bound_holds_on_simulated_loiters():
    """Two UAVs turning at the limit for ever never come closer than the pair bound says."""
    rng = np.random.default_rng(0)
    L, phi = 30.0, math.radians(5.0)
    R = L / (2 * math.sin(phi / 2))
    for _ in range(200):
        P = rng.uniform(-1500, 1500, (2, 2))
        H = rng.uniform(-math.pi, math.pi, 2)
        centres, offsets = turn_centres(P, H, R, phi)
        bounds = pair_bounds(centres[0], offsets[0], centres[1], offsets[1], R)
        for a, b in itertools.product((0, 1), (0, 1)):
            turn = np.array([phi if a == 0 else -phi, phi if b == 0 else -phi])
            p, h, worst = P.copy(), H.copy(), math.inf
            for _ in range(80):  # a full loop is 72 steps
                h1 = h + turn
                p1 = p + L * np.stack([np.cos(h1), np.sin(h1)], axis=1)
                worst = min(worst, closest_approach_linear(p[0], p1[0], p[1], p1[1]))
                p, h = p1, h1
            assert worst >= bounds[a, b] - 1e-6


def test_two_sat_agrees_with_brute_force():
    rng = np.random.default_rng(1)
    for _ in range(300):
        n = int(rng.integers(1, 7))
        allowed = rng.random((n, 2)) < 0.85
        forbidden = [(u, int(rng.integers(2)), v, int(rng.integers(2))) for u in range(n) for v in range(u + 1, n) if rng.random() < 0.4]
        models = [
            s for s in itertools.product((0, 1), repeat=n)
            if all(allowed[u, s[u]] for u in range(n)) and not any(s[u] == a and s[v] == b for u, a, v, b in forbidden)
        ]
        got = solve_2sat(n, allowed, forbidden)
        if models:
            assert got is not None and tuple(got) in models
        else:
            assert got is None


# ---------------------------------------------------------------------------- shipped scenarios


# The paper's soft factor alone (min_separation = 0) lets these UAVs pass this close (m; measured 5.8, seed 1, 2500 steps).
PAPER_MODE_CLOSER = {"fig1e_mixed": 20.0}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig1a_sc_sc", "fig1d_tdoa_aoa", "fig1e_mixed", "fig2_dynamic"])
def test_shipped_scenarios_keep_separation_in_myopic_mode_and_still_localize(name):
    """The default 100 m holds on every executed chord, where the paper's soft factor alone really gives no
    guarantee (Fig. 1e's UAVs pass within 20 m); the guarantee costs little: the final A_1sigma within 2x."""
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    assert scenario.min_separation == 100.0  # the default
    kept = simulate(scenario, steps=2500, mode="myopic", seed=1)
    check_run(kept, scenario)
    assert not kept.unsafe.any()
    assert min_pairwise_chord_distance(kept.positions)[0] >= 100.0
    free = simulate(scenario.replace(min_separation=0.0), steps=2500, mode="myopic", seed=1)
    if name in PAPER_MODE_CLOSER:
        assert min_pairwise_chord_distance(free.positions)[0] < PAPER_MODE_CLOSER[name]
    ratio = kept.area_1sigma[-1] / free.area_1sigma[-1]
    assert np.all(ratio < 2.0) and np.all(ratio > 0.5), ratio


@pytest.mark.parametrize("name", ["fig1e_mixed", "fig2_dynamic"])
def test_shipped_scenarios_keep_separation_in_horizon_mode(name):
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    result = simulate(scenario, steps=200, mode="horizon", seed=1)
    check_run(result, scenario)
    assert not result.unsafe.any()


# ---------------------------------------------------------------------------- where paths really meet


def _neighbours(min_separation=100.0):
    """Two teams localizing emitters 4.3 km apart: their keep-out circles overlap."""
    t1 = _team([0.0, 0.0], [600.0, -400.0], [[12000.0, 1000.0], [12500.0, -600.0], [13000.0, 900.0]], ("SC", "SC", "SC"))
    t2 = _team([4300.0, 0.0], [4000.0, 500.0], [[-9000.0, 500.0], [-9600.0, -800.0], [-10000.0, 700.0]], ("TDOA", "TDOA", "AOA"), hard_radius=4000.0)
    return Scenario(teams=(t1, t2), threats=(), noise=PAPER_NOISE, min_separation=min_separation)


def _crossing(min_separation=100.0):
    """Two teams whose direct routes cross head on, at the same time, UAV for UAV."""
    t1 = _team([-20000.0, 0.0], [-19500.0, 0.0], [[10000.0, 0.0], [10000.0, 1500.0], [10000.0, -1500.0]], ("AOA", "AOA", "AOA"), headings=[math.pi] * 3)
    t2 = _team([20000.0, 0.0], [19500.0, 0.0], [[-10000.0, 0.0], [-10000.0, 1500.0], [-10000.0, -1500.0]], ("AOA", "AOA", "AOA"), headings=[0.0] * 3)
    return Scenario(teams=(t1, t2), threats=(), noise=PAPER_NOISE, min_separation=min_separation)


def _dynamic_bunched(min_separation=100.0):
    t1 = _team([0.0, 0.0], [500.0, 300.0], [[9000.0, 0.0], [9000.0, 150.0], [9000.0, 300.0], [9000.0, 450.0]], "dynamic")
    return Scenario(teams=(t1,), threats=(), noise=PAPER_NOISE.scaled(1.0), min_separation=min_separation)


@pytest.mark.parametrize("make", [_neighbours, _crossing, _dynamic_bunched], ids=["neighbours", "crossing", "dynamic"])
def test_paths_that_meet_keep_the_separation_in_myopic_mode(make):
    scenario = make()
    result = simulate(scenario, steps=1200, mode="myopic", seed=3)
    worst = check_run(result, scenario)
    assert not result.unsafe.any()
    # and the encounter really happened: without the layer they come within the separation
    loose = simulate(make(min_separation=0.0), steps=1200, mode="myopic", seed=3)
    assert min_pairwise_chord_distance(loose.positions)[0] < scenario.min_separation <= worst["separation"][0]


@pytest.mark.parametrize("make", [_neighbours, _crossing], ids=["neighbours", "crossing"])
def test_paths_that_meet_keep_the_separation_in_horizon_mode(make):
    scenario = make()
    result = simulate(scenario, steps=250, mode="horizon", seed=3)
    check_run(result, scenario)
    assert not result.unsafe.any()


# ---------------------------------------------------------------------------- zones, hard threats, the area


def _zoned():
    """A concave no-fly zone between a team and its emitter, a hard threat on another team's route, an area."""
    c_zone = NoFlyZone([(15e3, -3e3), (19e3, -3e3), (19e3, -1e3), (16.5e3, -1e3), (16.5e3, 4e3), (19e3, 4e3), (19e3, 6e3), (15e3, 6e3)], name="C")
    t1 = _team([0.0, 0.0], [2000.0, -2500.0], [[30000.0, 2500.0], [31000.0, 1000.0], [32000.0, 2500.0]], ("SC", "SC", "AOA"))
    t2 = _team([20000.0, 30000.0], [17500.0, 32500.0], [[40000.0, 42000.0], [41500.0, 41000.0], [41000.0, 43000.0]], ("TDOA", "TDOA", "AOA"), beta=8.0, hard_radius=8000.0)
    threat = Threat([30000.0, 36000.0], 500.0, hard_radius=2500.0)
    area = [(-15e3, -15e3), (50e3, -15e3), (50e3, 50e3), (10e3, 50e3), (-15e3, 30e3)]
    return Scenario(teams=(t1, t2), threats=(threat,), noise=PAPER_NOISE, no_fly_zones=(c_zone,), operating_area=area)


@pytest.mark.parametrize("mode,steps", [("myopic", 1500), ("horizon", 200)])
def test_zones_hard_threats_and_area_hold_on_every_chord(mode, steps):
    scenario = _zoned()
    result = simulate(scenario, steps=steps, mode=mode, seed=4)
    out = check_run(result, scenario)
    assert not result.unsafe.any()
    assert out["hard_threats"] >= 0.0


def test_the_zone_is_in_the_way():
    """The constrained run differs from what the planner would do if the zone were not there."""
    scenario = _zoned()
    free = simulate(dataclasses.replace(scenario, no_fly_zones=()), steps=800, mode="myopic", seed=4)
    entered = any(inside(p, [tuple(v) for v in scenario.no_fly_zones[0].vertices]) for p in free.positions[:, :3].reshape(-1, 2))
    assert entered  # unconstrained, team 1 flies through the zone


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000))
def test_random_zones_and_starts_from_safe_states_never_give_an_unsafe_step(seed):
    rng = np.random.default_rng(seed)
    # a random star-shaped (often concave) zone between the team and its emitter
    k = int(rng.integers(5, 10))
    gaps = rng.uniform(0.3, 1.0, k)  # every gap below half a turn: a simple, star-shaped polygon
    angles = np.cumsum(gaps) / gaps.sum() * 2 * np.pi
    radii = rng.uniform(800, 3000, k)
    centre = np.array([rng.uniform(9000, 14000), rng.uniform(-3000, 3000)])
    zone = NoFlyZone(centre + np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1), name="random")
    starts = np.array([[22000.0, 0.0], [22000.0, 0.0], [22000.0, 0.0]]) + rng.uniform(-2500, 2500, (3, 2))
    headings = rng.uniform(-np.pi, np.pi, 3)
    threat = Threat(np.array([rng.uniform(2000, 8000), rng.uniform(-9000, 9000)]), 500.0, hard_radius=float(rng.uniform(300, 1500)))
    try:
        team = _team([0.0, 0.0], [400.0, -300.0], starts, ("SC", "SC", "AOA"), headings=headings)
        scenario = Scenario(teams=(team,), threats=(threat,), noise=PAPER_NOISE, no_fly_zones=(zone,),
                            operating_area=[(-30e3, -30e3), (40e3, -30e3), (40e3, 30e3), (-30e3, 30e3)])
    except ValueError:
        return  # a start inside the zone, the circle, or too close: not a valid scenario
    layer = SafetyLayer(scenario)
    S = scenario.initial_guesses
    if not layer._state_sides(scenario.uav_positions, scenario.uav_headings, S, np.ones(3, bool),
                              layer._near(scenario.uav_positions, S, np.ones(3, bool), layer._tiers(3, None)[1]), layer._tiers(3, None)[1])[0]:
        return  # not a safe state: the guarantee starts from safe states
    result = simulate(scenario, steps=250, mode="myopic", seed=seed)
    check_run(result, scenario)
    assert not result.unsafe.any()


# ---------------------------------------------------------------------------- where no safe heading exists


def test_a_start_that_is_not_safe_is_flagged_warned_once_and_recovers(caplog):
    logging.disable(logging.NOTSET)
    # Two UAVs 105 m apart flying straight at each other's path: no escape keeps 100 m.
    t1 = _team([0.0, 20000.0], [300.0, 19500.0], [[0.0, 0.0], [105.0, 0.0], [5000.0, 0.0]], ("AOA", "AOA", "AOA"),
               headings=[math.radians(60), math.radians(120), math.pi / 2])
    scenario = Scenario(teams=(t1,), threats=(), noise=PAPER_NOISE, min_separation=100.0)
    with caplog.at_level(logging.WARNING):
        result = simulate(scenario, steps=200, mode="myopic", seed=0)
    assert result.unsafe[:5].any() and not result.unsafe[50:].any()
    assert sum("no admissible heading" in r.getMessage() for r in caplog.records) == 1
    assert np.all(np.isfinite(result.positions))
    d, _ = min_pairwise_chord_distance(result.positions[40:])
    assert d >= 100.0  # recovered: safe from then on


def test_planner_api_certifies_its_step():
    scenario = _crossing()
    P, H, S = scenario.uav_positions, scenario.uav_headings, scenario.initial_guesses
    plan = MyopicPlanner(scenario).plan(P, H, S, ("AOA",) * 6)
    assert plan.unsafe is not None and not plan.unsafe.any()
    hp = RecedingHorizonPlanner(scenario, horizon=10)
    assert hp.min_separation == scenario.min_separation
    plan = hp.plan(P, H, S, ("AOA",) * 6)
    assert plan.unsafe is not None and not plan.unsafe.any() and np.all(np.isfinite(plan.positions))


# ---------------------------------------------------------------------------- validation


def test_bad_safety_inputs_name_what_is_wrong():
    noise = PAPER_NOISE
    team = _team([0.0, 0.0], [500.0, 300.0], [[20000.0, 0.0], [20000.0, 2000.0]], ("AOA", "AOA"))
    with pytest.raises(ValueError, match="vertices"):
        NoFlyZone([(0, 0), (1, 1)])
    with pytest.raises(ValueError, match="intersect"):
        NoFlyZone([(0, 0), (10, 10), (10, 0), (0, 10)], name="bow")
    with pytest.raises(ValueError, match="vertices"):
        NoFlyZone([(0, 0), (math.inf, 0), (0, 1)])
    with pytest.raises(ValueError, match="R-101"):
        Scenario(teams=(team,), threats=(), noise=noise, no_fly_zones=(NoFlyZone([(19e3, -1e3), (21e3, -1e3), (21e3, 1e3)], name="R-101"),))
    with pytest.raises(ValueError, match=r"no_fly_zones\[0\]"):
        Scenario(teams=(team,), threats=(), noise=noise, no_fly_zones=(NoFlyZone([(19e3, -1e3), (21e3, -1e3), (21e3, 1e3)]),))
    with pytest.raises(ValueError, match="hard_radius"):
        Scenario(teams=(team,), threats=(Threat([20e3, 500.0], 500.0, hard_radius=800.0),), noise=noise)
    with pytest.raises(ValueError, match="hard_radius"):
        Threat([0.0, 0.0], 500.0, hard_radius=-1.0)
    with pytest.raises(ValueError, match="operating_area"):
        Scenario(teams=(team,), threats=(), noise=noise, operating_area=[(0, 0), (10e3, 0), (0, 10e3)])
    with pytest.raises(ValueError, match="operating_area"):
        Scenario(teams=(team,), threats=(), noise=noise, operating_area=[(0, 0), (10e3, 10e3), (10e3, 0), (0, 10e3)])
    with pytest.raises(ValueError, match="min_separation"):
        Scenario(teams=(team,), threats=(), noise=noise, min_separation=2500.0)
    with pytest.raises(ValueError, match="min_separation"):
        Scenario(teams=(team,), threats=(), noise=noise, min_separation=-1.0)
    ok = Scenario(teams=(team,), threats=(), noise=noise)
    assert ok.min_separation == 100.0 and ok.no_fly_zones == () and ok.operating_area is None
    assert dataclasses.replace(ok, min_separation=0.0).min_separation == 0.0
