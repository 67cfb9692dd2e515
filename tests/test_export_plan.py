"""``uavplan export --format qgc-plan``: QGroundControl plan files with the airspace as a geofence."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pymap3d
import pytest

from conftest import SCENARIOS
from planner import load_scenario, simulate
from planner.results.export import export


@pytest.fixture(scope="module")
def zoned_run(tmp_path_factory):
    scenario = load_scenario(SCENARIOS / "zones_concave.toml")
    result = simulate(scenario, steps=60, mode="myopic", seed=0)
    out = tmp_path_factory.mktemp("zones")
    result.save(out)
    return scenario, result, out


def _enu(latlon, origin):
    e, n, _ = pymap3d.geodetic2enu(latlon[0], latlon[1], origin[2], *origin)
    return np.array([e, n])


@pytest.mark.parametrize("origin", [(47.3977, 8.5456, 408.0), (-34.9, 138.6, 100.0), (-33.86, -151.2, 0.0)])
def test_plan_files_follow_the_qgc_format_and_carry_the_airspace(zoned_run, tmp_path, origin):
    scenario, result, out = zoned_run
    written = export(out, origin, fmt="qgc-plan", out_dir=tmp_path, every=20)
    assert [p.name for p in written] == [f"uav_{u + 1:02d}.plan" for u in range(scenario.n_uavs)]  # UAVs from 1 (issue 13)
    plan = json.loads(written[0].read_text())
    assert plan["fileType"] == "Plan" and plan["version"] == 1 and plan["groundStation"] == "QGroundControl"
    items = plan["mission"]["items"]
    assert all(it["type"] == "SimpleItem" and it["command"] == 16 and it["frame"] == 3 for it in items)
    assert [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))
    # the waypoints are the planned positions (every 20th step and the last)
    ks = list(range(0, result.steps + 1, 20)) + ([result.steps] if result.steps % 20 else [])
    for it, k in zip(items, ks):
        lat, lon = it["params"][4], it["params"][5]
        e, n, _ = pymap3d.geodetic2enu(lat, lon, origin[2] + it["params"][6], *origin)
        np.testing.assert_allclose([e, n], result.positions[k, 0], atol=1e-3)
    fence = plan["geoFence"]
    assert fence["version"] == 2
    inclusion = [p for p in fence["polygons"] if p["inclusion"]]
    exclusion = [p for p in fence["polygons"] if not p["inclusion"]]
    assert len(inclusion) == 1 and len(exclusion) == len(scenario.no_fly_zones)
    np.testing.assert_allclose([_enu(v, origin) for v in inclusion[0]["polygon"]], scenario.operating_area, atol=1e-3)
    np.testing.assert_allclose([_enu(v, origin) for v in exclusion[0]["polygon"]], scenario.no_fly_zones[0].vertices, atol=1e-3)
    hard = [t for t in scenario.threats if t.hard_radius]
    assert len(fence["circles"]) == len(hard)
    circle = fence["circles"][0]
    assert circle["inclusion"] is False and circle["circle"]["radius"] == hard[0].hard_radius
    np.testing.assert_allclose(_enu(circle["circle"]["center"], origin), hard[0].center, atol=1e-3)


def test_the_command_writes_plan_files_for_a_southern_origin(zoned_run, tmp_path):
    _, _, out = zoned_run
    proc = subprocess.run([sys.executable, "-m", "planner", "export", str(out), "--origin=-34.9,138.6,100", "--format", "qgc-plan", "--out", str(tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.glob("*.plan"))[0] == "uav_01.plan"
