"""Mission export: QGC WPL 110 files read by pymavlink, GeoJSON, geodesy checked with pymap3d."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from planner import load_scenario, simulate
from planner.export import export, local_to_geodetic, parse_origin, waypoint_indices

mavwp = pytest.importorskip("pymavlink.mavwp")

ROOT = Path(__file__).resolve().parents[1]
FIG1E = ROOT / "examples" / "scenarios" / "fig1e_mixed.toml"
ORIGIN = (47.3977, 8.5456, 408.0)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    result = simulate(load_scenario(FIG1E), steps=25, seed=1)
    out = tmp_path_factory.mktemp("result")
    result.save(out)
    return result, out


def local_of(lat, lon, height, origin=ORIGIN):
    e, n, _ = pymap3d.geodetic2enu(np.asarray(lat), np.asarray(lon), np.asarray(height), *origin)
    return np.stack([np.asarray(e), np.asarray(n)], axis=-1)


def test_waypoint_indices():
    assert waypoint_indices(25, 10).tolist() == [0, 10, 20, 25]
    assert waypoint_indices(20, 10).tolist() == [0, 10, 20]
    assert waypoint_indices(3, 1).tolist() == [0, 1, 2, 3]
    assert waypoint_indices(0, 10).tolist() == [0]
    with pytest.raises(ValueError, match="every"):
        waypoint_indices(10, 0)


def test_parse_origin():
    assert parse_origin("47.5, 8.25") == (47.5, 8.25, 0.0)
    assert parse_origin("-33.9,151.2,12") == (-33.9, 151.2, 12.0)
    for bad, match in (("47", "LAT,LON"), ("a,b", "numbers"), ("91,0", "latitude"), ("0,181", "longitude"), ("0,0,nan", "altitude")):
        with pytest.raises(ValueError, match=match):
            parse_origin(bad)


def test_local_to_geodetic_inverts_exactly():
    pts = np.array([[0.0, 0.0], [40e3, 20e3], [-35e3, -12e3], [1.5, -2.5]])
    lat, lon, alt = local_to_geodetic(pts, ORIGIN, 120.0)
    assert np.all(alt == ORIGIN[2] + 120.0)
    np.testing.assert_allclose(local_of(lat, lon, alt), pts, atol=1e-6, rtol=0)


def test_qgc_wpl_loads_in_pymavlink(saved, tmp_path):
    result, out = saved
    files = export(out, ORIGIN, fmt="qgc-wpl", out_dir=tmp_path, every=10, altitude=150.0)
    assert [f.name for f in files] == [f"uav_{u:02d}.waypoints" for u in range(result.positions.shape[1])]
    ks = [0, 10, 20, 25]
    for u, path in enumerate(files):
        assert path.read_text().splitlines()[0] == "QGC WPL 110"
        loader = mavwp.MAVWPLoader()
        assert loader.load(str(path)) == 1 + len(ks)
        home = loader.wp(0)
        assert (home.seq, home.current, home.frame, home.command) == (0, 1, 0, 16)
        assert (home.x, home.y, home.z) == pytest.approx(ORIGIN, abs=1e-12)
        items = [loader.wp(i) for i in range(1, loader.count())]
        assert all(w.frame == 3 and w.command == 16 and w.current == 0 and w.autocontinue == 1 for w in items)
        assert [w.seq for w in items] == list(range(1, len(ks) + 1))
        assert all(w.z == 150.0 for w in items)
        lat = np.array([w.x for w in items])
        lon = np.array([w.y for w in items])
        back = local_of(lat, lon, ORIGIN[2] + np.array([w.z for w in items]))
        np.testing.assert_allclose(back, result.positions[ks, u, :], atol=1e-6, rtol=0)


def test_geojson(saved, tmp_path):
    result, out = saved
    (path,) = export(out, "47.3977,8.5456,408", fmt="geojson", out_dir=tmp_path, every=5)
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection"
    lines = [f for f in doc["features"] if f["geometry"]["type"] == "LineString"]
    points = [f for f in doc["features"] if f["geometry"]["type"] == "Point"]
    U = result.positions.shape[1]
    assert [f["properties"]["uav"] for f in lines] == list(range(U))
    assert [f["properties"]["team"] for f in lines] == result.team_of_uav.tolist()
    assert [f["properties"]["sensors"] for f in lines] == [[s] for s in result.sensors[0].tolist()]
    kinds = [f["properties"]["kind"] for f in points]
    assert kinds.count("emitter") == 2 and kinds.count("estimate") == 2
    assert kinds.count("threat") == len(result.scenario.threats)
    ks = waypoint_indices(result.steps, 5)
    for u, feature in enumerate(lines):
        coords = np.array(feature["geometry"]["coordinates"])  # [lon, lat, height]
        assert coords.shape == (len(ks), 3)
        back = local_of(coords[:, 1], coords[:, 0], coords[:, 2])
        np.testing.assert_allclose(back, result.positions[ks, u, :], atol=1e-6, rtol=0)
    emitter = next(f for f in points if f["properties"]["kind"] == "emitter" and f["properties"]["team"] == 1)
    lon, lat, h = emitter["geometry"]["coordinates"]
    np.testing.assert_allclose(local_of(lat, lon, h), result.emitters[1], atol=1e-6, rtol=0)


def test_export_defaults_to_the_result_directory(saved):
    result, out = saved
    files = export(out, ORIGIN)  # qgc-wpl, every 10, 100 m
    assert all(f.parent == out for f in files)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(files[0])) == 1 + len(waypoint_indices(result.steps, 10))


def test_export_checks_its_arguments(saved, tmp_path):
    _, out = saved
    with pytest.raises(ValueError, match="fmt"):
        export(out, ORIGIN, fmt="kml", out_dir=tmp_path)
    with pytest.raises(ValueError, match="latitude"):
        export(out, (100.0, 0.0), out_dir=tmp_path)
    with pytest.raises(FileNotFoundError):
        export(tmp_path / "missing", ORIGIN)
