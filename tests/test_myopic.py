"""Myopic steering: constant speed, turn limit, exact gradient direction, keep-out, collisions, threats."""

import numpy as np
import pytest

from models import log_objective, log_objective_gradient
from planner import MyopicPlanner, simulate
from planner.kinematics import wrap_angle

from helpers import close_scenario


def _state(scenario):
    P = scenario.uav_positions
    H = scenario.uav_headings
    S = np.array([t.initial_guess for t in scenario.teams])
    sensors = tuple(k for t in scenario.teams for k in t.sensors)
    return P, H, S, sensors


def test_gradient_is_each_uavs_gradient_of_its_own_team_objective(fig1e):
    """The all-teams-in-one-call gradient equals models.log_objective_gradient per team (other teams frozen)."""
    P, H, S, sensors = _state(fig1e)
    plan = MyopicPlanner(fig1e).plan(P, H, S, sensors)
    threats = [(t.center, t.kappa) for t in fig1e.threats]
    for i, (team, sl) in enumerate(zip(fig1e.teams, fig1e.team_slices)):
        others = np.delete(P, np.arange(sl.start, sl.stop), axis=0)
        kw = dict(beta=team.beta, threats=threats, other_uavs=others, clearance=fig1e.clearance)
        g = log_objective_gradient(P[sl], team.sensors, S[i], fig1e.noise, **kw)
        v = log_objective(P[sl], team.sensors, S[i], fig1e.noise, **kw)
        np.testing.assert_allclose(plan.gradients[sl], g, rtol=1e-10, atol=1e-14 * np.abs(g).max())
        assert plan.objective[i] == pytest.approx(v, rel=1e-12)


@pytest.mark.parametrize("name", ["fig1a", "fig1d", "fig1e"])
def test_exact_and_finite_difference_steering_agree_in_direction(name, request):
    scenario = request.getfixturevalue(name)
    P, H, S, sensors = _state(scenario)
    exact = MyopicPlanner(scenario).plan(P, H, S, sensors)
    fd = MyopicPlanner(scenario, gradient="finite-difference", delta=1.0).plan(P, H, S, sensors)
    angle = np.abs(wrap_angle(np.arctan2(*exact.gradients.T[::-1]) - np.arctan2(*fd.gradients.T[::-1])))
    assert np.degrees(angle).max() < 0.5
    # and the finite difference converges to the exact gradient as delta shrinks (first order)
    fd_small = MyopicPlanner(scenario, gradient="finite-difference", delta=0.01).plan(P, H, S, sensors)
    err_1 = np.abs(fd.gradients - exact.gradients).max()
    err_small = np.abs(fd_small.gradients - exact.gradients).max()
    assert err_small < err_1 / 10


@pytest.mark.parametrize("name", ["fig1a", "fig1d", "fig1e", "fig2"])
def test_every_move_has_the_step_length_and_respects_the_turn_limit(name, request):
    scenario = request.getfixturevalue(name)
    result = simulate(scenario, steps=300, seed=1)
    moves = np.diff(result.positions, axis=0)
    L = scenario.speed * scenario.dt
    np.testing.assert_allclose(np.linalg.norm(moves, axis=-1), L, rtol=1e-9)
    turns = np.abs(wrap_angle(np.diff(result.headings, axis=0)))
    assert turns.max() <= np.deg2rad(scenario.turn_rate_deg) * scenario.dt * (1 + 1e-9)
    # headings[k] is the direction flown into positions[k]
    np.testing.assert_allclose(wrap_angle(np.arctan2(moves[..., 1], moves[..., 0]) - result.headings[1:]), 0.0, atol=1e-9)


@pytest.mark.parametrize("sensors", [("SC", "SC", "SC"), ("TDOA", "TDOA", "TDOA"), ("AOA", "AOA", "AOA"), ("SC", "SC", "AOA")])
def test_no_waypoint_inside_the_hard_radius_of_the_current_estimate(sensors):
    scenario = close_scenario(sensors, distance=6500.0, hard_radius=5000.0)
    result = simulate(scenario, steps=1200, seed=2)
    # waypoint k+1 is planned with the estimate of k
    dist = np.linalg.norm(result.positions[1:, :, :] - result.estimates[:-1, 0][:, None, :], axis=-1)
    assert dist.min() >= scenario.teams[0].hard_radius
    assert result.keep_out_active.any()  # the constraint was really exercised


def test_teams_that_cross_paths_do_not_collide_and_uavs_clear_threats(fig1e):
    result = simulate(fig1e, steps=1500, seed=0)
    P = result.positions
    U = P.shape[1]
    d = np.linalg.norm(P[:, :, None] - P[:, None], axis=-1)
    d[:, np.arange(U), np.arange(U)] = np.inf
    assert d.min() > fig1e.clearance
    for threat in fig1e.threats:
        assert np.linalg.norm(P - threat.center, axis=-1).min() > threat.kappa


def _head_on(paper_noise, clearance):
    from planner import Scenario, Team

    a = Team(emitter=[-40000.0, 0], initial_guess=[-40001.0, 0], uav_positions=[[1000.0, 0], [1000.0, 1500], [1000.0, -1500]], sensors=("SC",) * 3, beta=5, hard_radius=5000)
    b = Team(emitter=[40000.0, 0], initial_guess=[40001.0, 0], uav_positions=[[-1000.0, 0.5], [-1000.0, 1500.5], [-1000.0, -1499.5]], sensors=("SC",) * 3, beta=5, hard_radius=5000)
    # the paper's soft factor alone (min_separation = 0): the safety layer would keep 100 m
    P = simulate(Scenario(teams=(a, b), threats=(), noise=paper_noise, clearance=clearance, min_separation=0.0), steps=120, seed=0).positions
    return np.linalg.norm(P[:, :3, None] - P[:, None, 3:], axis=-1).min()


def test_inter_team_collision_term_pushes_head_on_uavs_apart(paper_noise):
    """Two teams fly head-on along one line. The soft factor of eq. (19) widens the pass, more
    with a larger rho; with 5 deg/s turns and a 60 m/s closing speed it cannot do miracles
    (the horizon mode's hard min_separation is the guarantee)."""
    none = _head_on(paper_noise, 1e-3)
    rho_100 = _head_on(paper_noise, 100.0)
    rho_200 = _head_on(paper_noise, 200.0)
    assert none < rho_100 < rho_200
    assert rho_200 > 1.8 * none


def test_the_two_information_modes_both_run_and_differ():
    inst = simulate(close_scenario(information="instantaneous"), steps=200, seed=0)
    cum = simulate(close_scenario(information="cumulative"), steps=200, seed=0)
    assert np.all(np.isfinite(cum.positions)) and np.all(np.isfinite(inst.positions))
    assert not np.allclose(inst.positions[-1], cum.positions[-1])
    assert cum.area_1sigma[-1, 0] < cum.area_1sigma[0, 0]


def test_plan_validates_its_inputs(fig1a):
    P, H, S, sensors = _state(fig1a)
    planner = MyopicPlanner(fig1a)
    with pytest.raises(ValueError, match="uav_positions"):
        planner.plan(P[:5], H, S, sensors)
    with pytest.raises(ValueError, match="uav_headings"):
        planner.plan(P, H[:2], S, sensors)
    with pytest.raises(ValueError, match="emitter_estimates"):
        planner.plan(P, H, np.full((2, 2), np.nan), sensors)
    with pytest.raises(ValueError, match="sensors"):
        planner.plan(P, H, S, ("SC",) * 5)
    with pytest.raises(ValueError, match="sensors"):
        planner.plan(P, H, S, ("SC", "TDOA", "SC") + ("SC",) * 3)
    with pytest.raises(ValueError, match="fim_prior"):
        planner.plan(P, H, S, sensors, fim_prior=np.zeros((3, 2, 2)))
    with pytest.raises(ValueError, match="gradient"):
        MyopicPlanner(fig1a, gradient="central")


def test_singular_information_holds_headings(paper_noise):
    """All AOA UAVs on one line through the estimate: det = 0, the UAVs fly straight on and say so."""
    from planner import Scenario, Team

    team = Team(emitter=[0.0, 0.0], initial_guess=[0.0, 0.0 + 1.0], uav_positions=[[10000.0, 1.0], [20000.0, 1.0]], sensors=("AOA", "AOA"), beta=0.0, hard_radius=1000.0, uav_headings=[0.3, -0.2])
    sc = Scenario(teams=(team,), threats=(), noise=paper_noise)
    plan = MyopicPlanner(sc).plan(sc.uav_positions, sc.uav_headings, [[0.0, 1.0]], ("AOA", "AOA"))
    assert plan.singular[0]
    assert plan.objective[0] == -np.inf
    np.testing.assert_allclose(plan.headings, [0.3, -0.2])
    assert np.all(np.isfinite(plan.positions))
