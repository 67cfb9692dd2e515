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
