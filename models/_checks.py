"""Input validation shared by the public functions of ``models`` (and reused by ``planner``).

Every check raises ``ValueError`` or ``TypeError`` naming the argument, what is allowed and
what was given. Nothing here is symbolic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

COMPILED_CACHE_SIZE = 32
"""Most compiled functions kept per builder keyed on a sensor combination: a dynamic team of K
UAVs has up to 3^K combinations, so every such cache is bounded (least recently used first
out; an evicted one is rebuilt when it comes back)."""

SENSOR_KINDS = ("AOA", "TDOA", "SC")

# Minimum number of UAVs of one kind for that kind to contribute any information
# (docs/paper-notes.md: AOA >= 1, TDOA >= 2, SC >= 2).
MIN_UAVS = {"AOA": 1, "TDOA": 2, "SC": 2}

# A UAV closer than this to the emitter has no defined bearing.
MIN_RANGE = 1e-6

# Limits that keep every derived number finite. Squared distances, ranges to the power
# 2 + gamma, determinants of information (a square of it) and the turn circles all stay far
# from overflow with lengths up to MAX_LENGTH and noise levels in SIGMA_RANGE, for every range
# from MIN_RANGE up; the values of any real mission lie well inside them.
MAX_LENGTH = 1e9
"""m: largest coordinate magnitude, radius, threat scale, clearance, step length or turn radius."""
MAX_DURATION = 1e9
"""s: largest time step."""
SIGMA_RANGE = (1e-30, 1e30)
"""Noise standard deviations at unit range and the beam scan rate, in their own units."""
MAX_BETA = 1e6
"""Largest range-force exponent of eq. (8)."""


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _float_array(name: str, value, what: str) -> np.ndarray:
    """``value`` as a float array; refuse what only converts by accident (bools, complex, text)."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be {what} of numbers, got {type(value).__name__} {_short(value)}") from exc
    if raw.dtype.kind in "bcUSV" or (raw.dtype.kind == "O" and any(isinstance(v, (bool, complex, str, bytes)) for v in raw.ravel())):
        if isinstance(value, np.ndarray):
            given = f"a {raw.dtype} array"
        elif isinstance(value, (str, bytes)):
            given = type(value).__name__
        else:
            word = {"b": "boolean", "c": "complex", "U": "text", "S": "bytes", "V": "raw", "O": "mixed"}[raw.dtype.kind]
            given = f"{type(value).__name__} of {word} values"
        raise TypeError(f"{name} must be {what} of real numbers, got {given} {_short(value)}")
    try:
        return np.array(raw, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be {what} of numbers, got {type(value).__name__} {_short(value)}") from exc


def as_float(
    name: str, value, *, positive: bool = False, nonnegative: bool = False, maximum: float | None = None, unit: str = ""
) -> float:
    """Return ``value`` as a finite float, or raise naming ``name``.

    ``maximum`` bounds its magnitude (``|value| <= maximum``, ``unit`` for the message).
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if positive and not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")
    if nonnegative and not value >= 0:
        raise ValueError(f"{name} must be >= 0, got {value}")
    if maximum is not None and abs(value) > maximum:
        bound = f"<= {maximum:g}" if (positive or nonnegative) else f"within +/- {maximum:g}"
        raise ValueError(f"{name} must be {bound}{' ' + unit if unit else ''} (larger values cannot give finite results), got {value:g}")
    return value


def as_sigma(name: str, value) -> float:
    """A noise level (or scan rate) in :data:`SIGMA_RANGE`, or raise naming ``name``."""
    value = as_float(name, value, positive=True)
    low, high = SIGMA_RANGE
    if not low <= value <= high:
        raise ValueError(f"{name} must be in [{low:g}, {high:g}] (outside, the information over- or underflows), got {value:g}")
    return value


def check_extent(name: str, arr: np.ndarray, limit: float = MAX_LENGTH) -> np.ndarray:
    """Refuse coordinates of magnitude above ``limit`` (m), naming ``name`` and the index."""
    big = np.argwhere(np.abs(arr) > limit)
    if big.size:
        index = tuple(int(i) for i in big[0])
        where = f" at index {index}" if arr.ndim > 1 else ""
        raise ValueError(
            f"{name} must lie within {limit:g} m of the origin in each coordinate (larger values cannot give finite "
            f"results), got {arr[index]:g}{where}"
        )
    return arr


def as_points(name: str, value, *, rows: int | None = None, allow_empty: bool = False) -> np.ndarray:
    """Return ``value`` as a finite ``(n, 2)`` float array, or raise naming ``name``."""
    arr = _float_array(name, value, "an (n, 2) array")
    if arr.size == 0 and allow_empty:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2), got shape {arr.shape}")
    if arr.shape[0] == 0 and not allow_empty:
        raise ValueError(f"{name} must hold at least one point, got shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise ValueError(f"{name} must have shape ({rows}, 2), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} must be finite, got {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return arr


def as_point(name: str, value) -> np.ndarray:
    """Return ``value`` as a finite ``(2,)`` float array, or raise naming ``name``."""
    arr = _float_array(name, value, "a point (x, y)")
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def as_sensors(value, n_uavs: int, *, name: str = "sensors", require_information: bool = True) -> tuple[str, ...]:
    """Return ``value`` as a tuple of sensor kinds, one per UAV.

    With ``require_information`` every kind used must have enough UAVs to measure
    anything (one TDOA or one SC UAV alone yields no measurement).
    """
    if isinstance(value, str) or not isinstance(value, Sequence) and not isinstance(value, np.ndarray):
        raise TypeError(f"{name} must be a sequence of sensor kinds {SENSOR_KINDS}, got {value!r}")
    kinds = tuple(str(k).upper() if isinstance(k, str) else k for k in value)
    for j, k in enumerate(kinds):
        # Only strings are compared: an array element would compare elementwise.
        if not isinstance(k, str) or k not in SENSOR_KINDS:
            raise ValueError(f"{name}[{j}] must be one of {SENSOR_KINDS}, got {_short(value[j])}")
    if len(kinds) != n_uavs:
        raise ValueError(f"{name} must name one sensor kind per UAV ({n_uavs}), got {len(kinds)}")
    if require_information:
        for kind in SENSOR_KINDS:
            count = kinds.count(kind)
            if 0 < count < MIN_UAVS[kind]:
                raise ValueError(
                    f"{name}: a single {kind} UAV measures nothing ({kind} needs at least "
                    f"{MIN_UAVS[kind]} UAVs), got {kinds}"
                )
    return kinds


def check_ranges(uav_positions: np.ndarray, emitter: np.ndarray, *, name: str = "uav_positions") -> None:
    """Refuse a UAV that sits on the emitter (its bearing is undefined)."""
    ranges = np.hypot(*(uav_positions - emitter).T)
    close = np.flatnonzero(ranges < MIN_RANGE)
    if close.size:
        j = int(close[0])
        raise ValueError(
            f"{name}[{j}] = {uav_positions[j].tolist()} coincides with the emitter "
            f"{emitter.tolist()}: the range must be > {MIN_RANGE} m"
        )


def as_fim(name: str, value) -> np.ndarray:
    """Return ``value`` as a finite symmetric positive semi-definite (2, 2) array."""
    if value is None:
        return np.zeros((2, 2))
    arr = _float_array(name, value, "a (2, 2) array")
    if arr.shape != (2, 2):
        raise ValueError(f"{name} must have shape (2, 2), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    scale = max(float(np.abs(arr).max()), 1e-300)
    if abs(arr[0, 1] - arr[1, 0]) > 1e-9 * scale:
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()}")
    if np.linalg.eigvalsh(0.5 * (arr + arr.T)).min() < -1e-9 * scale:
        raise ValueError(f"{name} must be positive semi-definite, got {arr.tolist()}")
    return 0.5 * (arr + arr.T)

