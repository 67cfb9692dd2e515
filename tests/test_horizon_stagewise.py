"""The stage-wise horizon NLP (fatrop): the same problem as the lifted NLP (IPOPT), solvers agree,
every hard constraint holds at the returned points, the smooth geometry is conservative."""

from dataclasses import replace

import numpy as np
import pytest

from planner import NoFlyZone, RecedingHorizonPlanner, Threat, simulate
from planner.scenario.layout import check_plan_inputs
from planner.steering import jit as jit_module
from planner.steering import nlp_geometry as geo
from planner.steering import stagewise_nlp as sw
from planner.steering.horizon_nlp import node_states, pack, step_headings
from planner.steering.kinematics import wrap_angle
from planner.steering.safety import turn_centres
from planner.steering.stagewise_bounds import relaxed_bounds
from planner.steering.stagewise_nlp import build_stagewise

from conftest import load
from helpers import close_scenario
from safety_oracles import check_run


def _start(scenario):
    S = np.array([t.initial_guess for t in scenario.teams])
    sensors = tuple(k for t in scenario.teams for k in t.sensors)
    return scenario.uav_positions, scenario.uav_headings, S, sensors


def _margins(g, lbg, ubg):
    """Each row's distance to its bound (positive inside): the stage-wise NLP's scaled rows are these."""
    return np.where(np.isfinite(lbg), g - lbg, ubg - g)


def test_both_forms_are_the_same_nlp_at_the_same_point(fig1a_state):
    """Objective, keep-out, separation and escape rows of the two forms agree at the myopic rollout."""
    scenario, (P, H, S, sensors, priors) = fig1a_state
    lifted = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt", constraint_set="all")
    stage = RecedingHorizonPlanner(scenario, horizon=20)
    P, H, S, ts, priors = check_plan_inputs(lifted.layout, P, H, S, sensors, priors)
    for planner in (lifted, stage):
        planner._team_sensors_now = ts
    p = lifted._parameters(P, H, S, priors)
    np.testing.assert_array_equal(p, stage._parameters(P, H, S, priors))
    rollout = lifted._rollout(P, H, S, ts)
    psi, pos = node_states(lifted.blocks, scenario.step_length, P, H, rollout)
    prob = lifted.problem(ts)
    x_cur = pack(prob, psi, pos, p)
    nlp = stage.problem(ts)
    x_sw = nlp.from_nodes(H, rollout[stage._ends], p)
    assert float(nlp.objective(x_sw, p)) == pytest.approx(float(prob.objective(x_cur, p)), rel=1e-12, abs=1e-10)
    _, pos_sw, _ = nlp.states_of(x_sw)
    np.testing.assert_allclose(pos_sw, pos, atol=1e-6)
    g_cur = _margins(np.array(prob.constraints(x_cur, p)).ravel(), prob.lbg, prob.ubg)
    g_sw = np.array(nlp.constraints(x_sw, p)).ravel() * nlp.row_scale
    per, U = prob.per_step_g, nlp.n_uavs
    for j in range(nlp.horizon):
        cur = g_cur[j * per + 3 * U : (j + 1) * per]  # after the node's turn and dynamics rows
        mine = g_sw[nlp.path_rows[j]]
        np.testing.assert_allclose(mine[: cur.size], cur, rtol=1e-10, atol=1e-10)
        if j == 0:  # node 1 also keeps its escape circles: the rows the lifted NLP puts after its nodes
            escape = g_cur[nlp.horizon * per : nlp.horizon * per + prob.n_escape]
            assert escape.size > 0
            np.testing.assert_allclose(mine[cur.size :], escape, rtol=1e-10, atol=1e-10)


def test_fatrop_detects_the_stage_structure(fig1a_state):
    scenario, (P, H, S, sensors, priors) = fig1a_state
    planner = RecedingHorizonPlanner(scenario, horizon=20, cold_start="fatrop", split_teams=False)
    plan = planner.plan(P, H, S, sensors, fim_prior=priors)
    assert plan.success and plan.solver == "fatrop" and plan.nodes == 20
    stats = planner.problem(planner._team_sensors_now).solver_stats("fatrop", sw.STAGEWISE_FATROP)
    assert stats["N"] == 20
    assert list(stats["nx"]) == [6] + [24] * 20  # 3 U + 3 N states per node
    assert list(stats["nu"]) == [0] + [6] * 19 + [0]
    # Planned apart (the teams are some 30 km apart here), each team's NLP has its own stages.
    split = RecedingHorizonPlanner(scenario, horizon=20, cold_start="fatrop")
    assert split.plan(P, H, S, sensors, fim_prior=priors).success and split.planned_apart
    for team in split.team_planners():
        stats = team.problem(team._team_sensors_now).solver_stats("fatrop", sw.STAGEWISE_FATROP)
        assert list(stats["nx"]) == [3] + [12] * 20 and list(stats["nu"]) == [0] + [3] * 19 + [0]


def test_fatrop_and_ipopt_find_the_same_plan(fig1a_state):
    scenario, (P, H, S, sensors, priors) = fig1a_state
    ref = RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt").plan(P, H, S, sensors, fim_prior=priors)
    planner = RecedingHorizonPlanner(scenario, horizon=20, cold_start="fatrop")
    plan = planner.plan(P, H, S, sensors, fim_prior=priors)
    assert ref.success and plan.success and ref.solver == "ipopt" and plan.solver == "fatrop"
    assert plan.objective == pytest.approx(ref.objective, abs=5e-3)
    assert np.linalg.norm(plan.positions - ref.positions, axis=1).max() < 5.0  # m, of a 60 m step
    assert plan.trajectory.shape == (20, 6, 2)
    # a warm second call at the same state (from the shifted plan) finds the same optimum
    again = planner.plan(P, H, S, sensors, fim_prior=priors)
    assert again.warm_started and again.success
    assert again.objective == pytest.approx(plan.objective, abs=1e-3)


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_constraints_hold_at_returned_points_in_closed_loop(solver):
    scenario = close_scenario(("SC", "SC", "AOA"), distance=6500.0)
    planner = RecedingHorizonPlanner(scenario, horizon=12, solver=solver)
    plans = []
    method = type(planner)._plan

    def record(*args):
        plan = method(planner, *args)
        plans.append((args, plan))
        return plan

    planner._plan = record
    r = simulate(scenario, steps=120, mode="horizon", seed=0, planner=planner)
    accepted = [(a, p) for a, p in plans if p.success]
    assert len(accepted) >= 0.9 * len(plans)
    hard = scenario.teams[0].hard_radius
    margin = planner.myopic.keep_out_margin
    relaxed = 0
    retried = [p for _, p in accepted if "relaxed:" in p.status]
    assert len(retried) <= 0.1 * len(accepted)
    for (P, H, S, ts, priors), plan in accepted:
        # Every node keeps the margin beyond the keep-out radius, or (where the estimate moved
        # toward a UAV) as much as the farther of its current loiter circles keeps. A plan of
        # the relaxed retry is held to that at its first node, the step flown (its later nodes
        # keep what its start kept, see test_a_relaxed_retry_is_no_worse_than_its_start).
        nodes = 1 if "relaxed:" in plan.status else len(plan.trajectory)
        d = np.linalg.norm(plan.trajectory[:nodes] - S[0], axis=-1)
        safety = planner.myopic.safety
        circles = np.linalg.norm(turn_centres(P, H, safety.R, safety.phi)[0] - S[0], axis=-1).max(axis=1) - safety.R
        asked = np.minimum(hard + margin, circles - 0.5)
        assert np.all(d >= asked[None] * (1 - 1e-6))
        relaxed += int(np.any(asked < hard + margin))
        turns = wrap_angle(np.diff(np.concatenate([H[None], plan.heading_trajectory]), axis=0))
        assert np.all(np.abs(turns) <= np.array(planner.blocks)[:, None] * scenario.max_turn * (1 + 1e-9) + 1e-12)
        gaps = np.linalg.norm(plan.trajectory[:nodes, :, None] - plan.trajectory[:nodes, None], axis=-1)
        gaps[:, np.arange(3), np.arange(3)] = np.inf
        assert gaps.min() >= scenario.min_separation
    assert relaxed < 0.5 * len(accepted)
    moves = np.linalg.norm(np.diff(r.positions, axis=0), axis=-1)
    np.testing.assert_allclose(moves, scenario.step_length, rtol=1e-9)
    assert r.metadata["solver"] == solver


# --------------------------------------------------------------------------- geometry


def _inside_convex(p, normals, offsets):
    return np.all(p @ normals.T - offsets <= 0.0, axis=-1)


def _point_in_polygon(points, vertices):
    """Even-odd ray casting: the exact test, independent of the half-space form."""
    x, y = points[:, 0], points[:, 1]
    inside = np.zeros(len(points), dtype=bool)
    V = np.asarray(vertices, dtype=float)
    for (x1, y1), (x2, y2) in zip(V, np.roll(V, -1, axis=0)):
        crosses = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (x < xc)
    return inside


def _distance_to_polygon(points, vertices):
    V = np.asarray(vertices, dtype=float)
    best = np.full(len(points), np.inf)
    for a, b in zip(V, np.roll(V, -1, axis=0)):
        ab = b - a
        t = np.clip(((points - a) @ ab) / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return best


def test_convex_halfspaces_rejects_bad_polygons():
    with pytest.raises(ValueError, match="convex"):
        geo.convex_halfspaces([[0, 0], [2, 0], [1, 0.2], [1, 2]])
    with pytest.raises(ValueError, match="collinear"):
        geo.convex_halfspaces([[0, 0], [1, 0], [2, 0]])
    normals, offsets = geo.convex_halfspaces([[0, 0], [0, 1], [1, 1], [1, 0]])  # clockwise is fine
    assert _inside_convex(np.array([0.5, 0.5]), normals, offsets)
    assert not _inside_convex(np.array([1.5, 0.5]), normals, offsets)


def test_convex_pieces_cover_a_concave_polygon_exactly():
    """The pieces of an L and of a comb: each convex, together the polygon (no more, no less)."""
    rng = np.random.default_rng(11)
    shapes = [
        np.array([[0, 0], [4, 0], [4, 4], [3, 4], [3, 1], [0, 1]], float),
        np.array([[0, 0], [6, 0], [6, 3], [5, 3], [5, 1], [4, 1], [4, 3], [2, 3], [2, 1], [1, 1], [1, 3], [0, 3]], float),
    ]
    for V in shapes:
        pieces = geo.convex_pieces(V)
        assert 1 < len(pieces) <= len(V) - 2
        points = rng.uniform(-0.5, 6.5, size=(20000, 2))
        union = np.zeros(len(points), dtype=bool)
        for piece in pieces:
            n, o = geo.convex_halfspaces(piece)  # raises unless convex
            union |= _inside_convex(points, n, o - 1e-12)
        np.testing.assert_array_equal(union, _point_in_polygon(points, V))


@pytest.mark.parametrize("tau", [0.01, 0.1, 0.5])
def test_smooth_no_fly_constraint_is_conservative(tau):
    rng = np.random.default_rng(3)
    for _ in range(20):
        angles = np.sort(rng.uniform(0, 2 * np.pi, rng.integers(3, 9)))
        vertices = np.stack([np.cos(angles), np.sin(angles)], axis=1) * rng.uniform(0.5, 2.0)
        normals, offsets = geo.convex_halfspaces(vertices)
        points = rng.uniform(-3, 3, size=(4000, 2))
        d = points @ normals.T - offsets
        margin = rng.uniform(0.0, 0.3)
        for value in (geo.smooth_max_lower(d, tau), geo.smooth_max_upper(d, tau) - tau * np.log(d.shape[1])):
            assert np.all(value <= d.max(axis=1) + 1e-12)
            ok = value >= margin
            assert not np.any(_point_in_polygon(points[ok], vertices))
            assert np.all(_distance_to_polygon(points[ok], vertices) >= margin - 1e-12)
        # and not needlessly so: off the corners the softmax form is within 1 % of tau of the max
        far = (np.sort(d, axis=1)[:, -1] - np.sort(d, axis=1)[:, -2]) > 8 * tau
        assert np.all(d.max(axis=1)[far] - geo.smooth_max_lower(d[far], tau) <= 0.01 * tau)


def test_smooth_operating_area_is_conservative():
    rng = np.random.default_rng(5)
    pieces = [np.array([[0, 0], [4, 0], [4, 1], [0, 1]], float), np.array([[3, 0], [4, 0], [4, 4], [3, 4]], float)]  # an L
    halfspaces = [geo.convex_halfspaces(v) for v in pieces]
    points = rng.uniform(-1, 5, size=(20000, 2))
    tau, margin = 0.05, 0.1
    values = np.stack([geo.smooth_max_upper(points @ n.T - o, tau) for n, o in halfspaces], axis=1)
    inside_smooth = geo.smooth_min_upper(values, tau) + margin <= 0.0
    exact = np.zeros(len(points), dtype=bool)
    for v in pieces:
        exact |= _point_in_polygon(points, v)
    assert inside_smooth.sum() > 0.5 * exact.sum()
    assert np.all(exact[inside_smooth])
    # the margin is kept from the area's outer boundary
    outer = np.array([[0, 0], [4, 0], [4, 4], [3, 4], [3, 1], [0, 1]], float)
    assert np.all(_distance_to_polygon(points[inside_smooth], outer) >= margin - 1e-9)


def _flown_path(scenario, planner, P, H, plan):
    """Every step of the plan, per step (constant turn rate within a node), m."""
    steps = step_headings(planner.blocks, H, H + np.cumsum(wrap_angle(np.diff(np.concatenate([H[None], plan.heading_trajectory]), axis=0)), axis=0))
    return P[None] + np.cumsum(scenario.step_length * np.stack([np.cos(steps), np.sin(steps)], axis=-1), axis=0)


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_plan_keeps_out_of_a_no_fly_zone_and_its_chords_do_not_cut_it(solver):
    """A concave zone on the direct way to the emitter: every step of every plan stays outside by the margin."""
    base = close_scenario(("SC", "SC", "AOA"), distance=9000.0)
    free_planner = RecedingHorizonPlanner(base, horizon=12, solver=solver)
    free = free_planner.plan(*_start(base))
    centre = free.trajectory[-1, 1]  # on the middle UAV's way, 1.4 km ahead
    zone = centre + 250.0 * np.array([[-1, -1], [1, -1], [1, 1], [0, 0.2], [-1, 1]])  # a notched square
    assert _point_in_polygon(_flown_path(base, free_planner, base.uav_positions, base.uav_headings, free).reshape(-1, 2), zone).any()  # it binds
    scenario = replace(base, no_fly_zones=(NoFlyZone(zone, name="notch"),))
    planner = RecedingHorizonPlanner(scenario, horizon=12, solver=solver, cold_start=solver)  # every call by the solver tested
    P, H, S, sensors = _start(scenario)
    for _ in range(3):
        plan = planner.plan(P, H, S, sensors)
        assert plan.success and not plan.fallback
        flat = _flown_path(scenario, planner, P, H, plan).reshape(-1, 2)
        assert not np.any(_point_in_polygon(flat, zone))
        assert _distance_to_polygon(flat, zone).min() >= 1.0 - 1e-6  # geometry_of keeps a metre
        P, H = plan.positions, plan.headings


def test_the_geometry_is_a_parameter_another_zone_of_the_same_shape_reuses_the_nlp():
    base = close_scenario(("SC", "SC", "AOA"), distance=9000.0)
    square = np.array([[-500, -500], [500, -500], [500, 500], [-500, 500]]) + [0.0, 6000.0]
    a = RecedingHorizonPlanner(replace(base, no_fly_zones=(NoFlyZone(square),)), horizon=6)
    b = RecedingHorizonPlanner(replace(base, no_fly_zones=(NoFlyZone(square + 300.0),)), horizon=6)
    _, _, _, sensors = _start(base)
    ts = (tuple(sensors),)
    assert a.geometry_counts == b.geometry_counts
    assert a.problem(ts) is b.problem(ts)
    assert not np.array_equal(a._geometry_p, b._geometry_p)


def test_hard_threat_circles_hold_between_nodes():
    """A threat's hard circle next to the way in: every flown step keeps out (the node inflation covers the chords)."""
    base = close_scenario(("SC", "SC", "AOA"), distance=9000.0)
    centre = base.uav_positions.mean(axis=0) * 0.8
    scenario = replace(base, threats=(Threat(centre, 1000.0, hard_radius=400.0),))
    planner = RecedingHorizonPlanner(scenario, horizon=12, cold_start="fatrop")  # the stage-wise form's node inflation
    assert dict(planner.geometry_counts)["n_circles"] == 1
    P, H, S, sensors = _start(scenario)
    plan = planner.plan(P, H, S, sensors)
    assert plan.success
    path = _flown_path(scenario, planner, P, H, plan)
    assert np.linalg.norm(path - centre, axis=-1).min() >= 400.0


def test_plan_stays_inside_the_operating_area():
    """An area whose southern edge the plan would cross unconstrained: every planned step stays inside by the margin."""
    base = close_scenario(("SC", "SC", "AOA"), distance=9000.0)
    P, H, S, sensors = _start(base)
    free = RecedingHorizonPlanner(base, horizon=8).plan(P, H, S, sensors)
    edge = free.trajectory[..., 1].min() + 300.0  # the boundary binds
    area = np.array([[-20000.0, edge], [20000.0, edge], [20000.0, 20000.0], [-20000.0, 20000.0]])
    assert P[:, 1].min() > edge + 200.0
    scenario = replace(base, operating_area=area)
    planner = RecedingHorizonPlanner(scenario, horizon=8, cold_start="fatrop")
    for _ in range(2):
        plan = planner.plan(P, H, S, sensors)
        assert plan.success
        path = _flown_path(scenario, planner, P, H, plan)
        assert path[..., 1].min() >= edge + 1.0 - 1e-6
        P, H = plan.positions, plan.headings


def test_geometry_validation():
    with pytest.raises(ValueError, match="radius"):
        geo.Geometry(circles=[([0, 0], -1.0)])
    with pytest.raises(ValueError, match="smoothing"):
        geo.Geometry(smoothing=0.0)
    with pytest.raises(ValueError, match="does not fit"):
        geo.Geometry(circles=[([0, 0], 1.0)]).parameters(0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="nofly_smoothing"):
        build_stagewise((("SC", "SC", "SC"),), (1, 1), 0, nofly_smoothing="max")


def test_jit_falls_back_silently_without_a_compiler(monkeypatch, fig1a_state):
    scenario, (P, H, S, sensors, priors) = fig1a_state
    monkeypatch.setattr(jit_module, "compiler_available", lambda: None)
    planner = RecedingHorizonPlanner(scenario, horizon=5, jit=True)
    first = planner.plan(P, H, S, sensors, fim_prior=priors)  # cold: IPOPT's
    plan = planner.plan(first.positions, first.headings, S, sensors, fim_prior=priors)
    assert plan.success and plan.warm_started and plan.solver == "fatrop"
    assert not plan.jit and not planner.jit_used


def test_the_compiled_objective_and_rows_are_the_virtual_machines(monkeypatch, tmp_path):
    """With JIT, the polish and the start's objective read the compiled nlp_f / nlp_g (unit weights, no
    proximal term): the same numbers as the NLP's own functions in the virtual machine."""
    if jit_module.compiler_available() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("UAVPLAN_JIT_CACHE", str(tmp_path))
    scenario = close_scenario(("SC", "SC", "AOA"), distance=5600.0)
    planner = RecedingHorizonPlanner(scenario, horizon=2, jit=True, cold_start="fatrop")
    P, H, S, sensors = _start(scenario)
    P, H, S, ts, priors = check_plan_inputs(planner.layout, P, H, S, sensors, None)
    planner._team_sensors_now = ts
    problem = planner.problem(ts)
    problem.solver("fatrop", planner._form.options)
    assert problem.jit_used("fatrop")
    p = planner._parameters(P, H, S, priors)
    x = planner._form.start(problem, P, H, S, ts, p, warm=False)[0]
    x = x + np.random.default_rng(0).normal(0.0, 1e-3, x.size)  # off the dynamics: every row non-trivial
    objective, rows = problem.objective_and_rows(x, p, "fatrop")
    want_f, want_g = problem.evaluate(x, p)
    assert objective == pytest.approx(float(want_f), rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(rows, np.array(want_g).ravel(), rtol=1e-12, atol=1e-12)
    assert problem.objective_value(x, p, "fatrop") == pytest.approx(float(want_f), rel=1e-12, abs=1e-12)
    assert problem.objective_and_rows(x, p)[0] == pytest.approx(float(want_f), rel=1e-12, abs=1e-12)  # the VM path


def test_circle_horizon_plans_fewer_nodes_while_circling():
    scenario = close_scenario(("SC", "SC", "AOA"), distance=5600.0)
    planner = RecedingHorizonPlanner(scenario, horizon=12, circle_horizon=4, circle_distance=1000.0)
    P, H, S, sensors = _start(scenario)
    assert planner.circling(P, S)
    plan = planner.plan(P, H, S, sensors)
    assert plan.success and plan.nodes == 4 and plan.trajectory.shape == (4, 3, 2)
    far = RecedingHorizonPlanner(close_scenario(("SC", "SC", "AOA"), distance=9000.0), horizon=12, circle_horizon=4, circle_distance=1000.0)
    assert far.plan(*_start(far.scenario)).nodes == 12
    assert planner.horizon == 12 and planner.for_scenario(scenario).circle_horizon == 4


def test_bad_arguments(fig1a):
    with pytest.raises(ValueError, match="solver"):
        RecedingHorizonPlanner(fig1a, solver="snopt")
    with pytest.raises(ValueError, match="constraint_set"):
        RecedingHorizonPlanner(fig1a, constraint_set="some")
    with pytest.raises(ValueError, match="circle_horizon"):
        RecedingHorizonPlanner(fig1a, horizon=5, circle_horizon=6)
    with pytest.raises(TypeError, match="solver_options"):
        RecedingHorizonPlanner(fig1a, solver_options=[("max_iter", 3)])
    with pytest.raises(ValueError, match="jit"):
        RecedingHorizonPlanner(fig1a, solver="ipopt", jit=True)
    with pytest.raises(TypeError, match="jit"):
        RecedingHorizonPlanner(fig1a, jit="yes")


def test_a_relaxed_retry_is_no_worse_than_its_start():
    """A start that cuts through a no-fly zone: the relaxed bounds move only the zone's (smooth)
    rows, to hold the start inside the solver's bounds; the relaxed solve returns a plan that
    violates no row more than the start did, with an objective no lower; the start itself meets
    the relaxed bounds (the plan of last resort)."""
    base = close_scenario(("SC", "SC", "AOA"), distance=7000.0)
    P, H, S, sensors = _start(base)
    H = np.arctan2(-P[:, 1], -P[:, 0])  # every UAV heads straight at the emitter
    ahead = 0.95 * P[0]  # 350 m ahead of UAV 1, on its way in
    zone = NoFlyZone(ahead + np.array([[-200.0, -200.0], [200.0, -200.0], [200.0, 200.0], [-200.0, 200.0]]), name="box")
    scenario = replace(base, no_fly_zones=(zone,))
    planner = RecedingHorizonPlanner(scenario, horizon=10, cold_start="fatrop")
    planner.plan(P, H, S, sensors)
    problem = planner._previous_problem
    p = planner._parameters(P, H, S, np.zeros((1, 2, 2)))
    x0 = problem.roll(np.zeros((3, problem.horizon)), p)  # straight on: the later nodes cross the zone
    g0 = np.array(problem.constraints(x0, p)).ravel()
    ineq = ~np.array(problem.equality)
    short = problem.row_scale * np.maximum(problem.lbg - g0, g0 - problem.ubg)
    smooth = np.zeros(problem.n_g, dtype=bool)
    smooth[problem.smooth_rows] = True
    assert short[smooth].max() > 0.05 and short[ineq & ~smooth].max() <= 0  # only the zone's rows are violated

    (lbg, ubg), (slbg, subg), relaxed = relaxed_bounds(problem, x0, p, sw.BACKOFF)
    changed = (lbg != problem.lbg) | (ubg != problem.ubg)
    assert relaxed == int(changed.sum()) > 0 and not np.any(changed & ~smooth)
    assert np.all(g0[ineq] > slbg[ineq]) and np.all(g0[ineq] < subg[ineq])
    assert np.all(lbg <= problem.lbg) and np.all(ubg >= problem.ubg)

    sol = planner._form.solve(problem, x0, None, None, p, relax=True)
    assert sol.accepted
    g = np.array(problem.constraints(sol.x, p)).ravel()
    worse = problem.row_scale * (np.maximum(problem.lbg - g, g - problem.ubg) - np.maximum(short / problem.row_scale, 0))
    # no worse than the start (a relaxed row by at most the 2 backoff it was moved beyond it)
    assert worse[ineq & ~smooth].max() <= sw.FEASIBILITY_TOL
    assert np.all(worse[smooth] <= problem.row_scale[smooth] * 2 * sw.BACKOFF + sw.FEASIBILITY_TOL)
    assert np.abs(g[~ineq] - problem.lbg[~ineq]).max() <= sw.FEASIBILITY_TOL  # the dynamics hold
    assert sol.objective >= sol.initial_objective - 1e-9
    kept = planner._form.start_plan(problem, x0, p, sol, sol.initial_objective)
    assert kept.accepted and kept.status.endswith("; start kept") and np.array_equal(kept.x, x0)


def test_horizon_plans_on_where_the_myopic_step_slides_along_a_zone():
    """zones_concave: the myopic layer brings UAVs to within metres of the C-shaped zone; the horizon
    NLP's conservative rows then reject every shifted start (before the relaxed retry: 81 of 700
    steps fell back, all from step 513 on). With the retry it keeps planning, and stays safe."""
    scenario = load("zones_concave.toml")
    planner = RecedingHorizonPlanner(scenario, horizon=20)
    r = simulate(scenario, steps=560, mode="horizon", seed=0, planner=planner)
    assert int(r.fallback[480:].sum()) <= 2
    assert any("relaxed:" in s for s in r.solver_status[480:])
    assert not r.unsafe.any()
    check_run(r, scenario)  # independent of the safety layer: the executed chords from the saved positions


def test_row_weights_move_the_multipliers_not_the_solution(fig1a_state):
    """Rows weighted by any positive weights (here random, up to 1e3): the same plan, the same (unweighted)
    multipliers, and those satisfy the stationarity of the unweighted Lagrangian."""
    import casadi as ca

    from planner.steering.row_weights import WEIGHT_RANGE, row_weights

    scenario, (P, H, S, sensors, priors) = fig1a_state
    # Solved to 1e-6 in the rows (the default stops at fatrop's 1e-4): the solutions compared to 1e-4.
    planner = RecedingHorizonPlanner(scenario, horizon=20, solver_options={"constr_viol_tol": 1e-6})
    P, H, S, ts, priors = check_plan_inputs(planner.layout, P, H, S, sensors, priors)
    planner._team_sensors_now = ts
    problem, form = planner.problem(ts), planner._form
    p = planner._parameters(P, H, S, priors)
    x0 = form.start(problem, P, H, S, ts, p, warm=False)[0]
    plain = form.solve(problem, x0, None, None, p)
    lam0 = np.random.default_rng(3).uniform(0.0, 1e3, problem.n_g)  # as previous multipliers
    weights = row_weights(lam0, problem.equality)
    weighted = form.solve(problem, x0, None, lam0, p)
    assert plain.accepted and weighted.accepted and weights.max() > 900.0
    assert weighted.objective == pytest.approx(plain.objective, abs=1e-4)
    np.testing.assert_allclose(problem.controls_of(weighted.x), problem.controls_of(plain.x), atol=1e-4)
    big = np.abs(plain.lam_g) > 1e-2 * np.abs(plain.lam_g).max()
    np.testing.assert_allclose(weighted.lam_g[big], plain.lam_g[big], rtol=0.05)
    # stationarity of the unweighted Lagrangian in the states (free variables): grad f + J^T lam = 0
    x, pp = problem.nlp["x"], problem.nlp["p"]
    grad = ca.Function("grad", [x, pp], [ca.gradient(problem.nlp["f"], x), ca.jacobian(problem.nlp["g"], x)])
    gf, jac = (np.array(v) for v in grad(weighted.x, p))
    states = problem.state_index.ravel()
    residual = (gf.ravel() + jac.T @ weighted.lam_g)[states]
    assert np.abs(residual).max() < 1e-3 * np.abs(gf.ravel()[states]).max()
    wrong = (gf.ravel() + jac.T @ (weighted.lam_g / weights))[states]  # weighted multipliers, not converted back
    assert np.abs(wrong).max() > 10 * np.abs(residual).max()
    # the weights themselves: |lambda| clipped, equalities and missing multipliers at 1
    np.testing.assert_array_equal(row_weights(None, problem.equality), np.ones(problem.n_g))
    lam = np.array([0.0, -5.0, 2e4, np.nan, 0.3])
    np.testing.assert_array_equal(row_weights(lam, [False, False, False, False, True]), [1.0, 5.0, WEIGHT_RANGE[1], 1.0, 1.0])


def test_the_proximal_term_is_rho_over_two_times_the_turns_moved_and_is_left_out_of_the_objective(fig1a_state):
    """A solve with ``proximal=rho`` is stationary for f + rho/2 |u - u_start|^2 (in the free turns), not
    for f alone; it moves the turns less than a solve without it; its objective is the NLP's at its point."""
    import casadi as ca

    scenario, (P, H, S, sensors, priors) = fig1a_state
    planner = RecedingHorizonPlanner(scenario, horizon=20)
    P, H, S, ts, priors = check_plan_inputs(planner.layout, P, H, S, sensors, priors)
    planner._team_sensors_now = ts
    problem, form = planner.problem(ts), planner._form
    p = planner._parameters(P, H, S, priors)
    x0 = form.start(problem, P, H, S, ts, p, warm=False)[0]
    rho = 50.0
    free = form.solve(problem, x0, None, None, p)
    held = form.solve(problem, x0, None, None, p, proximal=rho)
    assert free.accepted and held.accepted
    assert held.objective == pytest.approx(problem.objective_value(held.x, p), abs=1e-9)
    assert held.objective <= free.objective + 1e-6  # the term costs objective
    u0 = problem.controls_of(x0)
    moved_free, moved_held = np.abs(problem.controls_of(free.x) - u0).max(), np.abs(problem.controls_of(held.x) - u0).max()
    assert moved_held < 0.5 * moved_free
    x, pp = problem.nlp["x"], problem.nlp["p"]
    grad = ca.Function("grad", [x, pp], [ca.gradient(problem.nlp["f"], x), ca.jacobian(problem.nlp["g"], x)])
    gf, jac = (np.array(v) for v in grad(held.x, p))
    gf = gf.ravel()
    lbx, ubx = problem.bounds(planner.layout.max_turn)
    controls = problem.control_index.ravel()
    inside = controls[(held.x[controls] > lbx[controls] + 1e-6) & (held.x[controls] < ubx[controls] - 1e-6)]
    assert inside.size > 0.5 * controls.size
    lagrangian = gf + jac.T @ held.lam_g
    with_term = lagrangian[inside] + rho * (held.x[inside] - np.asarray(x0)[inside])
    assert np.abs(with_term).max() < 0.05 * np.abs(lagrangian[inside]).max()
    half = lagrangian[inside] + 0.5 * rho * (held.x[inside] - np.asarray(x0)[inside])  # a term of rho/4 |u - u_start|^2
    assert np.abs(half).max() > 5 * np.abs(with_term).max()


def test_every_fatrop_solve_takes_the_proximal_weight(fig1a_state):
    scenario, (P, H, S, sensors, priors) = fig1a_state
    planner = RecedingHorizonPlanner(scenario, horizon=20, cold_start="fatrop", proximal=2e-3, split_teams=False)
    assert RecedingHorizonPlanner(scenario, horizon=20).proximal == 1e-3
    assert RecedingHorizonPlanner(scenario, horizon=20, solver="ipopt").proximal == 0.0
    seen, solve = [], planner._form.solve

    def spy(*args, proximal=0.0, **kw):
        seen.append(proximal)
        return solve(*args, proximal=proximal, **kw)

    planner._form.solve = spy
    for _ in range(2):
        plan = planner.plan(P, H, S, sensors, priors)
        P, H = plan.positions, plan.headings
    assert seen == [2e-3, 2e-3] and plan.warm_started and not plan.fallback  # the cold start (fatrop here) and the warm one


@pytest.fixture(scope="module")
def fig1a_at_1200(tmp_path_factory):
    """The state of fig1a's myopic run (seed 0) at step 1200, saved for the child processes below."""
    r = simulate(load("fig1a_sc_sc.toml"), steps=1200, seed=0)
    path = tmp_path_factory.mktemp("fig1a") / "state_1200.npz"
    np.savez(path, positions=r.positions[1200], headings=r.headings[1200], estimates=r.estimates[1200])
    return path


def test_a_cold_plan_that_fatrop_never_returns_from_is_solved(fig1a_at_1200):
    """fatrop 1.1.8 cold from the myopic rollout at step 1200 of fig1a (seed 0, prior 1e-6 I)
    stays in its inertia correction without end; the default cold start (IPOPT) plans there.
    In a child process, so that a regression fails on the time limit instead of hanging.
    The state was found with the final node counting 240 measurements (the default then), and
    the NLP is built so here: with 360, today's default, the solves from it go otherwise."""
    import subprocess
    import sys

    from conftest import SCENARIOS

    code = f"""
import numpy as np
from planner import RecedingHorizonPlanner, load_scenario
scenario = load_scenario({str(SCENARIOS / "fig1a_sc_sc.toml")!r})
r = np.load({str(fig1a_at_1200)!r})
planner = RecedingHorizonPlanner(scenario, horizon=20, ipopt_options={{"max_wall_time": 5.0}}, terminal_steps=240.0)  # 0.14 s here: room for a slow machine
sensors = tuple(kk for t in scenario.teams for kk in t.sensors)
plan = planner.plan(r["positions"], r["headings"], r["estimates"], sensors, fim_prior=np.stack([np.eye(2) * 1e-6] * 2))
print(plan.success, plan.solver, plan.fallback)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "ipopt", "False"]
    # fatrop itself returns there with the proximal term (without it, proximal=0, it never did
    # within 60 s): it accepts nothing from that start, and the rescue's IPOPT plans.
    cold = code.replace('ipopt_options={"max_wall_time": 5.0}', 'ipopt_options={"max_wall_time": 5.0}, cold_start="fatrop"')
    done = subprocess.run([sys.executable, "-c", cold], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "ipopt", "False"]


def test_the_watchdog_gives_up_the_solve_fatrop_never_returns_from(fig1a_at_1200):
    """``solve_timeout=2``: the same cold fatrop solve (``cold_start="fatrop"``, ``proximal=0``, which never returned
    within 60 s) is given up after 2 s, its child process restarted, and the rescue's IPOPT plans."""
    import subprocess
    import sys

    from conftest import SCENARIOS

    code = f"""
import time
import numpy as np
from planner import RecedingHorizonPlanner, load_scenario
scenario = load_scenario({str(SCENARIOS / "fig1a_sc_sc.toml")!r})
r = np.load({str(fig1a_at_1200)!r})
planner = RecedingHorizonPlanner(scenario, horizon=20, ipopt_options={{"max_wall_time": 5.0}}, cold_start="fatrop", proximal=0.0,
                                 solve_timeout=2.0, terminal_steps=240.0)
sensors = tuple(kk for t in scenario.teams for kk in t.sensors)
t0 = time.perf_counter()
plan = planner.plan(r["positions"], r["headings"], r["estimates"], sensors, fim_prior=np.stack([np.eye(2) * 1e-6] * 2))
took = time.perf_counter() - t0
watchdogs = [p.watchdog for p in planner.team_planners()] if planner.planned_apart else [planner.watchdog]
print(plan.success, plan.solver, plan.fallback, sum(w.timeouts for w in watchdogs), took < 60)
print(plan.status)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].split() == ["True", "ipopt", "False", "1", "True"]
    assert "Timeout (watchdog) after 2 s" in lines[1]


def test_the_watchdog_solves_as_in_process_and_checks_its_limit():
    """Through the child process: the same closed loop to the last bit; a limit must be positive and for fatrop."""
    scenario = load("fig1a_sc_sc.toml")
    ref = simulate(scenario, steps=25, mode="horizon", seed=0, planner=RecedingHorizonPlanner(scenario, horizon=20))
    planner = RecedingHorizonPlanner(scenario, horizon=20, solve_timeout=30.0)
    got = simulate(scenario, steps=25, mode="horizon", seed=0, planner=planner)
    np.testing.assert_array_equal(got.positions, ref.positions)
    assert list(got.solver_status) == list(ref.solver_status) and list(got.solver_iterations) == list(ref.solver_iterations)
    assert got.metadata["solve_timeout"] == 30.0 and ref.metadata["solve_timeout"] is None
    watchdogs = [p.watchdog for p in planner.team_planners()] if planner.planned_apart else [planner.watchdog]
    assert all(w.starts == 1 and w.timeouts == 0 for w in watchdogs)
    import pickle

    copy = pickle.loads(pickle.dumps(watchdogs[0]))  # the limit only: the copy starts its own child
    # After a solve that was given up, the rescue's relaxed fatrop retry from that start is skipped (IPOPT next).
    from planner.steering.horizon_forms import NOTHING_TO_RELAX

    team = planner.team_planners()[0] if planner.planned_apart else planner
    team.watchdog.last_timed_out = True
    team.watchdog.kernel = lambda *a, **k: pytest.fail("fatrop asked again from the start that hung")
    skipped = team._form.solve(team._previous_problem, team._previous[1], None, None, None, relax=True)
    assert skipped.status == NOTHING_TO_RELAX and not skipped.accepted
    del team.watchdog.kernel
    assert copy.timeout == 30.0 and copy._process is None and copy.starts == 0
    for w in watchdogs:
        w.close()
        assert w._process is None
    for bad, match in (({"solve_timeout": 0.0}, "solve_timeout must be > 0"), ({"solve_timeout": 1.0, "solver": "ipopt"}, "applies to solver='fatrop'")):
        with pytest.raises(ValueError, match=match):
            RecedingHorizonPlanner(scenario, horizon=4, **bad)


def test_a_cold_start_begins_with_the_step_the_safety_layer_would_fly():
    """A wall 250 m ahead of the middle UAV: the safety layer turns its myopic step 10 deg the other
    way; the rollout a cold start begins from takes that step (not the raw myopic one), and asking
    the layer changes none of its state."""
    base = close_scenario(("SC", "SC", "AOA"), distance=9000.0)
    P, _, S, sensors = _start(base)
    H = np.arctan2(-P[:, 1], -P[:, 0])  # every UAV heads straight at the emitter
    n = np.array([np.cos(H[1]), np.sin(H[1])])
    t = np.array([-n[1], n[0]])
    ahead = P[1] + 250.0 * n
    wall = np.array([ahead - 600 * t, ahead + 600 * t, ahead + 600 * t + 800 * n, ahead - 600 * t + 800 * n])
    scenario = replace(base, no_fly_zones=(NoFlyZone(wall, name="wall"),))
    planner = RecedingHorizonPlanner(scenario, horizon=6)
    ts = (tuple(sensors),)
    raw = planner.myopic._plan(P, H, S, ts, np.zeros((1, 2, 2)))
    layer = planner.myopic.safety
    before = (layer._sides, layer._sides_state, layer.warned)
    safe = layer.preview(P, H, raw.headings, S, proposed_positions=raw.positions)
    assert all(now is was for now, was in zip((layer._sides, layer._sides_state, layer.warned), before))
    fresh = RecedingHorizonPlanner(scenario, horizon=6).myopic.safety.certify(P, H, raw.headings, S, proposed_positions=raw.positions)
    np.testing.assert_array_equal(safe.headings, fresh.headings)
    assert safe.changed[1] and abs(np.degrees(wrap_angle(safe.headings[1] - raw.headings[1]))) > 5.0
    first = planner._rollout(P, H, S, ts)[0]
    np.testing.assert_allclose(wrap_angle(first - safe.headings), 0.0, atol=1e-12)
