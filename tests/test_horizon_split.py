"""Each team planned by its own NLP while the teams are far apart (``split_teams``, planner/steering/horizon_split.py).

The premise is checked against the joint NLP itself: at a split plan's nodes, the joint
NLP's objective is the sum of the teams' objectives (the cross-team soft factors are 1),
and the two solve to the same plan. The switch between split and joint plans is checked on
the distances it is defined by, and on a closed loop whose teams cross paths.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load
from safety_oracles import check_run

from planner import RecedingHorizonPlanner, simulate
from planner.steering.horizon_nlp import pack, turn_bounds
from planner.steering.horizon_split import JOIN_WITHIN, SPLIT_FROM, merged


def test_the_joint_objective_at_a_split_plan_is_the_sum_of_the_teams(fig1a_state):
    """The decomposition is exact, not approximate: the joint NLP evaluated at the split plan's nodes."""
    scenario, (P, H, S, sensors, priors) = fig1a_state
    split = RecedingHorizonPlanner(scenario, horizon=20)
    plan = split.plan(P, H, S, sensors, fim_prior=priors)
    assert plan.success and split.planned_apart and not plan.fallback
    joint = RecedingHorizonPlanner(scenario, horizon=20, split_teams=False, solver="ipopt")
    joint._team_sensors_now = tuple(tuple(t.sensors) for t in scenario.teams)
    problem = joint.problem(joint._team_sensors_now)
    p = joint._parameters(P, H, S, priors)
    x = pack(problem, np.unwrap(plan.heading_trajectory, axis=0), plan.trajectory, p)
    f, g = problem.evaluate(x, p)
    assert float(f) == pytest.approx(plan.objective, rel=1e-12)
    lbg, ubg = turn_bounds(problem, joint.blocks, scenario.max_turn)  # and it meets every joint row, the cross-team ones too
    g = np.asarray(g).ravel()
    assert np.all(g >= lbg - 1e-6) and np.all(g <= ubg + 1e-6)
    teams = [t.plan(P[sl], H[sl], S[i : i + 1], sensors[sl], fim_prior=priors[i : i + 1]) for i, (t, sl) in
             enumerate(zip(RecedingHorizonPlanner(scenario, horizon=20).team_planners(), split.layout.slices))]
    assert plan.objective == pytest.approx(sum(t.objective for t in teams), rel=1e-9)


def test_split_and_joint_plans_agree(fig1a_state):
    """The same optimum from both, cold (IPOPT) and then warm (fatrop, from each one's shifted plan)."""
    scenario, (P, H, S, sensors, priors) = fig1a_state
    joint = RecedingHorizonPlanner(scenario, horizon=20, split_teams=False)
    split = RecedingHorizonPlanner(scenario, horizon=20)
    for call in range(2):
        a = joint.plan(P, H, S, sensors, fim_prior=priors)
        b = split.plan(P, H, S, sensors, fim_prior=priors)
        assert a.success and b.success and split.planned_apart and not joint.planned_apart
        assert a.warm_started == b.warm_started == (call == 1)
        assert b.objective == pytest.approx(a.objective, abs=5e-3)
        assert np.linalg.norm(b.positions - a.positions, axis=1).max() < 5.0  # m, of a 60 m step
        assert b.trajectory.shape == a.trajectory.shape == (20, 6, 2)
        P, H = b.positions, b.headings


def test_ipopt_plans_the_teams_apart_too(fig1a_state):
    scenario, (P, H, S, sensors, priors) = fig1a_state
    a = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt", split_teams=False).plan(P, H, S, sensors, fim_prior=priors)
    planner = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt")
    b = planner.plan(P, H, S, sensors, fim_prior=priors)
    assert planner.planned_apart and a.success and b.success and a.solver == b.solver == "ipopt"
    assert b.objective == pytest.approx(a.objective, abs=5e-3)
    assert np.linalg.norm(b.positions - a.positions, axis=1).max() < 5.0


def test_the_split_plan_adds_up_the_teams_plans(fig1a_state):
    scenario, (P, H, S, sensors, priors) = fig1a_state
    split = RecedingHorizonPlanner(scenario, horizon=20)
    seen = []
    for team in split.team_planners():
        method = team._plan

        def spy(*args, _method=method, **kw):
            seen.append(_method(*args, **kw))
            return seen[-1]

        team._plan = spy
    plan = split.plan(P, H, S, sensors, fim_prior=priors)
    assert len(seen) == 2 and split.planned_apart
    assert plan.iterations == seen[0].iterations + seen[1].iterations > 0
    assert plan.solver_time == pytest.approx(seen[0].solver_time + seen[1].solver_time)
    np.testing.assert_array_equal(plan.trajectory[:, :3], seen[0].trajectory)
    np.testing.assert_array_equal(plan.trajectory[:, 3:], seen[1].trajectory)
    assert plan.solve_time >= plan.solver_time


def test_merged_names_differing_statuses_and_pads_fewer_nodes(fig1a_state):
    scenario, (P, H, S, sensors, priors) = fig1a_state
    split = RecedingHorizonPlanner(scenario, horizon=20)
    a, b = (t.plan(P[sl], H[sl], S[i : i + 1], sensors[sl], fim_prior=priors[i : i + 1])
            for i, (t, sl) in enumerate(zip(split.team_planners(), split.layout.slices)))
    from dataclasses import replace

    short = replace(b, status="MaxIterExceeded (feasible, accepted)", trajectory=b.trajectory[:5], heading_trajectory=b.heading_trajectory[:5],
                    fallback=True, success=False, nodes=5)
    m = merged([a, short], split.layout, ["team 1", "team 2"])
    assert m.status == f"team 1: {a.status} | team 2: MaxIterExceeded (feasible, accepted)"
    assert m.fallback and not m.success and m.nodes == 20 and m.trajectory.shape == (20, 6, 2)
    assert np.isnan(m.trajectory[5:, 3:]).all() and not np.isnan(m.trajectory[:, :3]).any()
    assert merged([a, a], split.layout, ["team 1", "team 2"]).status == a.status


def test_the_teams_plan_apart_only_beyond_the_reach_with_hysteresis(fig1a_state):
    scenario, (P, H, S, sensors, priors) = fig1a_state
    planner = RecedingHorizonPlanner(scenario, horizon=20)
    reach, sep = planner.reach, planner.min_separation
    split = planner._split

    def at(gap):  # team 2's UAVs moved so that the closest cross-team pair is `gap` beyond min_separation
        Q = P.copy()
        d = np.linalg.norm(Q[:3, None] - Q[None, 3:], axis=-1)
        a, b = np.unravel_index(np.argmin(d), d.shape)
        u = (Q[3 + b] - Q[a]) / d[a, b]
        Q[3:] += (sep + gap - d[a, b]) * u
        assert np.linalg.norm(Q[:3, None] - Q[None, 3:], axis=-1).min() == pytest.approx(sep + gap)
        return split.applies(Q)

    assert not at((SPLIT_FROM - 0.05) * reach)  # starts joint; not yet far enough to split
    assert at((SPLIT_FROM + 0.05) * reach)
    assert at((JOIN_WITHIN + 0.05) * reach)  # split until within JOIN_WITHIN reaches
    assert not at((JOIN_WITHIN - 0.05) * reach)
    assert not at((SPLIT_FROM - 0.05) * reach)
    assert RecedingHorizonPlanner(scenario, horizon=20, split_teams=False)._split is None
    assert RecedingHorizonPlanner(load("fig2_dynamic.toml"), horizon=20)._split is not None
    with pytest.raises(TypeError, match="split_teams"):
        RecedingHorizonPlanner(scenario, horizon=20, split_teams="yes")


def test_teams_crossing_paths_are_planned_together_before_they_meet():
    """fig1a's teams cross paths about 600 s in: every call within the joining distance is a joint plan, and the run keeps them apart."""
    scenario = load("fig1a_sc_sc.toml")
    apart = []

    class Recording(RecedingHorizonPlanner):
        def _plan(self, P, *args, **kw):
            plan = super()._plan(P, *args, **kw)
            if self.split_teams:
                cross = np.linalg.norm(P[:3, None] - P[None, 3:], axis=-1).min()
                apart.append((self.planned_apart, cross))
            return plan

    planner = Recording(scenario, horizon=10)  # 40 s ahead: a shorter reach than H = 20's, the same rule
    r = simulate(scenario, steps=720, seed=0, planner=planner)
    flags, cross = np.array([a for a, _ in apart]), np.array([c for _, c in apart])
    limit = planner.min_separation + JOIN_WITHIN * planner.reach
    assert flags[:100].all() and not flags.all()  # apart at first, together for a while
    assert np.all(cross[flags] > limit)
    P = r.positions
    assert np.linalg.norm(P[:, :3, None] - P[:, None, 3:], axis=-1).min() >= scenario.min_separation
    check_run(r, scenario)  # independent of the safety layer: every pair on the executed chords from the saved positions
    assert np.count_nonzero(r.fallback) <= 5


def test_a_discarded_plan_is_not_warm_started_in_any_team(fig1a_state):
    scenario, (P, H, S, sensors, priors) = fig1a_state
    planner = RecedingHorizonPlanner(scenario, horizon=20)
    plan = planner.plan(P, H, S, sensors, fim_prior=priors)
    again = planner.plan(plan.positions, plan.headings, S, sensors, fim_prior=priors)
    assert again.warm_started
    planner.discard_plan()
    assert not any(t._previous for t in planner.team_planners())
    third = planner.plan(again.positions, again.headings, S, sensors, fim_prior=priors)
    assert not third.warm_started and third.success


def _keep_out_ahead(planner, plan, P, H, S, uav):
    """Team estimates that put ``uav``'s keep-out circle ahead of its planned step, where the state is safe but the step is not.

    Found with the layer itself (the circle moved out along the step until the current state
    is safe while the layer still refuses the plan): the test is of what happens next.
    """
    layer = planner.myopic.safety
    team = int(planner.scenario.team_of_uav[uav])
    radius = planner.scenario.teams[team].hard_radius
    ahead = (plan.positions[uav] - P[uav]) / np.linalg.norm(plan.positions[uav] - P[uav])
    for t in np.arange(0.0, 1000.0, 2.0):
        S_t = S.copy()
        S_t[team] = plan.positions[uav] + (radius + t) * ahead
        if layer.state_sides(P, H, S_t) is not None and not layer.admissible(P, H, plan.headings, S_t, proposed_positions=plan.positions, commit=False):
            return team, S_t
    raise AssertionError("no such circle")


def test_a_split_step_failing_certification_sends_only_the_failing_team_to_the_myopic_step(fig1a_state):
    """Team 1's step enters its keep-out circle; team 2's plan is flown as planned and keeps its warm start.

    Team 1's certified step is the same as where both teams fail (the teams are ~30 km apart:
    nothing couples them), and its chord keeps clear of the circle, checked from the
    positions alone.
    """
    from safety_oracles import chord_distance_to_point

    scenario, (P, H, S, flat, priors) = fig1a_state
    sensors = tuple(tuple(t.sensors) for t in scenario.teams)
    planner = RecedingHorizonPlanner(scenario, horizon=20)
    plan = planner._plan(P, H, S, sensors, priors)
    assert planner.planned_apart and not plan.fallback
    team, S_bad = _keep_out_ahead(planner, plan, P, H, S, 0)
    centre = S_bad[team]
    out = planner.certified(plan, P, H, S_bad, sensors, priors)
    one, two = scenario.team_slices
    assert out.fallback and not out.success
    assert "failed certification, team 1: myopic step" in out.status
    np.testing.assert_array_equal(out.positions[two], plan.positions[two])
    np.testing.assert_array_equal(out.trajectory[1:, two], plan.trajectory[1:, two])
    assert np.isnan(out.trajectory[1:, one]).all()
    assert not out.unsafe.any()
    for u in range(one.start, one.stop):
        assert chord_distance_to_point(P[u], out.positions[u], centre) >= scenario.teams[team].hard_radius
    t1, t2 = planner.team_planners()
    assert t1._previous is None and t2._previous is not None  # only team 1 starts afresh

    # Both teams failing: every UAV takes the myopic step; team 1's is the same as above.
    both = RecedingHorizonPlanner(scenario, horizon=20)
    plan_b = both._plan(P, H, S, sensors, priors)
    team_b, S_b = _keep_out_ahead(both, plan_b, P, H, S_bad, 3)
    S_both = S_bad.copy()
    S_both[team_b] = S_b[team_b]
    out_b = both.certified(plan_b, P, H, S_both, sensors, priors)
    assert out_b.status.endswith("(failed certification: myopic step)")
    assert all(t._previous is None for t in both.team_planners())
    np.testing.assert_allclose(out_b.positions[one], out.positions[one], rtol=0, atol=1e-9)
    assert np.abs(out_b.positions[two] - plan_b.positions[two]).max() > 1.0  # team 2 really changed there


def test_the_closed_loop_keeps_the_plan_of_a_team_whose_own_step_passes(monkeypatch):
    """In a run, a step whose team 1 fails certification: team 2 flies its plan and warm-starts from it; team 1 starts afresh."""
    from planner.steering.safety import SafetyLayer

    scenario = load("fig1a_sc_sc.toml")
    admissible = SafetyLayer.admissible
    seen, teams = [], []
    k = 4

    def refuse_team_1_at_step_k(self, P, H, proposed, S, active=None, **kw):
        # The certification of step k refuses whatever includes team 1's UAVs.
        if len(seen) == k + 1 and (active is None or np.asarray(active)[:3].any()):
            return False
        return admissible(self, P, H, proposed, S, active=active, **kw)

    class Recording(RecedingHorizonPlanner):
        def _plan(self, *args, **kw):
            plan = super()._plan(*args, **kw)
            if self.split_teams:  # the parent
                seen.append(plan)
            else:  # its team planners (of the same class)
                teams.append((len(seen), self.scenario.teams[0].name, plan.warm_started))
            return plan

    monkeypatch.setattr(SafetyLayer, "admissible", refuse_team_1_at_step_k)
    r = simulate(scenario, steps=8, seed=0, planner=Recording(scenario, horizon=20), mode="horizon")
    assert r.solver_status[k].endswith("(failed certification, team 1: myopic step)")
    assert np.flatnonzero(r.fallback).tolist() == [k]
    np.testing.assert_allclose(r.positions[k + 1, 3:], seen[k].positions[3:], rtol=0, atol=1e-9)  # team 2 as planned
    assert np.abs(r.positions[k + 1, :3] - seen[k].positions[:3]).max() > 1e-3  # team 1 not
    assert [(name, warm) for step, name, warm in teams if step == k + 1] == [("team 1", False), ("team 2", True)]
