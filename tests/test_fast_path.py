"""The one-call planning step gives the same waypoints as the straightforward path (issue: speed)."""

import numpy as np
import pytest

from models import log_objective_gradient
from planner import MyopicPlanner, simulate
from planner.kinematics import keep_out_step


def _straightforward(scenario, P, H, S, sensors):
    """Per-team models gradient, then the numpy keep-out step: no fused kernel."""
    threats = [(t.center, t.kappa) for t in scenario.threats]
    grads = []
    for i, (team, sl) in enumerate(zip(scenario.teams, scenario.team_slices)):
        others = np.delete(P, np.arange(sl.start, sl.stop), axis=0)
        grads.append(log_objective_gradient(P[sl], sensors[sl], S[i], scenario.noise, beta=team.beta, threats=threats, other_uavs=others, clearance=scenario.clearance))
    g = np.concatenate(grads)
    team_of = scenario.team_of_uav
    radii = np.array([t.hard_radius for t in scenario.teams])[team_of]
    return keep_out_step(P, H, np.arctan2(g[:, 1], g[:, 0]), S[team_of], radii, step_length=scenario.step_length, max_turn=scenario.max_turn, margin=scenario.step_length)


@pytest.mark.parametrize("name", ["fig1a", "fig1d", "fig1e"])
def test_fast_path_equals_straightforward_path_along_a_run(name, request):
    # Paper mode: the safety layer (which the reference does not have) certifies nothing.
    scenario = request.getfixturevalue(name).replace(min_separation=0.0)
    run = simulate(scenario, steps=1400, seed=0)  # reaches the keep-out circles: both paths exercised
    planner = MyopicPlanner(scenario)
    rng = np.random.default_rng(0)
    used_fast = used_slow = 0
    for k in sorted(rng.choice(run.steps, size=40, replace=False)):
        P, H, S = run.positions[k], run.headings[k], run.estimates[k]
        sensors = np.array(run.sensors[k])
        plan = planner.plan(P, H, S, tuple(sensors))
        ref_p, ref_h, ref_c = _straightforward(scenario, P, H, S, sensors)
        np.testing.assert_allclose(plan.positions, ref_p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.cos(plan.headings - ref_h), 1.0, atol=1e-12)
        used_slow += bool(ref_c.any())
        used_fast += not ref_c.any()
    assert used_fast and used_slow
