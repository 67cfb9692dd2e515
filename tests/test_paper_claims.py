"""The paper's Fig. 1 claims about the geometry the teams settle into on the hard circle.

Runs of 4000 steps (about 8 s each): the UAVs reach their hard radius after 1100-1300 s and
settle within a few hundred more. Gaps are averaged over the last quarter, since the UAVs
loop on the circle (turn-rate limit) and swing by +-10-15 degrees.
"""

import numpy as np
import pytest

from planner import simulate
from planner.plotting import angular_separations

pytestmark = pytest.mark.slow

STEPS = 4000


def _mean_gaps(result, team):
    ks = range(3 * STEPS // 4, STEPS + 1, 25)
    return np.mean([angular_separations(result, team, k) for k in ks], axis=0)


@pytest.fixture(scope="module")
def runs(fig1a, fig1d, fig1e):
    return {name: simulate(sc, steps=STEPS, seed=0) for name, sc in (("a", fig1a), ("d", fig1d), ("e", fig1e))}


def test_sc_teams_settle_near_120_degrees(runs):
    for team in (0, 1):
        gaps = _mean_gaps(runs["a"], team)
        np.testing.assert_allclose(gaps, 120.0, atol=15.0)


def test_tdoa_team_near_120_and_aoa_team_near_60_or_120(runs):
    np.testing.assert_allclose(_mean_gaps(runs["d"], 0), 120.0, atol=15.0)
    aoa = _mean_gaps(runs["d"], 1)
    fan_60 = np.allclose(aoa[:2], 60.0, atol=15.0)
    fan_120 = np.allclose(aoa, 120.0, atol=15.0)
    assert fan_60 or fan_120, aoa


def test_mixed_teams_make_perpendicular_or_opposite_geometries(runs):
    """SC, SC, AOA: the SC pair on opposite sides of the emitter, the AOA UAV about 90 degrees
    from them. TDOA, TDOA, AOA: the TDOA pair on opposite sides, the AOA UAV beside one of them
    (NOTES.md)."""
    r = runs["e"]
    e = r.emitters
    ks = range(3 * STEPS // 4, STEPS + 1, 25)

    def bearing(k, j, i):
        d = r.positions[k, j] - e[i]
        return np.degrees(np.arctan2(d[1], d[0]))

    def diff(a, b):
        return abs((a - b + 180) % 360 - 180)

    sc_pair = np.mean([diff(bearing(k, 0, 0), bearing(k, 1, 0)) for k in ks])
    aoa_to_sc = np.mean([min(diff(bearing(k, 2, 0), bearing(k, j, 0)) for j in (0, 1)) for k in ks])
    assert sc_pair == pytest.approx(180.0, abs=20.0)
    assert aoa_to_sc == pytest.approx(90.0, abs=25.0)
    td_pair = np.mean([diff(bearing(k, 3, 1), bearing(k, 4, 1)) for k in ks])
    aoa_to_td = np.mean([min(diff(bearing(k, 5, 1), bearing(k, j, 1)) for j in (3, 4)) for k in ks])
    assert td_pair == pytest.approx(180.0, abs=20.0)
    assert aoa_to_td < 20.0
