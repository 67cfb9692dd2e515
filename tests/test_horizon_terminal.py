"""The horizon objective's terminal term: ``terminal="fixed"`` and ``terminal="time_left"``.

The NLP objective of both forms is checked against an independent computation in numpy from
:func:`models.hybrid_fim` at the planned nodes: per team ``log det((prior + sum_j m_j Phi(p_j)
+ (m_H + M) Phi(p_H)) / scale) + w / span sum_j m_j shaping_j`` with ``M = max(steps_left -
span, 0)`` (time left) or ``3 span`` (fixed), and the shaping terms (range force, threat and
collision factors, in the NLP's kilometres) written out here. A dynamic team's kinds are
the NLP's parameters (``sensor_masks``): node by node and at the terminal, checked the same way.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from models import hybrid_fim
from models.fim import sensor_masks
from planner import RecedingHorizonPlanner, simulate
from planner.scenario.layout import check_plan_inputs
from planner.scenario.model import DYNAMIC
from planner.steering.horizon_nlp import node_states, pack
from planner.steering.nlp_parameters import MASKED

from conftest import load


@pytest.fixture(scope="module")
def fig1e_state():
    """fig1e 60 steps in (both teams approaching, threats and the other team near), with information gathered."""
    scenario = load("fig1e_mixed.toml")
    r = simulate(scenario, steps=60, seed=0)
    k = 60
    priors = np.stack([np.array([[3e-6, 1e-6], [1e-6, 2e-6]]), np.array([[1e-6, -4e-7], [-4e-7, 5e-6]])])
    sensors = tuple(kk for t in scenario.teams for kk in t.sensors)
    return scenario, (r.positions[k], r.headings[k], r.estimates[k], sensors, priors)


def _log_clear(distance, scale):
    return math.log(-math.expm1(-distance / scale))


def expected_objective(scenario, planner, P, S, priors, pos, terminal, team_sensors=None, node_sensors=None, terminal_sensors=None,
                       criterion="sum") -> float:
    """The objective at node positions ``pos`` (H, U, 2), m, computed here from the models alone.

    ``team_sensors``: each team's kinds at the step (default its own); ``node_sensors[j]``:
    each team's kinds of node ``j``'s measurements, ``terminal_sensors``: of the ``terminal``
    measurements at the final node (default the step's). ``criterion="steps"``: the information
    term is ``(sum_j m_j log det(Phi_j / scale) + M log det(Phi_terminal / scale)) / (span + M)``.
    """
    noise = scenario.noise
    blocks, span = planner.blocks, planner.span
    team_of = scenario.team_of_uav
    team_sensors = team_sensors or [team.sensors for team in scenario.teams]
    km = 1000.0
    total = 0.0
    for i, team in enumerate(scenario.teams):
        own = np.flatnonzero(team_of == i)
        sensors = team_sensors[i]
        F_now = hybrid_fim(P[own], sensors, S[i], noise)
        planned = (span + terminal) * np.trace(F_now)
        gathered = np.trace(priors[i])
        scale = gathered if gathered > 0 else planned
        w = planned / (planned + gathered)
        info = priors[i].copy()
        shaping = steps = 0.0
        for j, m in enumerate(blocks):
            Pj = pos[j]
            F_j = hybrid_fim(Pj[own], sensors if node_sensors is None else node_sensors[j][i], S[i], noise)
            info = info + m * F_j
            steps += m * math.log(np.linalg.det(F_j / scale))
            if j == len(blocks) - 1:
                F_t = hybrid_fim(Pj[own], sensors if terminal_sensors is None else terminal_sensors[i], S[i], noise)
                info = info + terminal * F_t
                steps += terminal * math.log(np.linalg.det(F_t / scale))
            r = np.linalg.norm(Pj[own] - S[i], axis=1) / km
            value = -math.log(np.sum(r ** team.beta))
            for a in own:
                for c, kappa in zip(scenario.threat_centers, scenario.threat_kappas):
                    value += _log_clear(np.linalg.norm(Pj[a] - c) / km, kappa / km)
            for x, a in enumerate(own):
                for b in own[x + 1 :]:
                    value += _log_clear(np.linalg.norm(Pj[a] - Pj[b]) / km, scenario.clearance / km)
                for b in np.flatnonzero(team_of != i):
                    value += _log_clear(np.linalg.norm(Pj[a] - Pj[b]) / km, scenario.clearance / km)
            shaping += m * value
        information = math.log(np.linalg.det(info / scale)) if criterion == "sum" else steps / (span + terminal)
        total += information + w * shaping / span
    return total


@pytest.mark.parametrize("steps_left", [1500, 60])
def test_time_left_objective_of_both_forms_against_an_independent_computation(fig1e_state, steps_left):
    """``M = max(steps_left - span, 0)``: 1420 measurements at the final node, and none near the mission's end."""
    scenario, state = fig1e_state
    lifted = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt", constraint_set="all", terminal="time_left")
    stage = RecedingHorizonPlanner(scenario, horizon=20, terminal="time_left")
    P, H, S, ts, priors = check_plan_inputs(lifted.layout, *state)
    terminal = max(steps_left - lifted.span, 0)
    assert lifted.terminal_count(steps_left) == stage.terminal_count(steps_left) == terminal
    for planner in (lifted, stage):
        planner._team_sensors_now = ts
    p = lifted._parameters(P, H, S, priors, steps_left=steps_left)
    np.testing.assert_array_equal(p, stage._parameters(P, H, S, priors, steps_left=steps_left))
    rollout = lifted._rollout(P, H, S, ts)
    psi, pos = node_states(lifted.blocks, scenario.step_length, P, H, rollout)
    want = expected_objective(scenario, lifted, P, S, priors, pos, terminal)
    got_lifted = float(lifted.problem(ts).objective(pack(lifted.problem(ts), psi, pos, p), p))
    nlp = stage.problem(ts)
    got_stage = float(nlp.objective(nlp.from_nodes(H, rollout[stage._ends], p), p))
    assert got_lifted == pytest.approx(want, rel=1e-9, abs=1e-9)
    assert got_stage == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_fixed_terminal_is_four_and_a_half_spans_and_ignores_steps_left(fig1e_state):
    scenario, state = fig1e_state
    planner = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt", constraint_set="all")
    P, H, S, ts, priors = check_plan_inputs(planner.layout, *state)
    planner._team_sensors_now = ts
    assert planner.terminal_count() == planner.terminal_count(5) == 4.5 * planner.span == 360
    p = planner._parameters(P, H, S, priors)
    np.testing.assert_array_equal(p, planner._parameters(P, H, S, priors, steps_left=5))
    rollout = planner._rollout(P, H, S, ts)
    psi, pos = node_states(planner.blocks, scenario.step_length, P, H, rollout)
    prob = planner.problem(ts)
    want = expected_objective(scenario, planner, P, S, priors, pos, 360)
    assert float(prob.objective(pack(prob, psi, pos, p), p)) == pytest.approx(want, rel=1e-9, abs=1e-9)
    assert RecedingHorizonPlanner(scenario, horizon=4, terminal_steps=7.0).terminal_count(1000) == 7.0


def _masks(kinds_by_column) -> np.ndarray:
    """(U, 3 (H + 1)) masks of each column's kinds (every UAV's, in order)."""
    return np.concatenate([sensor_masks(kinds) for kinds in kinds_by_column], axis=1)


@pytest.mark.parametrize("criterion", ["sum", "steps"])
def test_a_dynamic_teams_kinds_node_by_node_in_both_forms_against_an_independent_computation(fig1e_state, criterion):
    """Team 1 dynamic: its kinds differ from node to node and at the terminal; team 2 keeps its own, one NLP for all.

    With ``criterion="steps"`` (fig1e is instantaneous; the priors then play no part) the same, of each step's log det.
    """
    scenario, state = fig1e_state
    scenario = scenario.replace(teams=(scenario.teams[0].replace(sensors=DYNAMIC), scenario.teams[1]))
    lifted = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt", constraint_set="all", criterion=criterion)
    stage = RecedingHorizonPlanner(scenario, horizon=20, criterion=criterion)
    P, H, S, ts, priors = check_plan_inputs(lifted.layout, *state)
    assert lifted.structure_sensors(ts) == ((MASKED,) * 3, ts[1])
    combos = [("SC", "SC", "AOA"), ("TDOA", "TDOA", "AOA"), ("AOA", "AOA", "AOA"), ("SC", "AOA", "SC"), ("TDOA", "TDOA", "TDOA")]
    nodes = [(combos[j % len(combos)], ts[1]) for j in range(len(lifted.blocks))]
    terminal = (("TDOA", "AOA", "TDOA"), ts[1])
    rollout = lifted._rollout(P, H, S, ts)
    psi, pos = node_states(lifted.blocks, scenario.step_length, P, H, rollout)
    want = expected_objective(scenario, lifted, P, S, priors, pos, 360, ts, nodes, terminal, criterion)
    assert want != pytest.approx(expected_objective(scenario, lifted, P, S, priors, pos, 360, ts, criterion=criterion), rel=1e-3)  # the kinds matter
    other_criterion = {"sum": "steps", "steps": "sum"}[criterion]
    assert want != pytest.approx(expected_objective(scenario, lifted, P, S, priors, pos, 360, ts, nodes, terminal, other_criterion), rel=1e-3)
    for planner in (lifted, stage):
        planner._team_sensors_now = ts
        planner._masks_now = _masks([a + b for a, b in nodes + [terminal]])
    p = lifted._parameters(P, H, S, priors)
    np.testing.assert_array_equal(p, stage._parameters(P, H, S, priors))
    prob = lifted.problem(ts)
    assert float(prob.objective(pack(prob, psi, pos, p), p)) == pytest.approx(want, rel=1e-9, abs=1e-9)
    nlp = stage.problem(ts)
    assert float(nlp.objective(nlp.from_nodes(H, rollout[stage._ends], p), p)) == pytest.approx(want, rel=1e-9, abs=1e-9)
    # Another step allocation: the same NLPs (the kinds are parameters), nothing built.
    builds = (lifted.builds, stage.builds)
    other = (("AOA", "AOA", "AOA"), ts[1])
    assert lifted.problem(other) is prob and stage.problem(other) is nlp and (lifted.builds, stage.builds) == builds


def test_a_dynamic_team_plans_with_the_allocation_at_the_last_plans_nodes(fig2):
    """``"final"``: eq. (21) at the last plan's final node for the terminal measurements; ``"nodes"``: at every node
    too; ``"current"``: the step's kinds everywhere; fixed teams: theirs, and no masks."""
    from planner.allocation import allocate

    team = fig2.replace(teams=(fig2.teams[0],), events=())
    assert team.teams[0].is_dynamic
    S = np.array([team.teams[0].initial_guess])
    first = ("SC", "SC", "SC")
    step = np.tile(sensor_masks(first), (1, 21))
    for setting in ("final", "nodes", "current"):
        planner = RecedingHorizonPlanner(team, horizon=20, terminal_allocation=setting)
        plan = planner.plan(team.uav_positions, team.uav_headings, S, first)
        np.testing.assert_array_equal(planner._masks_now, step)  # no plan before the first: the step's kinds
        planner.plan(plan.positions, plan.headings, S, first)
        masks = planner._masks_now
        if setting == "current":
            np.testing.assert_array_equal(masks, step)
            continue
        final = sensor_masks(allocate(plan.trajectory[-1], S[0], team.noise))
        assert not np.array_equal(final, sensor_masks(first))
        np.testing.assert_array_equal(masks[:, 60:], final)
        ends_prev = np.cumsum(planner.blocks)
        for j, end in enumerate(np.cumsum(planner.blocks) + 1):
            source = int(np.argmin(np.abs(ends_prev - end)))
            wanted = sensor_masks(allocate(plan.trajectory[source], S[0], team.noise)) if setting == "nodes" else sensor_masks(first)
            np.testing.assert_array_equal(masks[:, 3 * j : 3 * j + 3], wanted)
        assert setting == "final" or not np.array_equal(masks[:, :3], sensor_masks(first))
    fixed = load("fig1a_sc_sc.toml")
    planner = RecedingHorizonPlanner(fixed, horizon=4)
    S2 = np.array([t.initial_guess for t in fixed.teams])
    sensors = tuple(k for t in fixed.teams for k in t.sensors)
    plan = planner.plan(fixed.uav_positions, fixed.uav_headings, S2, sensors)
    planner.plan(plan.positions, plan.headings, S2, sensors)
    assert all(t._masks_now is None for t in planner.team_planners())
    with pytest.raises(ValueError, match="terminal_allocation must be one of"):
        RecedingHorizonPlanner(fixed, horizon=4, terminal_allocation="next")


def test_the_planned_allocations_avoid_the_sensors_that_are_out(fig2):
    """``sensors_out``: eq. (21) at the last plan's nodes with the out kinds not allowed (as the step's allocation), and
    without the restriction where nothing permissible avoids them; the closed loop sets it from its dropout events."""
    from planner.allocation import allocate
    from planner.events import SensorDropout

    team = fig2.replace(teams=(fig2.teams[0],), events=())
    S = np.array([team.teams[0].initial_guess])
    first = ("SC", "SC", "SC")
    planner = RecedingHorizonPlanner(team, horizon=20, terminal_allocation="nodes")
    plan = planner.plan(team.uav_positions, team.uav_headings, S, first)
    free = allocate(plan.trajectory[-1], S[0], team.noise)
    out_kind = free[0]
    planner.sensors_out = {0: frozenset({out_kind})}
    planner.plan(plan.positions, plan.headings, S, first)
    allowed = [frozenset({"AOA", "TDOA", "SC"}) - {out_kind}, None, None]
    wanted = allocate(plan.trajectory[-1], S[0], team.noise, allowed=allowed)
    assert wanted[0] != out_kind and wanted != free
    np.testing.assert_array_equal(planner._masks_now[:, 60:], sensor_masks(wanted))
    assert planner._masks_now[0, 3 * np.arange(21) + ("AOA", "TDOA", "SC").index(out_kind)].max() == 0  # nowhere planned
    # Every kind of every UAV out: nothing permissible avoids them, the allocation is the free one.
    planner.discard_plan()
    planner.plan(team.uav_positions, team.uav_headings, S, first)
    planner.sensors_out = {j: frozenset({"AOA", "TDOA", "SC"}) for j in range(3)}
    planner.plan(plan.positions, plan.headings, S, first)
    np.testing.assert_array_equal(planner._masks_now[:, 60:], sensor_masks(free))
    # The closed loop passes the dropouts in force, by the planner's UAV indices.
    dropped = fig2.replace(events=(SensorDropout(uav=4, start=2, stop=3, kind="TDOA"), SensorDropout(uav=1, start=0, kind="SC")))
    loop_planner = RecedingHorizonPlanner(dropped, horizon=4)
    simulate(dropped, steps=3, mode="horizon", planner=loop_planner, seed=0)
    assert loop_planner.sensors_out == {1: frozenset({"SC"}), 4: frozenset({"TDOA"})}  # the last call's, at index 2
    assert loop_planner.planned_apart  # each team's planner gets its own UAVs', by their index in the team
    assert [p.sensors_out for p in loop_planner.team_planners()] == [{1: frozenset({"SC"})}, {1: frozenset({"TDOA"})}]
    simulate(dropped, steps=2, mode="horizon", planner=loop_planner, seed=0)
    assert loop_planner.sensors_out == {1: frozenset({"SC"})}  # at index 1, before uav 4's


def test_steps_criterion_of_fixed_teams_and_its_checks(fig1e_state):
    """``criterion="steps"`` with fixed teams in both forms against numpy; refused in cumulative mode and when unknown."""
    scenario, state = fig1e_state
    lifted = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt", constraint_set="all", criterion="steps")
    stage = RecedingHorizonPlanner(scenario, horizon=20, criterion="steps")
    P, H, S, ts, priors = check_plan_inputs(lifted.layout, *state)
    for planner in (lifted, stage):
        planner._team_sensors_now = ts
    p = lifted._parameters(P, H, S, priors)
    rollout = lifted._rollout(P, H, S, ts)
    psi, pos = node_states(lifted.blocks, scenario.step_length, P, H, rollout)
    want = expected_objective(scenario, lifted, P, S, priors, pos, 360, criterion="steps")
    prob = lifted.problem(ts)
    assert float(prob.objective(pack(prob, psi, pos, p), p)) == pytest.approx(want, rel=1e-9, abs=1e-9)
    nlp = stage.problem(ts)
    assert nlp.structure["criterion"] == "steps"
    assert float(nlp.objective(nlp.from_nodes(H, rollout[stage._ends], p), p)) == pytest.approx(want, rel=1e-9, abs=1e-9)
    with pytest.raises(ValueError, match="needs information = 'instantaneous'"):
        RecedingHorizonPlanner(scenario.replace(information="cumulative"), horizon=4, criterion="steps")
    with pytest.raises(ValueError, match="criterion must be one of"):
        RecedingHorizonPlanner(scenario, horizon=4, criterion="mean")


def test_time_left_needs_the_steps_left_and_checks_its_arguments():
    scenario = load("fig1a_sc_sc.toml")
    planner = RecedingHorizonPlanner(scenario, horizon=4, terminal="time_left")
    S = np.array([t.initial_guess for t in scenario.teams])
    sensors = tuple(k for t in scenario.teams for k in t.sensors)
    with pytest.raises(ValueError, match="steps_left"):
        planner.plan(scenario.uav_positions, scenario.uav_headings, S, sensors)
    with pytest.raises(ValueError, match="steps_left"):
        planner.plan(scenario.uav_positions, scenario.uav_headings, S, sensors, steps_left=-1)
    plan = planner.plan(scenario.uav_positions, scenario.uav_headings, S, sensors, steps_left=100)
    assert plan.positions.shape == (6, 2)
    with pytest.raises(ValueError, match="terminal must be one of"):
        RecedingHorizonPlanner(scenario, horizon=4, terminal="mission")
    with pytest.raises(ValueError, match="terminal_steps applies"):
        RecedingHorizonPlanner(scenario, horizon=4, terminal="time_left", terminal_steps=10.0)


def test_the_closed_loop_tells_the_planner_the_steps_left():
    """At index k of a run of N steps the planner is told N - k; a lost UAV's re-plan keeps the setting."""
    scenario = load("fig1a_sc_sc.toml")
    seen = []

    class Recording(RecedingHorizonPlanner):
        def _plan(self, *args, steps_left=None):
            seen.append((steps_left, self.terminal_count(steps_left)))
            return super()._plan(*args, steps_left=steps_left)

    planner = Recording(scenario, horizon=4, terminal="time_left")
    simulate(scenario, steps=5, seed=0, planner=planner)
    span = planner.span
    # The teams are far apart: each call is planned by the two team planners (of the same class), told the same.
    assert planner.planned_apart
    assert seen == [(n, float(max(n - span, 0))) for n in (5, 4, 3, 2, 1) for _ in range(3)]
    assert planner.for_scenario(scenario).terminal == "time_left"
