"""Fault-injection events of a run: lost UAVs, sensor dropouts, wild measurements, GPS noise.

Events are frozen, validated dataclasses. A :class:`~planner.scenario.Scenario` holds them in
its ``events`` field (``[[events]]`` tables in a scenario file, ``docs/scenario-format.md``);
:func:`~planner.closed_loop.simulate` injects them into the closed loop. ``docs/failure-modes.md``
says what the loop does with each.

Conventions
-----------
* ``step`` (and ``start``, ``stop``) count measurement indices ``k = 0..steps`` of the run,
  the first axis of the :class:`~planner.results.SimulationResult` arrays.
* A step range is half open, as in Python: ``start <= k < stop``; ``stop = None`` means to
  the end of the run.
* ``uav`` is the UAV's index over the whole scenario (teams in order, UAVs in team order),
  the second axis of ``result.positions``. The scenario checks it is in range.

Examples
--------
>>> UavLost(step=120, uav=2)
UavLost(step=120, uav=2)
>>> SensorDropout(uav=0, start=10, stop=20, kind="sc").kind
'SC'
>>> event_from_dict(event_to_dict(GpsNoise(sigma=5.0))) == GpsNoise(sigma=5.0)
True
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields
from typing import Any, ClassVar

import numpy as np

from models._checks import MAX_LENGTH, SENSOR_KINDS, as_float

__all__ = [
    "EVENT_TYPES",
    "Event",
    "UavLost",
    "SensorDropout",
    "MeasurementOutlier",
    "GpsNoise",
    "event_from_dict",
    "event_to_dict",
]


def _whole(name: str, value, minimum: int = 0) -> int:
    """``value`` as an ``int >= minimum``, or raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be a whole number >= {minimum}, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be a whole number >= {minimum}, got {value}")
    return int(value)


def _stop(value, start: int) -> int | None:
    if value is None:
        return None
    stop = _whole("stop", value, 0)
    if stop <= start:
        raise ValueError(f"stop must be > start = {start} (the range start <= k < stop is half open), got {stop}")
    return stop


def _in_range(k: int, start: int, stop: int | None) -> bool:
    return start <= k and (stop is None or k < stop)


@dataclass(frozen=True)
class UavLost:
    """A UAV lost at a step: from index ``step`` on it neither measures nor moves.

    Parameters
    ----------
    step : int
        First index at which the UAV is gone (``>= 0``). Its position stays frozen at
        ``positions[step]`` in the result.
    uav : int
        Scenario-wide UAV index.
    """

    step: int
    uav: int

    type: ClassVar[str] = "uav_lost"

    def __post_init__(self) -> None:
        object.__setattr__(self, "step", _whole("step", self.step))
        object.__setattr__(self, "uav", _whole("uav", self.uav))


@dataclass(frozen=True)
class SensorDropout:
    """No measurement (or none of one kind) from a UAV over ``start <= k < stop``.

    Parameters
    ----------
    uav : int
        Scenario-wide UAV index.
    start : int
        First index without the measurement (default 0).
    stop : int or None
        First index with it again; ``None`` (default) means never.
    kind : {"AOA", "TDOA", "SC"} or None
        Only this sensor kind is out (a dynamic team's allocation then avoids giving it to
        the UAV); ``None`` (default): every sensor of the UAV is out.
    """

    uav: int
    start: int = 0
    stop: int | None = None
    kind: str | None = None

    type: ClassVar[str] = "sensor_dropout"

    def __post_init__(self) -> None:
        object.__setattr__(self, "uav", _whole("uav", self.uav))
        start = _whole("start", self.start)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "stop", _stop(self.stop, start))
        if self.kind is not None:
            if not isinstance(self.kind, str) or self.kind.upper() not in SENSOR_KINDS:
                raise ValueError(f"kind must be one of {SENSOR_KINDS} or None (every sensor), got {self.kind!r}")
            object.__setattr__(self, "kind", self.kind.upper())

    def active_at(self, k: int) -> bool:
        """Whether the dropout is in force at index ``k``."""
        return _in_range(k, self.start, self.stop)


@dataclass(frozen=True)
class MeasurementOutlier:
    """A wild value in one UAV's measurement at one step.

    The UAV's own raw observation of that step (its bearing for AOA, its time of arrival,
    as a range, for TDOA, its beam-passage time, as an angle, for SC) is off by ``sigmas``
    standard deviations of its noise at that range; every measured value built from it
    (the TDOA range differences, the two SC angles it is part of) carries the error. No
    effect if the UAV does not measure at that step.

    Parameters
    ----------
    step : int
        Index of the wild measurement (``>= 0``).
    uav : int
        Scenario-wide UAV index.
    sigmas : float
        Size of the error in standard deviations (default 100; negative flips its sign).
    """

    step: int
    uav: int
    sigmas: float = 100.0

    type: ClassVar[str] = "measurement_outlier"

    def __post_init__(self) -> None:
        object.__setattr__(self, "step", _whole("step", self.step))
        object.__setattr__(self, "uav", _whole("uav", self.uav))
        object.__setattr__(self, "sigmas", as_float("sigmas", self.sigmas))


@dataclass(frozen=True)
class GpsNoise:
    """Noisy self-positions: UAV positions reported with Gaussian noise over a step range.

    The planner, the sensor allocation and the estimator's measurement records see the
    reported positions ``truth + N(0, sigma^2 I)`` (drawn afresh for every UAV and index);
    the UAVs themselves fly exactly (each flies the displacement the planner commanded from
    its true position) and measure from where they truly are.

    Parameters
    ----------
    sigma : float
        Standard deviation of each coordinate's error, m (``>= 0``).
    start : int
        First index with noise (default 0).
    stop : int or None
        First index without it again; ``None`` (default): to the end.
    uav : int or None
        Scenario-wide UAV index; ``None`` (default): every UAV.
    """

    sigma: float
    start: int = 0
    stop: int | None = None
    uav: int | None = None

    type: ClassVar[str] = "gps_noise"

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma", as_float("sigma", self.sigma, nonnegative=True, maximum=MAX_LENGTH, unit="m"))
        start = _whole("start", self.start)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "stop", _stop(self.stop, start))
        if self.uav is not None:
            object.__setattr__(self, "uav", _whole("uav", self.uav))

    def active_at(self, k: int) -> bool:
        """Whether the noise is in force at index ``k``."""
        return _in_range(k, self.start, self.stop)


Event = UavLost | SensorDropout | MeasurementOutlier | GpsNoise

EVENT_TYPES: dict[str, type] = {cls.type: cls for cls in (UavLost, SensorDropout, MeasurementOutlier, GpsNoise)}
"""The ``type`` string of each event class, as written in ``[[events]]`` tables."""


def event_to_dict(event) -> dict[str, Any]:
    """``{"type": ..., field: value, ...}`` of an event; fields that are ``None`` are left out."""
    if not isinstance(event, tuple(EVENT_TYPES.values())):
        raise TypeError(f"event must be one of {', '.join(c.__name__ for c in EVENT_TYPES.values())}, got {type(event).__name__}")
    out: dict[str, Any] = {"type": event.type}
    for f in fields(event):
        value = getattr(event, f.name)
        if value is not None:
            out[f.name] = value
    return out


def event_from_dict(d: Mapping[str, Any]):
    """The event a mapping like :func:`event_to_dict`'s output describes.

    Raises
    ------
    ValueError, TypeError
        An unknown ``type``, unknown or missing fields, or invalid values.
    """
    if not isinstance(d, Mapping):
        raise TypeError(f"an event must be a mapping with a 'type' key, got {type(d).__name__}")
    kind = d.get("type")
    if kind not in EVENT_TYPES:
        raise ValueError(f"type must be one of {tuple(EVENT_TYPES)}, got {kind!r}")
    cls = EVENT_TYPES[kind]
    names = [f.name for f in fields(cls)]
    unknown = [k for k in d if k != "type" and k not in names]
    if unknown:
        raise ValueError(f"unknown field {unknown[0]!r} for a {kind} event; its fields are {', '.join(names)}")
    missing = [f.name for f in fields(cls) if f.default is MISSING and f.name not in d]
    if missing:
        raise ValueError(f"a {kind} event needs the field {missing[0]!r}; its fields are {', '.join(names)}")
    return cls(**{k: v for k, v in d.items() if k != "type"})
