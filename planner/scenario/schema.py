"""The scenario file format as data: which keys exist, their kinds, units and unit suffixes.

Every quantity is stored in SI units; a file may also write it in kilometres or degrees by
adding a suffix to its key (``emitter_km``, ``uav_headings_deg``). ``docs/scenario-format.md``
is the reference for users; this module is the one the reader checks files against.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import date, datetime, time

import numpy as np

from .model import DYNAMIC


_KM = 1000.0
_DEG = math.pi / 180.0


@dataclass(frozen=True)
class _Form:
    key: str
    unit: str
    factor: float = 1.0


@dataclass(frozen=True)
class _Field:
    target: str  # dataclass field it fills
    kind: str  # number | integer | point | points | vector | string | sensors
    forms: tuple[_Form, ...]
    required: bool = False


def _length(target: str, kind: str, required: bool = False) -> _Field:
    return _Field(target, kind, (_Form(target, "m"), _Form(target + "_km", "km", _KM)), required)


def _angle(target: str, kind: str, unit: str, required: bool = False) -> _Field:
    return _Field(target, kind, (_Form(target, unit), _Form(target + "_deg", unit.replace("rad", "deg"), _DEG)), required)


def _plain(target: str, kind: str, unit: str = "", required: bool = False) -> _Field:
    return _Field(target, kind, (_Form(target, unit),), required)


_SCENARIO_FIELDS = (
    _plain("name", "string"),
    _plain("description", "string"),
    _plain("speed", "number", "m/s"),
    _plain("dt", "number", "s"),
    _Field("turn_rate_deg", "number", (_Form("turn_rate_deg", "deg/s"), _Form("turn_rate", "rad/s", 1.0 / _DEG))),
    _length("clearance", "number"),
    _plain("information", "string"),
    _length("min_separation", "number"),
)
_NOISE_FIELDS = (
    _angle("sigma_aoa", "number", "rad", required=True),
    _plain("sigma_tdoa", "number", "m", required=True),
    _plain("sigma_sc", "number", "s", required=True),
    _plain("gamma", "number"),
    _angle("scan_rate", "number", "rad/s"),
)
_TEAM_FIELDS = (
    _plain("name", "string"),
    _length("emitter", "point", required=True),
    _length("initial_guess", "point", required=True),
    _length("uav_positions", "points", required=True),
    _plain("sensors", "sensors", required=True),
    _plain("beta", "number", required=True),
    _length("hard_radius", "number", required=True),
    _angle("uav_headings", "vector", "rad"),
)
_THREAT_FIELDS = (
    _length("center", "point", required=True),
    _length("kappa", "number", required=True),
    _length("hard_radius", "number"),
)
_ZONE_FIELDS = (
    _plain("name", "string"),
    _length("vertices", "points", required=True),
)
_AREA_FIELDS = (_length("vertices", "points", required=True),)
# [[events]]: the fields of each event type (planner.scenario.events), besides its "type".
_EVENT_FIELDS = {
    "uav_lost": (_plain("step", "integer", required=True), _plain("uav", "integer", required=True)),
    "sensor_dropout": (
        _plain("uav", "integer", required=True),
        _plain("start", "integer"),
        _plain("stop", "integer"),
        _plain("kind", "string"),
    ),
    "measurement_outlier": (
        _plain("step", "integer", required=True),
        _plain("uav", "integer", required=True),
        _plain("sigmas", "number"),
    ),
    "gps_noise": (
        _length("sigma", "number", required=True),
        _plain("start", "integer"),
        _plain("stop", "integer"),
        _plain("uav", "integer"),
    ),
}
_TABLES = {
    "noise": "table",
    "operating_area": "table",
    "teams": "array of tables",
    "threats": "array of tables",
    "no_fly_zones": "array of tables",
    "events": "array of tables",
}
_CONTEXTS = ("teams", "threats", "no_fly_zones", "events")  # arrays of tables
_RESERVED = {
    "horizon": "receding-horizon planner settings",
    "run": "run settings",
}

_KIND_EXPECTED = {
    "number": "a number",
    "integer": "a whole number (TOML integer)",
    "point": "an array [x, y] of 2 numbers",
    "points": "an array of points [[x, y], ...]",
    "vector": "an array of numbers",
    "string": "a string",
    "sensors": f'"{DYNAMIC}" or an array of sensor kinds ("AOA", "TDOA", "SC")',
}


def _toml_type(value) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, Mapping):
        return "table"
    if isinstance(value, (list, tuple)):
        return "array"
    if isinstance(value, datetime):
        return "datetime"
    if isinstance(value, date):
        return "date"
    if isinstance(value, time):
        return "time"
    return type(value).__name__


def _is_number(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))


def _path_str(path: Sequence) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z_\"'][A-Za-z0-9_\-.\"' ]*?)\s*\]\]?\s*(#.*)?$")

