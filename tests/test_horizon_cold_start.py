"""A team loitering within the safety layer's buffers keeps a horizon plan (the rows relaxed, the escape as a start).

The state: fig1d's AOA team at its keep-out circle (step 1888 of a run), UAVs 0 and 2 on
opposite loiter sides whose circles keep 101.3 m beyond the lockstep bound, where the NLP's
separation asked 102 m (``min_separation`` plus two buffers). Before, both solvers failed
there from the myopic rollout and from the escape, and the team fell back to the myopic
step for the rest of the run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import load
from safety_oracles import closest_approach_linear

from planner import RecedingHorizonPlanner
from planner.steering import horizon_forms
from planner.steering.horizon_parameters import HorizonParameters

P = np.array([[20172.508140603444, 38142.10657236004], [21294.689322252307, 37929.586848568084], [20451.524726307227, 38130.253750399585]])
H = np.array([0.7569909699498054, 3.050161473950404, 2.3158621001416946])
S = np.array([[20000.002095539843, 29999.996258194817]])
PRIOR = np.array([[[110480.90025580971, 2805.3778976584995], [2805.3778976584995, 124518.73075699186]]])
SENSORS = (("AOA", "AOA", "AOA"),)


@pytest.fixture(scope="module")
def team():
    scenario = load("fig1d_tdoa_aoa.toml")
    return scenario.replace(teams=(scenario.teams[1],), events=())


def _loiter_centre(p, heading, side, R, phi):
    """The centre of the circle through ``p`` and the chords that turn at the limit to ``side`` (+1 left, -1 right)."""
    t = heading + side * phi / 2
    return p + side * R * np.array([-math.sin(t), math.cos(t)])


def test_the_separation_rows_ask_no_more_than_the_loiter_circles_keep(team):
    planner = RecedingHorizonPlanner(team, horizon=20)
    phi, L = team.max_turn, team.step_length
    R = L / (2 * math.sin(phi / 2))
    sides = planner.myopic.safety.escape_sides(P, H, S)
    assert sides.tolist() == [1.0, -1.0, -1.0]
    c = [_loiter_centre(P[a], H[a], sides[a], R, phi) for a in range(3)]
    # Opposite sides (0, 2): |c0 - c2| - 2R; the same side (1, 2): |c1 - c2| - |a1 - a2|, a = p - c.
    bound02 = np.linalg.norm(c[0] - c[2]) - 2 * R
    bound12 = np.linalg.norm(c[1] - c[2]) - np.linalg.norm((P[1] - c[1]) - (P[2] - c[2]))
    assert 101.0 < bound02 < 102.0 < bound12
    planner._team_sensors_now = SENSORS
    planner._parameter_base(P, H, S, PRIOR)
    assert planner._vector.separation_kept(sides) == pytest.approx(bound02 - 0.5, abs=1e-9)
    planner._parameter_base(P + np.array([[0.0, 0.0], [0.0, 0.0], [5000.0, 0.0]]), H, S, PRIOR)  # nobody near: the full margin
    assert planner._vector.separation_kept(sides) == pytest.approx(team.min_separation + 2.0)


def test_a_cold_plan_is_found_where_the_team_loiters_within_the_buffers(team, monkeypatch):
    planner = RecedingHorizonPlanner(team, horizon=20)
    plan = planner.plan(P, H, S, SENSORS[0], fim_prior=PRIOR)
    assert not plan.fallback and plan.success, plan.status
    assert "; escape: " in plan.status  # the rollout's solves failed; the one from the escape was flown
    assert np.linalg.norm(plan.positions[0] - plan.positions[2]) >= team.min_separation
    for a, b in ((0, 1), (0, 2), (1, 2)):  # on the executed chords, by the oracle independent of the safety layer
        assert closest_approach_linear(P[a], plan.positions[a], P[b], plan.positions[b]) >= team.min_separation

    # The same call with the rows at the full margin and the rollout as the only start falls back
    # (and with the rows relaxed but no retry from the escape too).
    monkeypatch.setattr(HorizonParameters, "separation_kept", lambda self, sides: self._separations[1])
    monkeypatch.setattr(horizon_forms, "escape_start", lambda *args: None)
    assert RecedingHorizonPlanner(team, horizon=20).plan(P, H, S, SENSORS[0], fim_prior=PRIOR).fallback
    monkeypatch.undo()
    monkeypatch.setattr(horizon_forms, "escape_start", lambda *args: None)
    assert RecedingHorizonPlanner(team, horizon=20).plan(P, H, S, SENSORS[0], fim_prior=PRIOR).fallback
