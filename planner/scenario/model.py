"""The scenario data model: Team, Threat and Scenario, frozen and validated.

A :class:`Scenario` is the complete, validated input of a simulation: one or more
:class:`Team` objects (each hunting one emitter), the ground :class:`Threat` circles every UAV
keeps away from, the :class:`models.NoiseModel` and the flight limits. All are frozen
dataclasses checked in ``__post_init__``; their arrays are read-only numpy arrays and they
compare by value. Reading and writing files is :mod:`planner.scenario.reader` and
:mod:`planner.scenario.writer`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np

from models import NoiseModel
from models._checks import (
    MAX_BETA,
    MAX_DURATION,
    MAX_LENGTH,
    MIN_RANGE,
    SENSOR_KINDS,
    as_float,
    as_point,
    as_points,
    as_sensors,
    check_extent,
    check_ranges,
)

from .events import EVENT_TYPES, UavLost
from .zones import NoFlyZone, as_polygon, check_start_positions


DYNAMIC = "dynamic"
"""``Team.sensors`` value meaning: the sensor kinds are allocated anew at every step (eq. 21)."""

INFORMATION_MODES = ("instantaneous", "cumulative")
"""``Scenario.information``: steer on the next step's FIM alone (the paper) or on the prior
information accumulated so far plus the next step's (TAES 2012)."""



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


def _check_flight_limits(speed: float, dt: float, turn_rate_deg: float) -> None:
    """Refuse a step length, turn per step or turn radius that cannot give finite, meaningful moves."""
    step = speed * dt
    if not step <= MAX_LENGTH:
        raise ValueError(
            f"speed * dt (the step length) must be <= {MAX_LENGTH:g} m (larger values cannot give finite results), "
            f"got {step:g} m (speed {speed:g} m/s, dt {dt:g} s)"
        )
    turn = turn_rate_deg * dt
    if not turn <= 180.0:
        raise ValueError(
            f"turn_rate_deg * dt (the largest turn in one step) must be <= 180 deg, got {turn:g} deg "
            f"(turn_rate_deg {turn_rate_deg:g}, dt {dt:g} s)"
        )
    radius = step / (2.0 * math.sin(0.5 * math.radians(turn)))
    if not radius <= MAX_LENGTH:
        raise ValueError(
            f"turn_rate_deg = {turn_rate_deg:g} is too small for speed * dt = {step:g} m: the turn radius "
            f"speed * dt / (2 sin(turn_rate * dt / 2)) would be {radius:g} m, above {MAX_LENGTH:g} m"
        )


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
    hard_radius : float, m, optional
        A circle no UAV's path may enter, guaranteed by the safety layer
        (:mod:`planner.steering.safety`) in both planning modes; ``None`` (default): the soft
        factor alone, which gives no distance anybody can count on.
    """

    center: np.ndarray
    kappa: float
    hard_radius: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _readonly(check_extent("center", as_point("center", self.center))))
        object.__setattr__(self, "kappa", as_float("kappa", self.kappa, positive=True, maximum=MAX_LENGTH, unit="m"))
        if self.hard_radius is not None:
            object.__setattr__(self, "hard_radius", as_float("hard_radius", self.hard_radius, nonnegative=True, maximum=MAX_LENGTH, unit="m"))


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
        emitter = check_extent("emitter", as_point("emitter", self.emitter))
        guess = check_extent("initial_guess", as_point("initial_guess", self.initial_guess))
        if isinstance(self.uav_positions, (Sequence, np.ndarray)) and len(self.uav_positions) == 0:
            raise ValueError("uav_positions must hold at least one UAV (a (K, 2) array, K >= 1), got an empty team")
        positions = check_extent("uav_positions", as_points("uav_positions", self.uav_positions))
        n = positions.shape[0]
        sensors = _as_sensors(self.sensors, n)
        beta = as_float("beta", self.beta, nonnegative=True, maximum=MAX_BETA)
        hard_radius = as_float("hard_radius", self.hard_radius, positive=True, maximum=MAX_LENGTH, unit="m")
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
    no_fly_zones : sequence of NoFlyZone, optional
        Airspace no UAV path may enter (simple polygons, convex or not). Default none.
    operating_area : (n, 2) array, m, optional
        A simple polygon every UAV path must stay inside; ``None`` (default): no limit.
    min_separation : float, m
        Distance no two active UAVs come within, at any instant, guaranteed by the safety
        layer in both modes (default 100). ``0`` restores the paper's soft collision factor
        alone (for reproducing the paper; then no distance is guaranteed).
    events : sequence of events, optional
        Faults to inject into a run (:mod:`planner.scenario.events`: ``UavLost``, ``SensorDropout``,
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
    no_fly_zones: tuple = ()
    operating_area: np.ndarray | None = None
    min_separation: float = 100.0

    def __post_init__(self) -> None:
        teams = self._as_tuple("teams", self.teams, Team)
        if not teams:
            raise ValueError("teams must hold at least one Team, got none")
        threats = self._as_tuple("threats", self.threats, Threat)
        if not isinstance(self.noise, NoiseModel):
            raise TypeError(f"noise must be a models.NoiseModel, got {type(self.noise).__name__} {self.noise!r}")
        speed = as_float("speed", self.speed, positive=True)
        dt = as_float("dt", self.dt, positive=True, maximum=MAX_DURATION, unit="s")
        turn_rate_deg = as_float("turn_rate_deg", self.turn_rate_deg, positive=True)
        clearance = as_float("clearance", self.clearance, positive=True, maximum=MAX_LENGTH, unit="m")
        _check_flight_limits(speed, dt, turn_rate_deg)
        if not isinstance(self.information, str) or self.information not in INFORMATION_MODES:
            raise ValueError(f"information must be one of {INFORMATION_MODES}, got {self.information!r}")
        name = _check_name("name", self.name)
        description = _check_name("description", self.description)
        events = self._as_events(self.events, sum(t.n_uavs for t in teams))
        zones = self._as_tuple("no_fly_zones", self.no_fly_zones, NoFlyZone)
        area = None if self.operating_area is None else as_polygon("operating_area", self.operating_area)
        min_separation = as_float("min_separation", self.min_separation, nonnegative=True, maximum=MAX_LENGTH, unit="m")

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
        check_start_positions(points, labels, zones, threats, area, min_separation)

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
            ("no_fly_zones", zones),
            ("operating_area", area),
            ("min_separation", min_separation),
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
                raise TypeError(f"events[{i}] must be one of {names} (planner.scenario.events), got {type(event).__name__} {event!r}")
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
    def hard_threats(self) -> list[int]:
        """Indices of the threats with a hard circle (``hard_radius > 0``)."""
        return [l for l, t in enumerate(self.threats) if t.hard_radius]

    @property
    def guarantees(self) -> bool:
        """Whether the safety layer has anything to guarantee beyond the keep-out circles."""
        return self.min_separation > 0 or bool(self.no_fly_zones) or self.operating_area is not None or bool(self.hard_threats)

    @property
    def threat_kappas(self) -> np.ndarray:
        """(L,) threat scales ``kappa``, m."""
        return np.array([t.kappa for t in self.threats], dtype=float)

