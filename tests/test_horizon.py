"""Receding-horizon planner (fatrop and IPOPT): constraints on every executed step, warm starts, solver reuse, fallback."""

import re

import numpy as np
import pytest

from planner import MyopicPlanner, RecedingHorizonPlanner, Scenario, Team, simulate
from planner.kinematics import wrap_angle

from helpers import PAPER_NOISE, close_scenario


def _state(scenario):
    S = np.array([t.initial_guess for t in scenario.teams])
    sensors = tuple(k for t in scenario.teams for k in t.sensors)
    return scenario.uav_positions, scenario.uav_headings, S, sensors


def _two_close_teams():
    """Two teams near their emitters whose UAVs are pulled across each other's way."""
    a = Team(emitter=[0.0, 0.0], initial_guess=[150.0, -100.0], uav_positions=[[6200.0, 0.0], [6000.0, 1500.0], [6000.0, -1500.0]], sensors=("SC", "SC", "AOA"), beta=5.0, hard_radius=5000.0)
    b = Team(emitter=[14000.0, 0.0], initial_guess=[13900.0, 120.0], uav_positions=[[7200.0, 400.0], [7400.0, 2000.0], [7400.0, -1200.0]], sensors=("TDOA", "TDOA", "AOA"), beta=5.0, hard_radius=5000.0)
    return Scenario(teams=(a, b), threats=(), noise=PAPER_NOISE)


@pytest.fixture(scope="module", params=["fatrop", "ipopt"])
def horizon_run(request):
    scenario = _two_close_teams()
    planner = RecedingHorizonPlanner(scenario, horizon=20, solver=request.param)
    return scenario, planner, simulate(scenario, steps=160, mode="horizon", seed=0, planner=planner)


def test_constraints_hold_on_every_executed_step(horizon_run):
    scenario, planner, r = horizon_run
    moves = np.diff(r.positions, axis=0)
    np.testing.assert_allclose(np.linalg.norm(moves, axis=-1), scenario.step_length, rtol=1e-9)
    assert np.abs(wrap_angle(np.diff(r.headings, axis=0))).max() <= scenario.max_turn * (1 + 1e-9)
    for i, sl in enumerate(scenario.team_slices):
        dist = np.linalg.norm(r.positions[1:, sl] - r.estimates[:-1, i][:, None], axis=-1)
        assert dist.min() >= scenario.teams[i].hard_radius
    U = scenario.n_uavs
    d = np.linalg.norm(r.positions[1:, :, None] - r.positions[1:, None], axis=-1)
    d[:, np.arange(U), np.arange(U)] = np.inf
    assert d.min() >= planner.min_separation * (1 - 1e-4)
    # Two teams crossing near their keep-out circles: the plan is flown on nearly every step.
    assert (~r.fallback).mean() >= 0.95
    last = [re.split(r"; (?:ipopt|relaxed|fatrop): ", s)[-1] for s in r.solver_status[~r.fallback]]  # the solve whose plan was flown
    flown = {s.replace(" (start kept)", "").replace(" (feasible, accepted)", "") for s in last}
    assert flown <= {"Solve_Succeeded", "Solved_To_Acceptable_Level", "Success", "StopAtAcceptablePoint", "MaxIterExceeded", "LineSearchFailed"}


def test_min_separation_is_a_hard_constraint():
    """Without a hard constraint the myopic steering lets these UAVs pass within 100 m; the horizon does not."""
    a = Team(emitter=[-40000.0, 0], initial_guess=[-40001.0, 0], uav_positions=[[600.0, 0], [600.0, 1500], [600.0, -1500]], sensors=("SC",) * 3, beta=5, hard_radius=5000)
    b = Team(emitter=[40000.0, 0], initial_guess=[40001.0, 0], uav_positions=[[-600.0, 0.5], [-600.0, 1500.5], [-600.0, -1499.5]], sensors=("SC",) * 3, beta=5, hard_radius=5000)
    sc = Scenario(teams=(a, b), threats=(), noise=PAPER_NOISE, min_separation=0.0)  # no safety layer in the myopic run
    my = simulate(sc, steps=40, seed=0).positions
    hz = simulate(sc, steps=40, seed=0, planner=RecedingHorizonPlanner(sc, horizon=12, min_separation=100.0)).positions
    cross = lambda P: np.linalg.norm(P[:, :3, None] - P[:, None, 3:], axis=-1).min()  # noqa: E731
    assert cross(my) < 100.0
    assert cross(hz) >= 100.0 * (1 - 1e-4)


def test_plan_is_no_worse_than_the_myopic_rollout_it_started_from():
    scenario = _two_close_teams()
    P, H, S, sensors = _state(scenario)
    planner = RecedingHorizonPlanner(scenario, horizon=20)
    plan = planner.plan(P, H, S, sensors)
    assert plan.success and not plan.warm_started
    assert plan.objective >= plan.initial_objective
    # the start really is the myopic rollout: its first step is the myopic step
    first = MyopicPlanner(scenario).plan(P, H, S, sensors)
    np.testing.assert_allclose(planner._rollout(P, H, S, planner._team_sensors_now)[0], H + wrap_angle(first.headings - H), atol=1e-12)
    assert plan.trajectory.shape == (20, scenario.n_uavs, 2)
    assert plan.positions.shape == (scenario.n_uavs, 2) and plan.headings.shape == (scenario.n_uavs,)


def test_second_solve_reuses_the_solver_and_warm_start_needs_no_more_iterations():
    scenario = _two_close_teams()
    P, H, S, sensors = _state(scenario)
    planner = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt")
    first = planner.plan(P, H, S, sensors)
    solver = planner.problem(planner._team_sensors_now).solver
    S2 = S + np.array([[40.0, -25.0], [-30.0, 10.0]])  # new estimates: parameters, not structure
    warm = planner.plan(first.positions, first.headings, S2, sensors, fim_prior=np.stack([np.eye(2) * 1e-2] * 2))
    assert warm.warm_started
    assert planner.problem(planner._team_sensors_now).solver is solver
    assert planner.builds <= 1
    cold_planner = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt")
    cold = cold_planner.plan(first.positions, first.headings, S2, sensors, fim_prior=np.stack([np.eye(2) * 1e-2] * 2))
    assert not cold.warm_started
    assert warm.iterations <= cold.iterations
    assert warm.objective == pytest.approx(cold.objective, abs=1e-2)


@pytest.mark.parametrize("solver, options, status", [("ipopt", {"max_iter": 1}, "Maximum_Iterations"), ("fatrop", {"max_iter": 0}, "MaxIterExceeded")])
def test_injected_solver_failure_falls_back_to_the_myopic_step(solver, options, status):
    scenario = _two_close_teams()
    P, H, S, sensors = _state(scenario)
    failing = RecedingHorizonPlanner(scenario, horizon=10, solver=solver, solver_options=options, rescue=False, cold_start=solver)
    plan = failing.plan(P, H, S, sensors)
    assert plan.fallback and not plan.success
    assert status in plan.status
    myopic = MyopicPlanner(scenario).plan(P, H, S, sensors)
    np.testing.assert_allclose(plan.positions, myopic.positions)
    r = simulate(scenario, steps=15, mode="horizon", seed=0, planner=failing)
    # IPOPT stopped after one iteration never converges; fatrop stopped before its first may
    # return a warm start that is feasible and no worse (then flown, and said so).
    assert r.fallback.all() if solver == "ipopt" else all(("accepted" in s) != f for s, f in zip(r.solver_status, r.fallback))
    assert np.all(np.isfinite(r.positions))
    np.testing.assert_allclose(np.linalg.norm(np.diff(r.positions, axis=0), axis=-1), scenario.step_length, rtol=1e-9)


def test_a_failed_fatrop_solve_is_rescued_by_ipopt():
    scenario = _two_close_teams()
    P, H, S, sensors = _state(scenario)
    plan = RecedingHorizonPlanner(scenario, horizon=10, solver_options={"max_iter": 0}, cold_start="fatrop").plan(P, H, S, sensors)
    assert plan.success and not plan.fallback and plan.solver == "ipopt"
    # no zone, area or hard circle: nothing for the relaxed retry to relax, IPOPT rescues
    assert plan.status == "MaxIterExceeded (infeasible point); ipopt: Solve_Succeeded"


def test_a_cold_start_is_solved_by_ipopt_and_the_warm_ones_by_fatrop():
    scenario = _two_close_teams()
    P, H, S, sensors = _state(scenario)
    planner = RecedingHorizonPlanner(scenario, horizon=10)
    first = planner.plan(P, H, S, sensors)
    assert first.success and first.solver == "ipopt" and not first.warm_started
    by_fatrop = RecedingHorizonPlanner(scenario, horizon=10, cold_start="fatrop").plan(P, H, S, sensors)
    assert by_fatrop.success and by_fatrop.solver == "fatrop"
    assert first.objective == pytest.approx(by_fatrop.objective, abs=1e-3)  # the same NLP, two forms
    second = planner.plan(first.positions, first.headings, S, sensors)
    assert second.warm_started and second.success and second.solver == "fatrop" and "ipopt" not in second.status
    planner.reset()
    assert planner.plan(second.positions, second.headings, S, sensors).solver == "ipopt"


def test_a_failed_cold_ipopt_solve_is_followed_by_fatrop_and_not_asked_again():
    scenario = _two_close_teams()
    P, H, S, sensors = _state(scenario)
    plan = RecedingHorizonPlanner(scenario, horizon=10, ipopt_options={"max_iter": 1}).plan(P, H, S, sensors)
    assert plan.success and plan.solver == "fatrop"
    assert plan.status.startswith("ipopt (cold): Maximum_Iterations") and plan.status.endswith("; fatrop: Success")
    both = RecedingHorizonPlanner(scenario, horizon=10, ipopt_options={"max_iter": 1}, solver_options={"max_iter": 0}).plan(P, H, S, sensors)
    assert both.fallback and both.status.count("ipopt") == 1  # the rescue does not ask IPOPT from the same start again
    assert "fatrop: MaxIterExceeded" in both.status
    np.testing.assert_allclose(both.positions, MyopicPlanner(scenario).plan(P, H, S, sensors).positions)


def test_horizon_result_fields(horizon_run):
    _, planner, r = horizon_run
    assert r.solver_status.shape == (160,) and r.solver_iterations.shape == (160,)
    assert np.all(r.solver_time > 0) and np.all(r.planning_time >= r.solver_time)
    assert r.metadata["mode"] == "horizon" and r.metadata["horizon"] == 20
    assert r.metadata["solver"] == planner.solver and r.metadata["jit"] is False


def test_bad_arguments():
    scenario = close_scenario()
    with pytest.raises(ValueError, match="horizon"):
        RecedingHorizonPlanner(scenario, horizon=0)
    with pytest.raises(ValueError, match="min_separation"):
        RecedingHorizonPlanner(scenario, min_separation=-1.0)
    with pytest.raises(ValueError, match="blocks"):
        RecedingHorizonPlanner(scenario, horizon=3, blocks=(2, 1, 1))
    with pytest.raises(ValueError, match="cold_start"):
        RecedingHorizonPlanner(scenario, cold_start="snopt")
    with pytest.raises(ValueError, match="cold_start"):
        RecedingHorizonPlanner(scenario, solver="ipopt", cold_start="fatrop")
    with pytest.raises(ValueError, match="proximal"):
        RecedingHorizonPlanner(scenario, proximal=-1e-3)
    with pytest.raises(ValueError, match="proximal"):
        RecedingHorizonPlanner(scenario, proximal=float("nan"))
    with pytest.raises(ValueError, match="proximal"):
        RecedingHorizonPlanner(scenario, solver="ipopt", proximal=1e-3)
    with pytest.raises(TypeError, match="proximal"):
        RecedingHorizonPlanner(scenario, proximal="big")
    with pytest.raises(TypeError, match="ipopt_options"):
        RecedingHorizonPlanner(scenario, ipopt_options=[("max_iter", 3)])
