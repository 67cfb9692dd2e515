"""The paper's Fig. 1 claims: the geometry the teams settle into on the hard circle, the threats.

Runs of 4000 steps (21-23 s each on 2026-12-24, on a slow host with another job on its
second core): the UAVs reach their hard radius after 1150-2010 s and settle within a few
hundred more; everything is measured over the last quarter (k >= 3000).
Measured with seeds 0-3 (``examples/paper_geometry.py`` and the README, "Final geometries"):

- the gaps between the UAVs' mean bearings (``mean_angular_separations``) are within
  0.85 degrees of the optimal geometry of ``docs/paper-notes.md`` in every team (tested: 2 degrees);
- each UAV loops in place on the circle (the keep-out rule's loops, turn radius 344 m), so
  its bearing swings about its mean by 4.6-9.2 degrees (circular standard deviation;
  tested: below 11);
- at every step the sorted gaps are within 11.8-21.1 degrees of the optimum (tested: 23).

These tests used to average the *sorted* instantaneous gaps and accept 15-25 degrees: sorting
before averaging pulls the smallest gap down and the largest up by about the swing (107/120/133
for a team whose mean geometry is 120/120/120), so that tolerance measured the loops, not
the geometry.
"""

import numpy as np
import pytest

from planner import simulate
from planner.plotting import angular_separations, mean_angular_separations, mean_bearings, threat_clearances

pytestmark = pytest.mark.slow

STEPS = 4000
LAST_QUARTER = slice(3 * STEPS // 4, None)
MEAN_TOL = 2.0  # deg; measured <= 0.85 over seeds 0-3
SWING_MAX = 11.0  # deg; measured 4.6-9.2
INSTANT_TOL = 23.0  # deg; measured 11.8-21.1

# The optimal sorted gaps (docs/paper-notes.md) per team of each run.
OPTIMA = {
    "a": ([(120.0, 120.0, 120.0)], [(120.0, 120.0, 120.0)]),
    "d": ([(120.0, 120.0, 120.0)], [(60.0, 60.0, 240.0), (120.0, 120.0, 120.0)]),
    "e": ([(90.0, 90.0, 180.0)], [(0.0, 180.0, 180.0)]),
}


def _deviation(gaps, optima) -> float:
    return min(float(np.max(np.abs(np.asarray(gaps) - np.asarray(o)))) for o in optima)


def _apart(a, b) -> float:
    """Angle between two bearings, deg in [0, 180]."""
    return abs((a - b + 180.0) % 360.0 - 180.0)


@pytest.fixture(scope="module")
def runs(fig1a, fig1d, fig1e):
    """The paper's setting: soft factors alone (paper mode, no safety layer)."""
    return {name: simulate(sc.replace(min_separation=0.0), steps=STEPS, seed=0) for name, sc in (("a", fig1a), ("d", fig1d), ("e", fig1e))}


def test_sc_teams_hold_120_degrees(runs):
    for team in (0, 1):
        np.testing.assert_allclose(mean_angular_separations(runs["a"], team, LAST_QUARTER), 120.0, atol=MEAN_TOL)


def test_tdoa_team_holds_120_and_aoa_team_a_60_degree_fan(runs):
    np.testing.assert_allclose(mean_angular_separations(runs["d"], 0, LAST_QUARTER), 120.0, atol=MEAN_TOL)
    # Both 60 and 120 degrees are optimal for three AOA UAVs; the planner reaches the fan.
    np.testing.assert_allclose(mean_angular_separations(runs["d"], 1, LAST_QUARTER), (60.0, 60.0, 240.0), atol=MEAN_TOL)


def test_mixed_teams_make_perpendicular_bearing_lines(runs):
    """SC, SC, AOA: the SC pair on opposite sides of the emitter, the AOA UAV 90 degrees from
    them. TDOA, TDOA, AOA: the TDOA pair on opposite sides, the AOA UAV beside one of them
    (docs/paper-notes.md). Bearings are per UAV, so which UAV is where is checked, not only the gaps."""
    r = runs["e"]
    sc1, sc2, aoa = mean_bearings(r, 0, LAST_QUARTER)[0]
    assert _apart(sc1, sc2) == pytest.approx(180.0, abs=MEAN_TOL)
    assert min(_apart(aoa, sc1), _apart(aoa, sc2)) == pytest.approx(90.0, abs=MEAN_TOL)
    td1, td2, aoa = mean_bearings(r, 1, LAST_QUARTER)[0]
    assert _apart(td1, td2) == pytest.approx(180.0, abs=MEAN_TOL)
    assert min(_apart(aoa, td1), _apart(aoa, td2)) < MEAN_TOL


def test_uavs_hold_their_stations_and_swing_only_by_their_loops(runs):
    for name, result in runs.items():
        for team, optima in enumerate(OPTIMA[name]):
            _, spread = mean_bearings(result, team, LAST_QUARTER)
            assert np.all(spread < SWING_MAX), (name, team, spread)
            worst = max(_deviation(angular_separations(result, team, k), optima) for k in range(3 * STEPS // 4, STEPS + 1))
            assert worst < INSTANT_TOL, (name, team, worst)


def test_every_threat_bends_the_paths_near_it_and_is_kept_clear_of(runs):
    """Each threat is met within 4 kappa (its factor 1 - exp(-r/kappa) below 0.98: it shapes
    the path) and never within 1 kappa. Measured: 1.68-3.79 kappa (examples/paper_threats.py)."""
    for name, result in runs.items():
        for j, clearance in enumerate(threat_clearances(result)):
            assert 1.0 < clearance["ratio"] < 4.0, (name, j, clearance)
