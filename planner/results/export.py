"""Mission export: the planned paths as geodetic waypoints for an autopilot or a map.

A saved result (``uavplan run``) holds every UAV's path in the local east-north frame, in
metres. Given the geodetic origin of that frame, :func:`export` writes

* ``qgc-wpl``: one QGroundControl ``QGC WPL 110`` mission file per UAV
  (``uav_01.waypoints``, ``uav_02.waypoints``, ...: UAVs and teams are numbered from 1 in
  every file a person reads), loadable by QGroundControl, Mission
  Planner and pymavlink's ``mavwp.MAVWPLoader``. Item 0 is the home position (the origin,
  frame 0 = global, absolute altitude); then one ``MAV_CMD_NAV_WAYPOINT`` (16) per kept
  step, in frame 3 (global, altitude relative to home) at the flight altitude.
* ``qgc-plan``: one QGroundControl ``.plan`` file per UAV (``uav_01.plan``, ...), the JSON
  plan-file format of QGroundControl (``fileType "Plan"``): ``mission.items`` are
  ``SimpleItem`` ``MAV_CMD_NAV_WAYPOINT`` items at the flight altitude above home, and the
  ``geoFence`` holds the operating area as an inclusion polygon, every no-fly zone as an
  exclusion polygon and every hard threat circle as an exclusion circle, so that the
  autopilot enforces the same airspace the planner kept.
* ``geojson``: one ``mission.geojson`` FeatureCollection with a LineString per UAV
  (properties ``uav``, ``team`` (both from 1), ``team_name``, ``sensors``) and Point features for the
  true emitters, the final estimates and the threats.

Geodesy is pymap3d's (WGS 84): a waypoint is the point at geodetic height
``origin_alt + altitude`` whose east and north components in the ENU frame of the origin
(:func:`pymap3d.geodetic2enu`) are the planned local coordinates. So
``geodetic2enu(lat, lon, origin_alt + altitude, *origin)[:2]`` gives the planned east-north
metres back exactly (to round-off); heights (``enu`` up) drop with the earth's curvature
away from the origin, as they should for a UAV flying at constant height above home. Ground
features (emitters, threats) are placed the same way at the origin's height.

Examples
--------
>>> export("out/fig1a", origin=(47.3977, 8.5456, 408.0), fmt="qgc-wpl")   # doctest: +SKIP
[PosixPath('out/fig1a/uav_01.waypoints'), ...]
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
import logging
from pathlib import Path

import numpy as np

from .._atomic import atomic_write_text, check_output_directory, clean_directory
from .simulation_result import SimulationResult

log = logging.getLogger(__name__)

__all__ = [
    "FORMATS",
    "EXPORT_FILES",
    "DEFAULT_EVERY",
    "DEFAULT_ALTITUDE",
    "ALTITUDE_RANGE",
    "ORIGIN_ALTITUDE_RANGE",
    "export",
    "local_to_geodetic",
    "parse_origin",
    "split_antimeridian",
    "waypoint_indices",
]

FORMATS = ("qgc-wpl", "qgc-plan", "geojson")
DEFAULT_EVERY = 10
"""Keep every 10th step (300 m apart at 30 m/s and 1 s steps), plus the last one."""
DEFAULT_ALTITUDE = 100.0
"""m above the home position (the origin)."""

EXPORT_FILES = {"qgc-wpl": "uav_*.waypoints", "qgc-plan": "uav_*.plan", "geojson": "mission.geojson"}
"""The files each format writes (glob patterns): what a new export, or a new run, replaces."""

ORIGIN_ALTITUDE_RANGE = (-1_000.0, 10_000.0)
"""m, ellipsoidal height of the origin (home): from below the Dead Sea to above Everest."""
ALTITUDE_RANGE = (-10_000.0, 30_000.0)
"""m, flight altitude above home: no UAV flies 10 km below its home or 30 km above it."""

MAV_CMD_NAV_WAYPOINT = 16
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3


def parse_origin(text: str) -> tuple[float, float, float]:
    """``"LAT,LON[,ALT]"`` (degrees, degrees, metres) as a validated tuple.

    >>> parse_origin("47.3977, 8.5456")
    (47.3977, 8.5456, 0.0)
    """
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3):
        raise ValueError(f"origin must be LAT,LON or LAT,LON,ALT (degrees, degrees, m), got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"origin must be LAT,LON or LAT,LON,ALT with numbers, got {text!r}") from None
    return _check_origin(values + [0.0] * (3 - len(values)))


def _check_origin(origin) -> tuple[float, float, float]:
    if isinstance(origin, str) or not isinstance(origin, Sequence) or len(origin) not in (2, 3):
        raise ValueError(f"origin must be (lat_deg, lon_deg) or (lat_deg, lon_deg, alt_m), got {origin!r}")
    try:
        lat, lon, alt = (float(v) for v in (list(origin) + [0.0])[:3])
    except (TypeError, ValueError):
        raise ValueError(f"origin must hold numbers (lat_deg, lon_deg[, alt_m]), got {origin!r}") from None
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ValueError(f"origin latitude must be in [-90, 90] degrees, got {lat}")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"origin longitude must be in [-180, 180] degrees, got {lon}")
    low, high = ORIGIN_ALTITUDE_RANGE
    if not (math.isfinite(alt) and low <= alt <= high):
        raise ValueError(f"origin altitude must be in [{low:g}, {high:g}] m (ellipsoidal), got {alt:g}")
    return lat, lon, alt


def _check_altitude(altitude) -> float:
    if isinstance(altitude, bool) or not isinstance(altitude, (int, float, np.integer, np.floating)):
        raise ValueError(f"altitude must be a number of metres above home, got {altitude!r}")
    low, high = ALTITUDE_RANGE
    if not (math.isfinite(altitude) and low <= altitude <= high):
        raise ValueError(f"altitude must be in [{low:g}, {high:g}] m above home, got {float(altitude):g}")
    return float(altitude)


def local_to_geodetic(points, origin, height: float = 0.0, *, check: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geodetic coordinates of local east-north points at ``height`` above the origin.

    Parameters
    ----------
    points : (n, 2) array, m
        East, north in the ENU frame of ``origin``.
    origin : (lat_deg, lon_deg, alt_m)
    height : float, m
        Height of the points above the origin's ellipsoidal height.
    check : bool
        Raise ``ValueError`` if a result is not finite (else it is returned as NaN).

    Returns
    -------
    lat, lon : (n,) ndarray, deg
    alt : (n,) ndarray, m
        Ellipsoidal height, ``origin alt + height`` for every point.

    Notes
    -----
    The ENU "up" that brings a point to the requested height is found by a fixed-point
    iteration on :func:`pymap3d.enu2geodetic` (it converges in a few steps: the height
    changes by ``cos`` of the small angle between the two verticals per metre of up).
    """
    import pymap3d

    lat0, lon0, alt0 = _check_origin(origin)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    target = alt0 + float(height)
    up = np.full(pts.shape[0], float(height))
    with np.errstate(all="ignore"):  # far-off points overflow inside pymap3d: they come out NaN
        for _ in range(50):
            lat, lon, alt = pymap3d.enu2geodetic(pts[:, 0], pts[:, 1], up, lat0, lon0, alt0)
            miss = target - np.asarray(alt, dtype=float)
            if np.all((np.abs(miss) < 1e-9) | ~np.isfinite(miss)):  # converged (or NaN: no answer)
                break
            up = up + miss
    lat, lon = np.asarray(lat, dtype=float).reshape(-1), np.asarray(lon, dtype=float).reshape(-1)
    alt = np.where(np.isfinite(lat) & np.isfinite(lon) & np.isfinite(miss), target, np.nan)
    if check and not np.all(np.isfinite(alt)):
        j = int(np.flatnonzero(~np.isfinite(alt))[0])
        raise ValueError(f"points[{j}] = {pts[j].tolist()} m has no finite geodetic position from the origin {origin}")
    return lat, lon, alt


def waypoint_indices(steps: int, every: int) -> np.ndarray:
    """Step indices kept: ``0, every, 2 every, ...`` and always the last one (``steps``)."""
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every must be a whole number >= 1, got {every!r}")
    ks = np.arange(0, steps + 1, int(every))
    if ks[-1] != steps:
        ks = np.append(ks, steps)
    return ks


def _number(value: float) -> str:
    return repr(float(value))  # shortest text that reads back to the same double


def _wpl_text(home: tuple[float, float, float], lat, lon, altitude: float) -> str:
    lines = ["QGC WPL 110"]
    row = "{}\t{}\t{}\t{}\t0\t0\t0\t0\t{}\t{}\t{}\t1"
    lines.append(row.format(0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, _number(home[0]), _number(home[1]), _number(home[2])))
    for i, (la, lo) in enumerate(zip(lat, lon), start=1):
        lines.append(
            row.format(i, 0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_WAYPOINT, _number(la), _number(lo), _number(altitude))
        )
    return "\n".join(lines) + "\n"


def _sensor_list(column: np.ndarray) -> list[str]:
    seen: list[str] = []
    for kind in column.tolist():
        if kind and kind not in seen:
            seen.append(kind)
    return seen


def export(
    result_dir,
    origin,
    fmt: str = "qgc-wpl",
    out_dir=None,
    *,
    every: int = DEFAULT_EVERY,
    altitude: float = DEFAULT_ALTITUDE,
) -> list[Path]:
    """Write a saved result's paths as geodetic missions.

    Parameters
    ----------
    result_dir : path or SimulationResult
        A directory written by :meth:`SimulationResult.save` / ``uavplan run`` (or the result).
    origin : (lat_deg, lon_deg[, alt_m]) or "LAT,LON[,ALT]"
        Geodetic position of the local frame's origin (WGS 84; altitude ellipsoidal, m, in
        :data:`ORIGIN_ALTITUDE_RANGE`).
    fmt : {"qgc-wpl", "qgc-plan", "geojson"}
    out_dir : path, optional
        Where to write; default ``result_dir`` (required when passing a result object).
    every : int
        Keep every ``every``-th step (and the last).
    altitude : float, m
        Flight altitude above the origin (home), in :data:`ALTITUDE_RANGE`.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    ValueError
        A bad format, origin or altitude, or a waypoint without a finite geodetic position;
        nothing is written then.
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    origin = parse_origin(origin) if isinstance(origin, str) else _check_origin(origin)
    altitude = _check_altitude(altitude)
    if out_dir is not None and not isinstance(out_dir, (str, os.PathLike)):
        raise TypeError(f"out_dir must be a directory path (str or path-like) or None, got {type(out_dir).__name__}")
    if isinstance(result_dir, SimulationResult):
        result = result_dir
        if out_dir is None:
            raise ValueError("out_dir is required when exporting a SimulationResult object")
    elif isinstance(result_dir, (str, os.PathLike)):
        result = SimulationResult.load(result_dir)
    else:
        raise TypeError(
            f"result_dir must be a directory written by SimulationResult.save (str or path-like) or a SimulationResult, "
            f"got {type(result_dir).__name__}"
        )
    out = check_output_directory(Path(out_dir if out_dir is not None else result_dir), ("mission.geojson",))
    source = os.fspath(result_dir) if not isinstance(result_dir, SimulationResult) else None
    mission = _mission(result, origin, altitude, every, source)  # every coordinate checked before any file
    out.mkdir(parents=True, exist_ok=True)
    clean_directory(out)
    written = _WRITERS[fmt](mission, out)
    # The same format's files of an earlier, larger mission would sit beside these as if current.
    stale = sorted(p for p in out.glob(EXPORT_FILES[fmt]) if p.is_file() and p not in written)
    for path in stale:
        path.unlink()
    if stale:
        log.warning("removed %s's %s of an earlier export from %s: %s", fmt, "file" if len(stale) == 1 else "files",
                    out, ", ".join(p.name for p in stale))
    return written


# --------------------------------------------------------------------------------------------
# the mission in geodetic coordinates, checked; then one writer per format


@dataclass(frozen=True)
class _Mission:
    """What every format writes: the kept steps of every UAV in geodetic coordinates."""

    result: SimulationResult
    origin: tuple[float, float, float]
    altitude: float
    every: int
    source: str | None
    steps: np.ndarray  # (K,) kept step indices
    lat: np.ndarray  # (U, K) deg
    lon: np.ndarray  # (U, K) deg
    height: np.ndarray  # (U, K) m, ellipsoidal


def _mission(result, origin, altitude: float, every: int, source) -> _Mission:
    ks = waypoint_indices(result.steps, every)
    positions = np.asarray(result.positions, dtype=float)
    paths = [local_to_geodetic(positions[ks, u, :], origin, altitude, check=False) for u in range(positions.shape[1])]
    lat, lon, height = (np.array([p[i] for p in paths]).reshape(len(paths), len(ks)) for i in range(3))
    bad = ~(np.isfinite(lat) & np.isfinite(lon) & np.isfinite(height))
    if np.any(bad):
        u, j = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"UAV {u + 1} has no finite geodetic position at step {int(ks[j])} (local {positions[ks[j], u].tolist()} m "
            f"from the origin {origin}); nothing was written"
        )
    return _Mission(result, origin, float(altitude), int(every), source, ks, lat, lon, height)


def _ground_point(xy, origin) -> list[float]:
    """``[lon, lat, height]`` of a local ground point at the origin's height (GeoJSON order)."""
    la, lo, h = (float(v[0]) for v in local_to_geodetic(np.asarray(xy, dtype=float)[None], origin, 0.0))
    return [lo, la, h]


def _write_wpl(mission: _Mission, out: Path) -> list[Path]:
    """One QGC WPL 110 mission per UAV: ``uav_NN.waypoints``."""
    written = []
    for u in range(mission.lat.shape[0]):
        path = out / f"uav_{u + 1:02d}.waypoints"  # one-based, as the UAVs of the GeoJSON and the reports
        atomic_write_text(path, _wpl_text(mission.origin, mission.lat[u], mission.lon[u], mission.altitude))
        written.append(path)
    return written


def _latlon(points, origin) -> list[list[float]]:
    """``[[lat, lon], ...]`` of local points (m) on the ground of the origin."""
    lat, lon, _ = local_to_geodetic(np.asarray(points, dtype=float).reshape(-1, 2), origin, 0.0)
    return [[float(a), float(b)] for a, b in zip(lat, lon)]


def _geofence(scenario, origin) -> dict:
    """The plan's ``geoFence``: the operating area (inclusion), no-fly zones and hard threat circles (exclusion)."""
    polygons, circles = [], []
    if scenario is not None:
        if getattr(scenario, "operating_area", None) is not None:
            polygons.append({"inclusion": True, "polygon": _latlon(scenario.operating_area, origin), "version": 1})
        for zone in getattr(scenario, "no_fly_zones", ()):
            polygons.append({"inclusion": False, "polygon": _latlon(zone.vertices, origin), "version": 1})
        for threat in scenario.threats:
            if getattr(threat, "hard_radius", None):
                circles.append({"circle": {"center": _latlon(threat.center, origin)[0], "radius": float(threat.hard_radius)},
                                "inclusion": False, "version": 1})
    return {"circles": circles, "polygons": polygons, "version": 2}


def _write_qgc_plan(mission: _Mission, out: Path) -> list[Path]:
    """One QGroundControl ``.plan`` per UAV: waypoints as SimpleItems and the airspace as its geofence."""
    scenario, origin, altitude = mission.result.scenario, mission.origin, mission.altitude
    fence = _geofence(scenario, origin)
    speed = float(scenario.speed) if scenario is not None else 0.0
    written = []
    for u in range(mission.lat.shape[0]):
        items = [
            {
                "AMSLAltAboveTerrain": None,
                "Altitude": altitude,
                "AltitudeMode": 1,
                "autoContinue": True,
                "command": MAV_CMD_NAV_WAYPOINT,
                "doJumpId": i + 1,
                "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
                "params": [0, 0, 0, None, float(la), float(lo), altitude],
                "type": "SimpleItem",
            }
            for i, (la, lo) in enumerate(zip(mission.lat[u], mission.lon[u]))
        ]
        plan = {
            "fileType": "Plan",
            "geoFence": fence,
            "groundStation": "QGroundControl",
            "mission": {
                "cruiseSpeed": speed,
                "firmwareType": 0,
                "globalPlanAltitudeMode": 1,
                "hoverSpeed": 0,
                "items": items,
                "plannedHomePosition": [origin[0], origin[1], origin[2]],
                "vehicleType": 1,
                "version": 2,
            },
            "rallyPoints": {"points": [], "version": 2},
            "version": 1,
        }
        path = out / f"uav_{u + 1:02d}.plan"  # one-based, as uav_NN.waypoints
        atomic_write_text(path, json.dumps(plan, indent=1, allow_nan=False) + "\n")
        written.append(path)
    return written


def split_antimeridian(coordinates: Sequence[Sequence[float]]) -> list[list[list[float]]]:
    """A line of ``[lon, lat, height]`` points split where it crosses longitude +/-180 (RFC 7946, 3.1.9).

    Between two consecutive points more than 180 degrees of longitude apart the line takes
    the short way, across the antimeridian: the crossing point is interpolated linearly in
    (unwrapped) longitude, latitude and height, and ends one part at +/-180 and starts the
    next at -/+180. A line that never crosses is returned as one part.

    >>> split_antimeridian([[179.0, 0.0, 0.0], [-179.0, 2.0, 0.0]])
    [[[179.0, 0.0, 0.0], [180.0, 1.0, 0.0]], [[-180.0, 1.0, 0.0], [-179.0, 2.0, 0.0]]]
    """
    parts: list[list[list[float]]] = [[]]
    previous = None
    for point in coordinates:
        point = [float(v) for v in point]
        if previous is not None and abs(point[0] - previous[0]) > 180.0:
            side = 180.0 if previous[0] > 0 else -180.0  # the meridian on the previous point's side
            unwrapped = point[0] + (360.0 if side > 0 else -360.0)
            f = (side - previous[0]) / (unwrapped - previous[0])
            lat = previous[1] + f * (point[1] - previous[1])
            height = previous[2] + f * (point[2] - previous[2])
            parts[-1].append([side, lat, height])
            parts.append([[-side, lat, height]])
        parts[-1].append(point)
        previous = point
    return parts


def _line_geometry(coordinates: list[list[float]]) -> dict:
    parts = split_antimeridian(coordinates)
    if len(parts) == 1:
        return {"type": "LineString", "coordinates": parts[0]}
    return {"type": "MultiLineString", "coordinates": parts}


def _write_geojson(mission: _Mission, out: Path) -> list[Path]:
    """``mission.geojson``: a LineString per UAV (split at the antimeridian), points for the emitters, estimates and threats."""
    result, origin = mission.result, mission.origin
    scenario = result.scenario
    team_names = [t.name for t in scenario.teams] if scenario is not None else []
    sensors = np.asarray(result.sensors)
    features = []
    for u in range(mission.lat.shape[0]):
        team = int(result.team_of_uav[u])
        coordinates = [[lo, la, h] for la, lo, h in zip(mission.lat[u].tolist(), mission.lon[u].tolist(), mission.height[u].tolist())]
        features.append(
            {
                "type": "Feature",
                "geometry": _line_geometry(coordinates),
                "properties": {
                    "kind": "path",
                    "uav": u + 1,  # one-based, as people number UAVs and teams
                    "team": team + 1,
                    "team_name": team_names[team] if team < len(team_names) else "",
                    "sensors": _sensor_list(sensors[:, u]),
                    "altitude_above_home_m": mission.altitude,
                    "steps": [int(k) for k in mission.steps],
                },
            }
        )

    def point(xy, **properties):
        return {"type": "Feature", "geometry": {"type": "Point", "coordinates": _ground_point(xy, origin)}, "properties": properties}

    final_error = np.sqrt(result.squared_error[-1])
    for i, emitter in enumerate(np.asarray(result.emitters, dtype=float)):
        name = team_names[i] if i < len(team_names) else ""
        features.append(point(emitter, kind="emitter", team=i + 1, team_name=name))
        estimate_properties = {"kind": "estimate", "team": i + 1, "team_name": name, "step": int(result.steps)}
        if np.isfinite(final_error[i]):
            estimate_properties["error_m"] = float(final_error[i])
        features.append(point(result.estimates[-1, i], **estimate_properties))
    if scenario is not None:
        for j, threat in enumerate(scenario.threats):
            features.append(point(threat.center, kind="threat", threat=j + 1, kappa_m=float(threat.kappa)))
    document = {
        "type": "FeatureCollection",
        "features": features,
        "properties": {
            "origin": {"lat_deg": origin[0], "lon_deg": origin[1], "alt_m": origin[2]},
            "every": mission.every,
            "source": mission.source,
        },
    }
    path = out / "mission.geojson"
    atomic_write_text(path, json.dumps(document, indent=1, allow_nan=False) + "\n")
    return [path]


_WRITERS = {"qgc-wpl": _write_wpl, "qgc-plan": _write_qgc_plan, "geojson": _write_geojson}
"""``fmt`` -> ``writer(mission, out_dir) -> list of Path``; a new format adds its writer here."""
