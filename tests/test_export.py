"""Mission export: QGC WPL 110 files read by pymavlink, GeoJSON, geodesy checked with pymap3d."""

from __future__ import annotations

import dataclasses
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
    assert [f.name for f in files] == [f"uav_{u + 1:02d}.waypoints" for u in range(result.positions.shape[1])]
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
    assert [f["properties"]["uav"] for f in lines] == list(range(1, U + 1))  # one-based
    assert [f["properties"]["team"] for f in lines] == (result.team_of_uav + 1).tolist()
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
    emitter = next(f for f in points if f["properties"]["kind"] == "emitter" and f["properties"]["team"] == 2)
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


# ---- altitudes and coordinates that cannot make a mission (issue 13, defect 4)


@pytest.mark.parametrize(
    "origin, altitude, match",
    [
        (ORIGIN, 1e300, "altitude"),
        (ORIGIN, -1e6, "altitude"),
        (ORIGIN, 45_000.0, "altitude"),
        ((47.3977, 8.5456, 1e300), 100.0, "origin altitude"),
        ((47.3977, 8.5456, -20_000.0), 100.0, "origin altitude"),
        ("-34.9,138.6,1e300", 100.0, "origin altitude"),
    ],
)
def test_altitudes_outside_a_sane_range_are_refused_before_writing(saved, tmp_path, origin, altitude, match):
    _, out = saved
    for fmt in ("qgc-wpl", "geojson"):
        with pytest.raises(ValueError, match=match):
            export(out, origin, fmt=fmt, out_dir=tmp_path / fmt, altitude=altitude)
        assert not (tmp_path / fmt).exists() or not any((tmp_path / fmt).iterdir())


def test_a_path_with_no_finite_geodetic_position_is_refused(saved, tmp_path):
    result, _ = saved
    positions = np.array(result.positions)
    positions[7, 2] = [1e300, -1e300]
    far = dataclasses.replace(result, positions=positions)
    for fmt in ("qgc-wpl", "geojson"):
        with pytest.raises(ValueError, match=r"UAV 3 .*step 7|step 7.*UAV 3") as info:
            export(far, ORIGIN, fmt=fmt, out_dir=tmp_path, every=1)
        assert "finite" in str(info.value)
    assert not any(tmp_path.iterdir())


def test_sane_altitudes_are_exported(saved, tmp_path):
    _, out = saved
    for origin, altitude in (((-34.9, 138.6, -400.0), 25_000.0), ((27.99, 86.93, 8_800.0), -5_000.0)):
        (path,) = export(out, origin, fmt="geojson", out_dir=tmp_path, altitude=altitude)
        doc = json.loads(path.read_text())
        heights = {c[2] for f in doc["features"] if f["geometry"]["type"] == "LineString" for c in f["geometry"]["coordinates"]}
        assert heights == {origin[2] + altitude}


# ---- the antimeridian (issue 13, defect 5)


def _crossing(result, east: float, north: float, back: bool = False):
    """Every UAV flies from ``east`` m west of the origin to as far east (and back, with ``back``)."""
    T, U = result.positions.shape[:2]
    s = np.linspace(0.0, 1.0, T)
    x = -east + 2 * east * ((1.0 - np.abs(2 * s - 1)) if back else s)
    positions = np.stack([np.broadcast_to(x[:, None], (T, U)), np.broadcast_to(north * np.arange(U)[None, :], (T, U))], axis=-1)
    return dataclasses.replace(result, positions=np.ascontiguousarray(positions))


def _lines(path):
    doc = json.loads(path.read_text())
    return [f for f in doc["features"] if f["properties"]["kind"] == "path"]


@pytest.mark.parametrize("origin", [(-16.5, 179.99, 0.0), (64.0, -179.995, 30.0), (0.0, 180.0, 0.0)], ids=["Fiji", "Bering", "on it"])
def test_paths_across_the_antimeridian_are_split(saved, tmp_path, origin):
    result, _ = saved
    crossing = _crossing(result, east=4000.0, north=300.0)
    (path,) = export(crossing, origin, fmt="geojson", out_dir=tmp_path, every=1)
    for u, feature in enumerate(_lines(path)):
        geometry = feature["geometry"]
        assert geometry["type"] == "MultiLineString", geometry["type"]
        parts = [np.array(part) for part in geometry["coordinates"]]
        assert len(parts) == 2
        west_side, east_side = parts  # flying east: from +179.x through 180 to -179.x
        assert np.all(west_side[:, 0] > 0) and np.all(east_side[:, 0] < 0)
        assert west_side[-1, 0] == 180.0 and east_side[0, 0] == -180.0
        assert west_side[-1, 1] == east_side[0, 1] and west_side[-1, 2] == east_side[0, 2]
        for part in parts:
            assert np.all(np.abs(np.diff(part[:, 0])) < 180.0)
        # The split adds the two points on the antimeridian and drops nothing.
        inner = np.concatenate([west_side[:-1], east_side[1:]])
        back = local_of(inner[:, 1], inner[:, 0], inner[:, 2], origin)
        np.testing.assert_allclose(back, crossing.positions[:, u], atol=1e-6, rtol=0)
        # The crossing point lies on the straight segment between its neighbours.
        lat = west_side[-1, 1]
        assert min(west_side[-2, 1], east_side[1, 1]) - 1e-12 <= lat <= max(west_side[-2, 1], east_side[1, 1]) + 1e-12


def test_a_path_that_crosses_twice_has_three_parts_and_one_that_does_not_stays_a_line(saved, tmp_path):
    result, _ = saved
    (path,) = export(_crossing(result, east=2000.0, north=100.0, back=True), (10.0, -179.99, 0.0), fmt="geojson", out_dir=tmp_path, every=1)
    for feature in _lines(path):
        parts = feature["geometry"]["coordinates"]
        assert feature["geometry"]["type"] == "MultiLineString" and len(parts) == 3
        assert [np.sign(part[1][0]) for part in parts] == [1, -1, 1]
    (path,) = export(_crossing(result, east=2000.0, north=100.0), (10.0, 170.0, 0.0), fmt="geojson", out_dir=tmp_path, every=1)
    assert {f["geometry"]["type"] for f in _lines(path)} == {"LineString"}


def test_a_smaller_mission_removes_the_waypoint_files_of_a_larger_one(saved, tmp_path, caplog):
    result, out = saved
    big = export(out, ORIGIN, out_dir=tmp_path)
    assert len(big) == 6
    scenario = result.scenario
    small = simulate(scenario.replace(teams=scenario.teams[:1]), steps=5)
    with caplog.at_level("WARNING"):
        files = export(small, ORIGIN, out_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in files) and len(files) == 3
    assert any("uav_06.waypoints" in record.getMessage() and "removed" in record.getMessage() for record in caplog.records)
