"""Scenarios: UAV teams, their emitters, ground threats and noise, validated; TOML files.

A :class:`Scenario` is the complete, validated input of a simulation: one or more
:class:`Team` objects (each hunting one emitter), the ground :class:`Threat` circles every UAV
keeps away from, the :class:`models.NoiseModel` and the flight limits. All three are frozen
dataclasses checked in ``__post_init__``; their arrays are read-only numpy arrays and they
compare by value, so ``load_scenario(p) == load_scenario(p)``.

Scenario files are TOML (``docs/scenario-format.md`` documents the format). They are read with
:mod:`tomllib` only, so loading never executes code. Quantities are stored in SI units
(metres, seconds, radians); a file may also write a quantity in kilometres or degrees by
adding a unit suffix to its key (``emitter_km``, ``uav_headings_deg``, ...).

Examples
--------
>>> from models import NoiseModel
>>> team = Team(emitter=[0, 0], initial_guess=[1000, -500], uav_positions=[[30e3, 0], [30e3, 2e3]],
...             sensors=("AOA", "AOA"), beta=5, hard_radius=5e3)
>>> scenario = Scenario(teams=(team,), threats=(Threat([15e3, 3e3], 500),),
...                     noise=NoiseModel(sigma_aoa=1e-6, sigma_tdoa=1e-3, sigma_sc=1e-7))
>>> scenario.n_uavs, scenario.step_length
(2, 30.0)
>>> scenario_from_dict(scenario_to_dict(scenario)) == scenario
True
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from datetime import date, datetime, time
from typing import Any

import numpy as np

from models import NoiseModel
from models._checks import MIN_RANGE, SENSOR_KINDS, as_float, as_point, as_points, as_sensors, check_ranges

from .events import EVENT_TYPES, UavLost, event_to_dict

__all__ = [
    "DYNAMIC",
    "INFORMATION_MODES",
    "Team",
    "Threat",
    "Scenario",
    "ScenarioError",
    "ScenarioTypeError",
    "n_measurements",
    "load_scenario",
    "save_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "dump_scenario_toml",
]

DYNAMIC = "dynamic"
"""``Team.sensors`` value meaning: the sensor kinds are allocated anew at every step (eq. 21)."""

INFORMATION_MODES = ("instantaneous", "cumulative")
"""``Scenario.information``: steer on the next step's FIM alone (the paper) or on the prior
information accumulated so far plus the next step's (TAES 2012)."""


# --------------------------------------------------------------------------------------------
# helpers shared by the dataclasses


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def _value_key(obj) -> tuple:
    """The dataclass's fields with arrays turned into hashable, value-compared tuples."""
    key = []
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, np.ndarray):
            value = (value.shape, tuple(value.ravel().tolist()))
        key.append(value)
    return tuple(key)


class _ValueEquality:
    """``__eq__`` and ``__hash__`` by value for frozen dataclasses holding numpy arrays."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return _value_key(self) == _value_key(other)

    def __hash__(self) -> int:
        return hash((type(self).__name__, _value_key(self)))

    def replace(self, **changes):
        """A copy with some fields changed, validated again (:func:`dataclasses.replace`)."""
        return dataclasses.replace(self, **changes)


def _check_name(name: str, value) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a string, got {type(value).__name__} {value!r}")
    return value


def n_measurements(sensors: Sequence[str]) -> int:
    """Number of scalar measurements a fixed sensor combination yields per step.

    AOA gives one bearing per UAV; ``n`` TDOA UAVs give ``n - 1`` range differences (against
    the first TDOA UAV); ``n`` SC UAVs give ``n - 1`` angles (consecutive pairs).

    >>> n_measurements(("SC", "SC", "AOA")), n_measurements(("TDOA", "TDOA"))
    (2, 1)
    """
    count = 0
    for kind in SENSOR_KINDS:
        k = sum(1 for s in sensors if s == kind)
        if k:
            count += k if kind == "AOA" else k - 1
    return count


def _as_sensors(value, n_uavs: int) -> str | tuple[str, ...]:
    if isinstance(value, str):
        if value.lower() != DYNAMIC:
            raise ValueError(
                f"sensors must be {DYNAMIC!r} or a sequence of sensor kinds {SENSOR_KINDS}, one per UAV, "
                f"got {value!r}"
            )
        if n_uavs < 2:
            raise ValueError(f"sensors = {DYNAMIC!r} needs a team of >= 2 UAVs, got {n_uavs}")
        return DYNAMIC
    kinds = as_sensors(value, n_uavs, name="sensors", require_information=True)
    count = n_measurements(kinds)
    if count < 2:
        raise ValueError(
            f"sensors {kinds} give {count} scalar measurement(s) per step; a fixed combination needs >= 2 "
            f"in all (AOA counts 1 per UAV, TDOA and SC n - 1 each), got {count}"
        )
    return kinds


# --------------------------------------------------------------------------------------------
# the dataclasses


@dataclass(frozen=True, eq=False)
class Threat(_ValueEquality):
    """A ground threat the UAVs keep away from (soft factor of paper eq. 19).

    Parameters
    ----------
    center : (2,) array, m
        Position of the threat.
    kappa : float, m
        Threat range scale: the steering objective is multiplied by
        ``1 - exp(-||p - center|| / kappa)`` for every UAV position ``p``.
    """

    center: np.ndarray
    kappa: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _readonly(as_point("center", self.center)))
        object.__setattr__(self, "kappa", as_float("kappa", self.kappa, positive=True))


@dataclass(frozen=True, eq=False)
class Team(_ValueEquality):
    """One UAV team and the emitter it geolocates.

    Parameters
    ----------
    emitter : (2,) array, m
        True emitter location. Used only to simulate measurements; the planner never sees it.
    initial_guess : (2,) array, m
        Coarse pre-mission estimate of the emitter: the first estimate the team steers on.
    uav_positions : (K, 2) array, m
        Start positions of the team's UAVs, in team order.
    sensors : tuple of str or ``"dynamic"``
        One kind (``"AOA"``, ``"TDOA"``, ``"SC"``) per UAV, fixed for the mission, or
        ``"dynamic"``: the kinds are allocated at every step (paper eq. 21; needs K >= 2).
        A fixed combination must let every kind it uses measure (TDOA and SC need >= 2 UAVs)
        and give >= 2 scalar measurements in all (:func:`n_measurements`).
    beta : float
        Range-force exponent of paper eq. (8), ``>= 0``.
    hard_radius : float, m
        Hard distance ``d``: no UAV of the team comes closer than this to the emitter estimate.
    uav_headings : (K,) array, rad, optional
        Start headings from +x (east), counter-clockwise. Default: every UAV pointing at the
        initial guess.
    name : str, optional
        Label for plots and reports.

    Raises
    ------
    ValueError, TypeError
        Non-finite or misshapen input; an initial guess or a UAV exactly on the emitter; two
        UAVs at the same place; a UAV starting inside the hard radius of the initial guess.
    """

    emitter: np.ndarray
    initial_guess: np.ndarray
    uav_positions: np.ndarray
    sensors: str | tuple[str, ...]
    beta: float
    hard_radius: float
    uav_headings: np.ndarray | None = None
    name: str = ""

    def __post_init__(self) -> None:
        emitter = as_point("emitter", self.emitter)
        guess = as_point("initial_guess", self.initial_guess)
        if isinstance(self.uav_positions, (Sequence, np.ndarray)) and len(self.uav_positions) == 0:
            raise ValueError("uav_positions must hold at least one UAV (a (K, 2) array, K >= 1), got an empty team")
        positions = as_points("uav_positions", self.uav_positions)
        n = positions.shape[0]
        sensors = _as_sensors(self.sensors, n)
        beta = as_float("beta", self.beta, nonnegative=True)
        hard_radius = as_float("hard_radius", self.hard_radius, positive=True)
        name = _check_name("name", self.name)

        if np.hypot(*(guess - emitter)) < MIN_RANGE:
            raise ValueError(
                f"initial_guess {guess.tolist()} coincides with the emitter {emitter.tolist()}: "
                f"the initial guess must differ from the true location by > {MIN_RANGE} m"
            )
        check_ranges(positions, emitter, name="uav_positions")
        for j in range(n):
            for m in range(j):
                if np.hypot(*(positions[j] - positions[m])) < MIN_RANGE:
                    raise ValueError(
                        f"uav_positions[{j}] = {positions[j].tolist()} duplicates uav_positions[{m}]: "
                        f"UAVs must start at distinct positions"
                    )
        to_guess = np.hypot(*(positions - guess).T)
        inside = np.flatnonzero(to_guess < hard_radius)
        if inside.size:
            j = int(inside[0])
            raise ValueError(
                f"uav_positions[{j}] = {positions[j].tolist()} starts {to_guess[j]:.1f} m from the "
                f"initial_guess {guess.tolist()}, inside the team's hard_radius = {hard_radius} m: "
                f"UAVs must start outside the hard radius"
            )

        if self.uav_headings is None:
            headings = np.arctan2(guess[1] - positions[:, 1], guess[0] - positions[:, 0])
        else:
            try:
                headings = np.array(self.uav_headings, dtype=float)
            except (TypeError, ValueError) as exc:
                raise TypeError(
                    f"uav_headings must be a ({n},) array of numbers (rad), got {type(self.uav_headings).__name__}"
                ) from exc
            if headings.shape != (n,):
                raise ValueError(f"uav_headings must have shape ({n},), one per UAV, got shape {headings.shape}")
            if not np.all(np.isfinite(headings)):
                raise ValueError(f"uav_headings must be finite, got {headings.tolist()}")

        for field, value in (
            ("emitter", _readonly(emitter)),
            ("initial_guess", _readonly(guess)),
            ("uav_positions", _readonly(positions)),
            ("sensors", sensors),
            ("beta", beta),
            ("hard_radius", hard_radius),
            ("uav_headings", _readonly(headings)),
            ("name", name),
        ):
            object.__setattr__(self, field, value)

    @property
    def n_uavs(self) -> int:
        """Number of UAVs ``K`` in the team."""
        return int(self.uav_positions.shape[0])

    @property
    def is_dynamic(self) -> bool:
        """Whether the sensor kinds are allocated at every step."""
        return self.sensors == DYNAMIC


@dataclass(frozen=True, eq=False)
class Scenario(_ValueEquality):
    """Everything a simulation needs: teams, threats, noise and flight limits.

    Parameters
    ----------
    teams : sequence of Team
        At least one team. UAVs are numbered across teams in order (``team_of_uav``).
    threats : sequence of Threat
        Ground threats every UAV keeps away from (may be empty).
    noise : models.NoiseModel
        Measurement noise of the three sensor kinds.
    speed : float, m/s
        Constant UAV speed ``v``.
    dt : float, s
        Time step ``T`` between measurements and steering decisions.
    turn_rate_deg : float, deg/s
        Maximum turn rate.
    clearance : float, m
        Collision scale ``rho`` of the soft UAV-UAV factor (eq. 19).
    information : {"instantaneous", "cumulative"}
        Steer on the next step's FIM alone, or on the accumulated information plus it.
    name, description : str, optional
        Labels.
    events : sequence of events, optional
        Faults to inject into a run (:mod:`planner.events`: ``UavLost``, ``SensorDropout``,
        ``MeasurementOutlier``, ``GpsNoise``); their ``uav`` indices count the UAVs of all
        teams in order and must be in range; a UAV is lost at most once. Default none.

    Examples
    --------
    >>> s = load_scenario("examples/scenarios/fig1a_sc_sc.toml")  # doctest: +SKIP
    >>> s.team_of_uav  # doctest: +SKIP
    array([0, 0, 0, 1, 1, 1])
    """

    teams: tuple[Team, ...]
    threats: tuple[Threat, ...]
    noise: NoiseModel
    speed: float = 30.0
    dt: float = 1.0
    turn_rate_deg: float = 5.0
    clearance: float = 20.0
    information: str = "instantaneous"
    name: str = ""
    description: str = ""
    events: tuple = ()

    def __post_init__(self) -> None:
        teams = self._as_tuple("teams", self.teams, Team)
        if not teams:
            raise ValueError("teams must hold at least one Team, got none")
        threats = self._as_tuple("threats", self.threats, Threat)
        if not isinstance(self.noise, NoiseModel):
            raise TypeError(f"noise must be a models.NoiseModel, got {type(self.noise).__name__} {self.noise!r}")
        speed = as_float("speed", self.speed, positive=True)
        dt = as_float("dt", self.dt, positive=True)
        turn_rate_deg = as_float("turn_rate_deg", self.turn_rate_deg, positive=True)
        clearance = as_float("clearance", self.clearance, positive=True)
        if not isinstance(self.information, str) or self.information not in INFORMATION_MODES:
            raise ValueError(f"information must be one of {INFORMATION_MODES}, got {self.information!r}")
        name = _check_name("name", self.name)
        description = _check_name("description", self.description)
        events = self._as_events(self.events, sum(t.n_uavs for t in teams))

        labels = [f"teams[{i}].uav_positions[{j}]" for i, t in enumerate(teams) for j in range(t.n_uavs)]
        points = np.concatenate([t.uav_positions for t in teams])
        for a in range(len(points)):
            for b in range(a):
                if np.hypot(*(points[a] - points[b])) < MIN_RANGE:
                    raise ValueError(
                        f"{labels[a]} = {points[a].tolist()} duplicates {labels[b]}: UAVs must start at "
                        f"distinct positions"
                    )
            for l, threat in enumerate(threats):
                if np.hypot(*(points[a] - threat.center)) < MIN_RANGE:
                    raise ValueError(
                        f"{labels[a]} = {points[a].tolist()} sits on threats[{l}].center: a UAV must not "
                        f"start at a threat's center"
                    )

        for field, value in (
            ("teams", teams),
            ("threats", threats),
            ("speed", speed),
            ("dt", dt),
            ("turn_rate_deg", turn_rate_deg),
            ("clearance", clearance),
            ("name", name),
            ("description", description),
            ("events", events),
        ):
            object.__setattr__(self, field, value)

    @staticmethod
    def _as_events(value, n_uavs: int) -> tuple:
        classes = tuple(EVENT_TYPES.values())
        names = ", ".join(cls.__name__ for cls in classes)
        if isinstance(value, (str, bytes, Mapping, *classes)) or not isinstance(value, Sequence):
            raise TypeError(f"events must be a sequence of events ({names}), got {type(value).__name__}")
        events = tuple(value)
        lost: dict[int, int] = {}
        for i, event in enumerate(events):
            if not isinstance(event, classes):
                raise TypeError(f"events[{i}] must be one of {names} (planner.events), got {type(event).__name__} {event!r}")
            uav = getattr(event, "uav", None)
            if uav is not None and uav >= n_uavs:
                raise ValueError(
                    f"events[{i}].uav must name a UAV of the scenario, 0..{n_uavs - 1} (numbered across teams "
                    f"in order), got {uav}"
                )
            if isinstance(event, UavLost):
                if uav in lost:
                    raise ValueError(f"events[{i}].uav = {uav} is lost twice (also by events[{lost[uav]}]); a UAV is lost once")
                lost[uav] = i
        return events

    @staticmethod
    def _as_tuple(name: str, value, cls) -> tuple:
        if isinstance(value, (str, bytes, Mapping, cls)) or not isinstance(value, Sequence):
            raise TypeError(f"{name} must be a sequence of {cls.__name__}, got {type(value).__name__}")
        items = tuple(value)
        for i, item in enumerate(items):
            if not isinstance(item, cls):
                raise TypeError(f"{name}[{i}] must be a {cls.__name__}, got {type(item).__name__} {item!r}")
        return items

    @property
    def turn_rate(self) -> float:
        """Maximum turn rate, rad/s."""
        return math.radians(self.turn_rate_deg)

    @property
    def max_turn(self) -> float:
        """Largest heading change in one step, rad (``turn_rate * dt``)."""
        return self.turn_rate * self.dt

    @property
    def step_length(self) -> float:
        """Distance flown in one step, m (``speed * dt``)."""
        return self.speed * self.dt

    @property
    def n_teams(self) -> int:
        """Number of teams."""
        return len(self.teams)

    @property
    def n_uavs(self) -> int:
        """Number of UAVs ``U`` over all teams."""
        return sum(t.n_uavs for t in self.teams)

    @property
    def team_of_uav(self) -> np.ndarray:
        """(U,) int array: the team index of every UAV."""
        return np.repeat(np.arange(self.n_teams), [t.n_uavs for t in self.teams])

    @property
    def team_slices(self) -> list[slice]:
        """One slice per team into the U axis of ``uav_positions`` and ``uav_headings``."""
        stops = np.cumsum([t.n_uavs for t in self.teams])
        return [slice(int(stop - t.n_uavs), int(stop)) for t, stop in zip(self.teams, stops)]

    @property
    def uav_positions(self) -> np.ndarray:
        """(U, 2) start positions of all UAVs, teams in order, m."""
        return np.concatenate([t.uav_positions for t in self.teams])

    @property
    def uav_headings(self) -> np.ndarray:
        """(U,) start headings of all UAVs, rad."""
        return np.concatenate([t.uav_headings for t in self.teams])

    @property
    def emitters(self) -> np.ndarray:
        """(n_teams, 2) true emitter locations, m."""
        return np.array([t.emitter for t in self.teams])

    @property
    def initial_guesses(self) -> np.ndarray:
        """(n_teams, 2) initial emitter estimates, m."""
        return np.array([t.initial_guess for t in self.teams])

    @property
    def threat_centers(self) -> np.ndarray:
        """(L, 2) threat centers, m (``(0, 2)`` without threats)."""
        return np.reshape(np.array([t.center for t in self.threats], dtype=float), (-1, 2))

    @property
    def threat_kappas(self) -> np.ndarray:
        """(L,) threat scales ``kappa``, m."""
        return np.array([t.kappa for t in self.threats], dtype=float)


# --------------------------------------------------------------------------------------------
# errors


class ScenarioError(ValueError):
    """A scenario file or dictionary that cannot be loaded.

    Attributes
    ----------
    file : str or None
        The file (or the ``source`` label of :func:`scenario_from_dict`).
    field : str or None
        Key path of the offending entry, e.g. ``"teams[1].hard_radius"``.
    line : int or None
        1-based line in the file where the key was found, if it was.
    reason : str
        The message without the location.
    """

    def __init__(self, reason: str, *, file: str | None = None, field: str | None = None, line: int | None = None):
        self.reason, self.file, self.field, self.line = reason, file, field, line
        location = ""
        if file is not None:
            location = f"{file}, line {line}: " if line is not None else f"{file}: "
        super().__init__(location + reason)

    def __reduce__(self):
        return _rebuild_error, (type(self), self.reason, self.file, self.field, self.line)


class ScenarioTypeError(ScenarioError, TypeError):
    """A :class:`ScenarioError` for a value of the wrong type (also a ``TypeError``)."""


def _rebuild_error(cls, reason, file, field, line):
    return cls(reason, file=file, field=field, line=line)


# --------------------------------------------------------------------------------------------
# the file format: which keys exist, in which units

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
)
# [[events]]: the fields of each event type (planner.events), besides its "type".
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
_TABLES = {"noise": "table", "teams": "array of tables", "threats": "array of tables", "events": "array of tables"}
_CONTEXTS = ("teams", "threats", "events")  # arrays of tables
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


class _Loader:
    """Turns a parsed TOML document (or an equivalent dict) into a validated Scenario."""

    def __init__(self, source: str, text: str | None = None):
        self.source = source
        self.lines = text.splitlines() if text is not None else []
        self.written: dict[tuple, dict[str, str]] = {}  # context -> {field: key as written}

    # ---- locating keys in the raw text

    def line_of(self, path: Sequence) -> int | None:
        """1-based line of the key at ``path`` (or of its table header), searched in the raw text."""
        if not self.lines or not path:
            return None
        path = tuple(path)
        if path[0] in _CONTEXTS and len(path) > 1 and isinstance(path[1], int):
            context, rest = path[:2], path[2:]
        elif path[0] == "noise" and len(path) > 1:
            context, rest = path[:1], path[1:]
        else:
            context, rest = (), path
        key = next((p for p in rest if isinstance(p, str)), None)
        key_re = None if key is None else re.compile(rf"^\s*(?:{re.escape(key)}|\"{re.escape(key)}\"|'{re.escape(key)}')\s*[=.]")
        counters: dict[str, int] = {}
        current: tuple = ()
        seen = not context
        for number, line in enumerate(self.lines, start=1):
            header = _HEADER.match(line)
            if header:
                name = header.group(2).strip().strip("\"'")
                if header.group(1) == "[[":
                    counters[name] = counters.get(name, -1) + 1
                    current = (name, counters[name])
                else:
                    current = (name,)
                seen = seen or current == context
                if key is None and current == context:
                    return number
                if not context and key is not None and name.split(".")[0] == key:
                    return number
                continue
            if key_re is not None and current == context and key_re.match(line):
                return number
        if key is not None and not seen:  # inline tables, dotted keys: the first mention anywhere
            anywhere = re.compile(rf"(?:^|[\s{{,.\"'])(?:{re.escape(key)})[\"']?\s*=")
            for number, line in enumerate(self.lines, start=1):
                if anywhere.search(line.split("#", 1)[0]):
                    return number
        return None

    def error(self, reason: str, path: Sequence, *, type_error: bool = False) -> ScenarioError:
        cls = ScenarioTypeError if type_error else ScenarioError
        return cls(reason, file=self.source, field=_path_str(path) or None, line=self.line_of(path))

    # ---- structure

    def check_keys(self, table: Mapping, context: tuple, specs: Sequence[_Field], tables: Sequence[str] = ()) -> None:
        valid = [form.key for spec in specs for form in spec.forms] + list(tables)
        for key in table:
            if key in valid:
                continue
            path = context + (key,)
            if not isinstance(key, str):
                raise self.error(f"keys must be strings, got {_short(key)} in {_path_str(context) or 'the top level'}", context)
            if not context and key in _RESERVED:
                raise self.error(
                    f"{key!r} is reserved for {_RESERVED[key]} in a future version of the format and is not "
                    f"supported yet",
                    path,
                )
            close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}?" if close else f"valid keys here: {', '.join(valid)}"
            raise self.error(f"unknown key {_path_str(path)!r}; {hint}", path)

    def read_fields(self, table: Mapping, context: tuple, specs: Sequence[_Field]) -> dict[str, Any]:
        """Type-check and convert the fields of one table to SI; remember the keys as written."""
        values: dict[str, Any] = {}
        written = self.written.setdefault(context, {})
        for spec in specs:
            present = [form for form in spec.forms if form.key in table]
            if len(present) > 1:
                keys = " and ".join(form.key for form in present)
                raise self.error(
                    f"{_path_str(context + (spec.target,))} is given twice ({keys}); give only one form",
                    context + (present[1].key,),
                )
            if not present:
                if spec.required:
                    forms = " or ".join(f"{f.key} ({f.unit})" if f.unit else f.key for f in spec.forms)
                    where = _path_str(context) or "the top level"
                    raise ScenarioError(
                        f"missing required key {spec.target!r} in {where}: give {forms}",
                        file=self.source,
                        field=_path_str(context + (spec.target,)),
                        line=self.line_of(context),
                    )
                continue
            form = present[0]
            written[spec.target] = form.key
            value = self.check_type(table[form.key], spec.kind, context + (form.key,))
            if form.factor != 1.0:
                value = value * form.factor if spec.kind == "number" else np.asarray(value, dtype=float) * form.factor
            values[spec.target] = value
        return values

    def check_type(self, value, kind: str, path: tuple):
        def bad(expected: str = _KIND_EXPECTED[kind], at: tuple = path, given=value):
            return self.error(
                f"{_path_str(at)} must be {expected}, got {_toml_type(given)} {_short(given)}", at, type_error=True
            )

        if isinstance(value, np.ndarray):
            value = value.tolist()
        if kind == "number":
            if not _is_number(value):
                raise bad()
            return float(value)
        if kind == "integer":
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise bad()
            return int(value)
        if kind == "string":
            if not isinstance(value, str):
                raise bad()
            return value
        if kind == "sensors":
            if isinstance(value, str):
                return value
            if not isinstance(value, (list, tuple)):
                raise bad()
            for j, item in enumerate(value):
                if not isinstance(item, str):
                    raise bad("a sensor kind string", path + (j,), item)
            return list(value)
        if not isinstance(value, (list, tuple)):
            raise bad()
        if kind == "vector":
            for j, item in enumerate(value):
                if not _is_number(item):
                    raise bad("a number", path + (j,), item)
            return [float(v) for v in value]
        if kind == "point":
            return self.check_point(value, path)
        if kind == "points":
            return [self.check_point(row, path + (j,)) for j, row in enumerate(value)]
        raise AssertionError(kind)  # unreachable: kinds are fixed above

    def check_point(self, value, path: tuple) -> list[float]:
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if not isinstance(value, (list, tuple)):
            raise self.error(
                f"{_path_str(path)} must be {_KIND_EXPECTED['point']}, got {_toml_type(value)} {_short(value)}",
                path,
                type_error=True,
            )
        if len(value) != 2:
            raise self.error(f"{_path_str(path)} must be a point [x, y] of 2 numbers, got {len(value)} values", path)
        for j, item in enumerate(value):
            if not _is_number(item):
                raise self.error(
                    f"{_path_str(path + (j,))} must be a number, got {_toml_type(item)} {_short(item)}",
                    path + (j,),
                    type_error=True,
                )
        return [float(v) for v in value]

    def table(self, value, path: tuple) -> Mapping:
        if not isinstance(value, Mapping):
            raise self.error(f"{_path_str(path)} must be a table, got {_toml_type(value)} {_short(value)}", path, type_error=True)
        return value

    def array_of_tables(self, value, path: tuple) -> list[Mapping]:
        if not isinstance(value, (list, tuple)):
            raise self.error(
                f"{_path_str(path)} must be an array of tables ([[{path[-1]}]]), got {_toml_type(value)} {_short(value)}",
                path,
                type_error=True,
            )
        return [self.table(item, path + (i,)) for i, item in enumerate(value)]

    # ---- building, with the dataclasses' own errors given a location

    def build(self, cls: Callable, values: Mapping, context: tuple, specs: Sequence[_Field]):
        try:
            return cls(**values)
        except (ValueError, TypeError) as exc:
            raise self.locate(exc, context, specs) from exc

    def locate(self, exc: Exception, context: tuple, specs: Sequence[_Field]) -> ScenarioError:
        message = str(exc)
        targets = {spec.target for spec in specs}
        path: tuple = context
        match = re.match(r"(?:(teams|threats|events)\[(\d+)\]\.)?([A-Za-z_]\w*)", message)
        if match and match.group(1):  # a Scenario-level message naming its own context
            path = (match.group(1), int(match.group(2)))
            written = self.written.get(path, {})
            field = match.group(3)
            if field in written:
                path += (written[field],)
        elif match and match.group(3) in targets:
            field = match.group(3)
            written = self.written.get(context, {})
            key = written.get(field, field)
            path = context + (key,)
            if context:
                message = f"{_path_str(context)}.{message}"
            if key != field:
                message += f" (after unit conversion; given as {_path_str(context + (key,))})"
        elif context:
            message = f"{_path_str(context)}: {message}"
        cls = ScenarioTypeError if isinstance(exc, TypeError) else ScenarioError
        return cls(message, file=self.source, field=_path_str(path) or None, line=self.line_of(path))

    def scenario(self, document) -> Scenario:
        if not isinstance(document, Mapping):
            raise ScenarioTypeError(
                f"a scenario must be a table (mapping), got {_toml_type(document)}", file=self.source
            )
        self.check_keys(document, (), _SCENARIO_FIELDS, tuple(_TABLES))
        top = self.read_fields(document, (), _SCENARIO_FIELDS)

        if "noise" not in document:
            raise self.error("missing required table [noise] (sigma_aoa, sigma_tdoa, sigma_sc, gamma, scan_rate)", ())
        noise_table = self.table(document["noise"], ("noise",))
        self.check_keys(noise_table, ("noise",), _NOISE_FIELDS)
        noise = self.build(NoiseModel, self.read_fields(noise_table, ("noise",), _NOISE_FIELDS), ("noise",), _NOISE_FIELDS)

        if "teams" not in document:
            raise self.error("missing required array of tables [[teams]]: a scenario needs at least one team", ())
        team_tables = self.array_of_tables(document["teams"], ("teams",))
        if not team_tables:
            raise self.error("teams must hold at least one team, got none", ("teams",))
        teams = []
        for i, table in enumerate(team_tables):
            context = ("teams", i)
            self.check_keys(table, context, _TEAM_FIELDS)
            teams.append(self.build(Team, self.read_fields(table, context, _TEAM_FIELDS), context, _TEAM_FIELDS))

        threats = []
        for l, table in enumerate(self.array_of_tables(document.get("threats", []), ("threats",))):
            context = ("threats", l)
            self.check_keys(table, context, _THREAT_FIELDS)
            threats.append(self.build(Threat, self.read_fields(table, context, _THREAT_FIELDS), context, _THREAT_FIELDS))

        events = [
            self.event(table, ("events", e))
            for e, table in enumerate(self.array_of_tables(document.get("events", []), ("events",)))
        ]

        return self.build(
            Scenario,
            dict(top, teams=tuple(teams), threats=tuple(threats), noise=noise, events=tuple(events)),
            (),
            _SCENARIO_FIELDS,
        )

    def event(self, table: Mapping, context: tuple):
        """One ``[[events]]`` table: its ``type`` picks the event class and its keys."""
        types = tuple(EVENT_TYPES)
        if "type" not in table:
            raise ScenarioError(
                f"missing required key 'type' in {_path_str(context)}: give one of {', '.join(map(repr, types))}",
                file=self.source,
                field=_path_str(context + ("type",)),
                line=self.line_of(context),
            )
        kind = self.check_type(table["type"], "string", context + ("type",))
        if kind not in EVENT_TYPES:
            close = difflib.get_close_matches(kind, types, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise self.error(f"{_path_str(context + ('type',))} must be one of {types}, got {kind!r}{hint}", context + ("type",))
        specs = _EVENT_FIELDS[kind]
        self.check_keys(table, context, specs, ("type",))
        return self.build(EVENT_TYPES[kind], self.read_fields(table, context, specs), context, specs)


# --------------------------------------------------------------------------------------------
# public loading and writing


def scenario_from_dict(d: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Build a :class:`Scenario` from a dictionary laid out like a scenario file.

    The same keys, unit suffixes and checks as :func:`load_scenario` (which is this function
    applied to the parsed TOML file).

    Parameters
    ----------
    d : mapping
        Top-level keys, ``"noise"`` (mapping), ``"teams"``, ``"threats"`` and ``"events"``
        (lists of mappings), as in ``docs/scenario-format.md``.
    source : str
        Name used in error messages in place of a file name.

    Raises
    ------
    ScenarioError
        Unknown or missing keys, wrong types, both unit forms of one quantity, or a value the
        dataclasses reject; the error names ``source`` and the key path.
    """
    return _Loader(source).scenario(d)


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a TOML scenario file.

    Parameters
    ----------
    path : str or path-like
        The ``.toml`` file (format: ``docs/scenario-format.md``).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Invalid TOML, unknown keys (with the closest valid key suggested), wrong types,
        missing keys or invalid values; the message names the file, the key path and, where
        it can be found, the line.
    TypeError
        ``path`` is not a file name.
    OSError
        The file cannot be read.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a file name (str or path-like), got {type(path).__name__} {_short(path)}")
    source = os.fspath(path)
    if not isinstance(source, str):
        raise TypeError(f"path must be a file name (str or path-like), got {type(path).__name__} {_short(path)}")
    with open(path, "rb") as fh:
        raw = fh.read()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text (TOML files are UTF-8): {exc}", file=source) from exc
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"at line (\d+)", str(exc))
        raise ScenarioError(
            f"invalid TOML: {exc}", file=source, line=int(match.group(1)) if match else None
        ) from exc
    return _Loader(source, text).scenario(document)


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The scenario as plain Python data in base SI units (JSON- and TOML-able).

    Keys follow the file format with base-unit keys only (``emitter`` in m, ``uav_headings``
    in rad, ``turn_rate_deg`` in deg/s). Empty names and descriptions are left out, and so
    is ``events`` when there are none (and every event field that is ``None``).
    ``scenario_from_dict(scenario_to_dict(s)) == s``.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    out: dict[str, Any] = {}
    if scenario.name:
        out["name"] = scenario.name
    if scenario.description:
        out["description"] = scenario.description
    out.update(
        speed=scenario.speed,
        dt=scenario.dt,
        turn_rate_deg=scenario.turn_rate_deg,
        clearance=scenario.clearance,
        information=scenario.information,
    )
    noise = scenario.noise
    out["noise"] = {
        "sigma_aoa": noise.sigma_aoa,
        "sigma_tdoa": noise.sigma_tdoa,
        "sigma_sc": noise.sigma_sc,
        "gamma": noise.gamma,
        "scan_rate": noise.scan_rate,
    }
    teams = []
    for team in scenario.teams:
        entry: dict[str, Any] = {"name": team.name} if team.name else {}
        entry.update(
            emitter=team.emitter.tolist(),
            initial_guess=team.initial_guess.tolist(),
            uav_positions=team.uav_positions.tolist(),
            sensors=team.sensors if team.is_dynamic else list(team.sensors),
            beta=team.beta,
            hard_radius=team.hard_radius,
            uav_headings=team.uav_headings.tolist(),
        )
        teams.append(entry)
    out["teams"] = teams
    out["threats"] = [{"center": t.center.tolist(), "kappa": t.kappa} for t in scenario.threats]
    if scenario.events:
        out["events"] = [event_to_dict(e) for e in scenario.events]
    return out


def _toml_string(text: str) -> str:
    escapes = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}
    out = []
    for ch in text:
        if ch in escapes:
            out.append(escapes[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"cannot write a non-finite number {value} to a scenario file")
        return repr(value)  # shortest text that parses back to the same float
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(v, (list, tuple)) for v in value):
            return "[\n" + "".join(f"    {_toml_value(v)},\n" for v in value) + "]"
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} {value!r} to a scenario file")


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_\-]+", key) else _toml_string(key)


def _toml_table(table: Mapping[str, Any]) -> list[str]:
    """``key = value`` lines of one table's plain values (sub-tables are written separately)."""
    return [
        f"{_toml_key(k)} = {_toml_value(v)}"
        for k, v in table.items()
        if not isinstance(v, Mapping) and not (isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v))
    ]


def dump_scenario_toml(scenario: Scenario) -> str:
    """The scenario as TOML text in base SI units; ``load_scenario`` reads it back exactly.

    Floats are written as their shortest round-tripping decimal, so
    ``load(dump(s)) == s`` holds bit for bit.
    """
    data = scenario_to_dict(scenario)
    lines = [
        "# uavplan scenario written by planner.scenario.dump_scenario_toml.",
        "# Base units: m, s, rad (turn_rate_deg in deg/s). Format: docs/scenario-format.md.",
        "",
    ]
    lines += _toml_table(data)
    for key, value in data.items():
        if isinstance(value, Mapping):
            lines += ["", f"[{_toml_key(key)}]", *_toml_table(value)]
        elif isinstance(value, list) and value and all(isinstance(x, Mapping) for x in value):
            for item in value:
                lines += ["", f"[[{_toml_key(key)}]]", *_toml_table(item)]
    return "\n".join(lines) + "\n"


def save_scenario(scenario: Scenario, path: str | os.PathLike) -> None:
    """Write :func:`dump_scenario_toml` output to ``path`` (UTF-8), atomically.

    The text goes to a temporary file next to ``path`` that then replaces it
    (:mod:`planner._atomic`): an interrupted save leaves the old file or the new one whole.
    """
    from ._atomic import atomic_write_text

    atomic_write_text(path, dump_scenario_toml(scenario))
