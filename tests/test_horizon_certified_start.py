"""The cold chain after a failed cold IPOPT solve starts from the myopic rollout certified at every step
(``horizon_forms.certified_start``), where the plain rollout violates a smooth geometry row.

The state is ``lookahead_pocket``'s at step 1127 (seed 0) on the code before it: the AOA UAV at the
back wall of the zone's pocket, where the plain rollout flies into the zone's buffer and the relaxed
retry's plan from it was refused by the safety layer (65 such fallbacks in 2000 steps).
"""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import load
from safety_oracles import chord_enters_polygon, closest_approach_linear

from planner import RecedingHorizonPlanner
from planner.steering import horizon_forms
from planner.steering.horizon_forms import myopic_rollout

STATE = json.loads((Path(__file__).parent / "data" / "pocket_step1127.json").read_text())


@pytest.fixture(scope="module")
def pocket():
    return load("lookahead_pocket.toml")


def _state():
    P, H = np.array(STATE["positions_m"]), np.array(STATE["headings_rad"])
    S, prior = np.array(STATE["estimates_m"]), np.array(STATE["fim_prior"])
    return P, H, S, tuple(tuple(k) for k in STATE["sensors"]), prior


def _planner(pocket):
    planner = RecedingHorizonPlanner(pocket, horizon=20)
    layer = planner.myopic.safety
    layer._sides = np.array(STATE["committed_sides"])
    layer._sides_state = (np.array(STATE["sides_state"]["positions_m"]), np.array(STATE["sides_state"]["headings_rad"]))
    return planner


def _flight(P, headings, psi, L):
    """Positions (span + 1, U, 2) of the per-step headings ``psi`` (span, U) from ``P``."""
    steps = L * np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    return np.concatenate([P[None], P[None] + np.cumsum(steps, axis=0)])


def test_the_certified_rollout_stays_out_of_the_zone_where_the_plain_one_flies_in(pocket):
    P, H, S, sensors, _ = _state()
    planner = _planner(pocket)
    planner._team_sensors_now = sensors
    zone = pocket.no_fly_zones[0].vertices
    entered = {}
    for certified in (False, True):
        X = _flight(P, H, myopic_rollout(planner, P, H, S, sensors, certified=certified), pocket.step_length)
        entered[certified] = [k for k in range(X.shape[0] - 1) for u in range(X.shape[1]) if chord_enters_polygon(X[k, u], X[k + 1, u], zone)]
    assert entered[True] == []  # by the oracle, independent of the safety layer
    assert entered[False][:1] == [1]  # the plain rollout: into the zone from its second step on
    # the plain rollout's first step is certified too: the same first step
    np.testing.assert_allclose(myopic_rollout(planner, P, H, S, sensors)[0], myopic_rollout(planner, P, H, S, sensors, certified=True)[0])


def test_the_cold_plan_from_the_pocket_is_certified_and_was_refused_before(pocket, monkeypatch):
    P, H, S, sensors, prior = _state()
    planner = _planner(pocket)
    plan = planner._plan(P, H, S, sensors, prior, steps_left=STATE["steps_left"])
    assert not plan.fallback and plan.success, plan.status
    assert plan.status.startswith("ipopt (cold): Infeasible_Problem_Detected; fatrop:")  # IPOPT from the plain rollout failed
    layer = planner.myopic.safety
    assert layer.admissible(P, H, plan.headings, S, proposed_positions=plan.positions, commit=False)
    # the executed chords, by the oracles independent of the safety layer: out of the zone, the pairs apart
    zone = pocket.no_fly_zones[0].vertices
    assert not any(chord_enters_polygon(P[u], plan.positions[u], zone) for u in range(P.shape[0]))
    assert min(closest_approach_linear(P[a], plan.positions[a], P[b], plan.positions[b])
               for a in range(P.shape[0]) for b in range(a + 1, P.shape[0])) >= pocket.min_separation
    # Without the certified start the same chain runs from the plain rollout, and the layer refuses its plan.
    monkeypatch.setattr(horizon_forms, "certified_start", lambda *args: None)
    monkeypatch.setattr("planner.steering.horizon.certified_start", lambda *args: None)
    before = _planner(pocket)._plan(P, H, S, sensors, prior, steps_left=STATE["steps_left"])
    assert not before.fallback and "relaxed: Success" in before.status
    assert not layer.admissible(P, H, before.headings, S, proposed_positions=before.positions, commit=False)


def test_a_start_that_meets_every_smooth_row_is_kept(pocket):
    """Where the plain start violates only rows no retry relaxes (or none), the chain keeps it: ``certified_start`` gives None."""
    P, H, S, sensors, prior = _state()
    planner = _planner(pocket)
    far = P + np.array([0.0, -60000.0])  # every UAV far from the zone: nothing smooth is near
    planner._team_sensors_now = sensors
    problem = planner.problem(sensors)
    planner._masks_now = None
    base, now = planner._parameter_base(far, H, S, prior)
    p = planner._with_sides(base, now, planner.myopic.safety.escape_sides(far, H, S))
    x0 = planner._form.from_rollout(problem, far, H, planner._rollout(far, H, S, sensors), p)
    assert horizon_forms.certified_start(planner, problem, x0, sensors, p, far, H, S) is None
    base, now = planner._parameter_base(P, H, S, prior)
    p = planner._with_sides(base, now, planner.myopic.safety.escape_sides(P, H, S))
    x0 = planner._form.from_rollout(problem, P, H, planner._rollout(P, H, S, sensors), p)
    assert horizon_forms.certified_start(planner, problem, x0, sensors, p, P, H, S) is not None  # the pocket: it does not
