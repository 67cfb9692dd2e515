"""The file forms of a run's result: ``result.npz`` + ``result.json``, or one ``.npz``.

A saved result is a directory with two files:

``result.npz``
    Every array field of the result (:meth:`SimulationResult.array_fields`), under its own
    name, with its dtype. Strings are stored as numpy unicode arrays, so
    ``numpy.load(path, allow_pickle=False)`` reads the file; nothing is pickled.
``result.json``
    The scenario (:func:`~planner.scenario.scenario_to_dict`, base SI units), the run's
    metadata, the versions of uavplan, CasADi, numpy and Python, the seed, and summary
    figures (final RMSE and ``A_1sigma`` per team, closest approaches to threats and between
    UAVs, median planning time). Standard JSON: non-finite numbers are written as ``null`` in
    the summary and tagged in the metadata so that they load back as they were.

:func:`read_result` gives back a result equal to the one saved: the same arrays with the same
dtypes, the same metadata, and a scenario equal to the original. Both files are written
atomically (:mod:`planner._atomic`).

A single-file form (:func:`write_result_file`, :func:`read_result_file`) holds the arrays and
the JSON document in one ``.npz``; Monte Carlo campaigns store each run that way.

Examples
--------
>>> result.save("out/run1")                    # doctest: +SKIP
>>> SimulationResult.load("out/run1")          # doctest: +SKIP

The functions here know nothing of :class:`~planner.results.SimulationResult` beyond what
they are given: the class to build comes in as ``result_class`` (its ``array_fields()`` and
its constructor), so this module sits below the result type in the layering.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from .._atomic import atomic_write_bytes, atomic_write_text, check_output_directory, clean_directory
from ..scenario import scenario_from_dict, scenario_to_dict

__all__ = [
    "ResultFileError",
    "RESULT_ARRAYS",
    "RESULT_JSON",
    "FORMAT",
    "FORMAT_VERSION",
    "write_result",
    "read_result",
    "write_result_file",
    "read_result_file",
    "result_summary",
    "versions",
    "to_json_value",
    "from_json_value",
]

log = logging.getLogger(__name__)

RESULT_ARRAYS = "result.npz"
RESULT_JSON = "result.json"
FORMAT = "uavplan-result"
FORMAT_VERSION = 1
_JSON_KEY = "__json__"  # the JSON document inside a single-file result
# Arrays added after format version 1 was fixed: files written before them load with these.
_LATER_ARRAYS = {
    "allocation_time": lambda arrays: np.zeros(arrays["positions"].shape[0]),
    "unsafe": lambda arrays: np.zeros(arrays["keep_out_active"].shape, dtype=bool),
}
_ZIP_MAGIC = b"PK\x03\x04"


class ResultFileError(ValueError):
    """A saved result that cannot be read: damaged, not a uavplan result, or inconsistent.

    Attributes
    ----------
    file : str
        The file at fault (``result.npz``, ``result.json`` or a single-file result).
    reason : str
        What is wrong with it.
    """

    def __init__(self, file, reason: str):
        self.file, self.reason = str(file), reason
        super().__init__(f"{file}: {reason}")

    def __reduce__(self):
        return type(self), (self.file, self.reason)


def _brief(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 120 else text[:117] + "..."


# --------------------------------------------------------------------------------------------
# JSON with exact round trips of the Python values metadata may hold


def to_json_value(value: Any) -> Any:
    """``value`` as JSON-able data that :func:`from_json_value` turns back into an equal value.

    Plain ``None``, ``bool``, ``int``, ``str`` and finite ``float`` pass through; lists and
    dicts with string keys are converted item by item. Tuples, non-finite floats, numpy
    scalars and arrays are tagged (``{"__tuple__": [...]}``, ``{"__float__": "inf"}``,
    ``{"__ndarray__": [...], "dtype": ..., "shape": ...}``).
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else {"__float__": repr(value)}
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biufU":
            raise TypeError(f"cannot store a numpy array of dtype {value.dtype} in result metadata")
        return {
            "__ndarray__": [to_json_value(v) for v in value.ravel().tolist()],
            "dtype": value.dtype.str,
            "shape": list(value.shape),
        }
    if isinstance(value, tuple):
        return {"__tuple__": [to_json_value(v) for v in value]}
    if isinstance(value, list):
        return [to_json_value(v) for v in value]
    if isinstance(value, dict):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise TypeError(f"metadata keys must be strings, got {type(key).__name__} {key!r}")
            out[key] = to_json_value(item)
        return out
    raise TypeError(f"cannot store {type(value).__name__} {value!r} in result metadata (JSON)")


def from_json_value(value: Any) -> Any:
    """Inverse of :func:`to_json_value`."""
    if isinstance(value, list):
        return [from_json_value(v) for v in value]
    if isinstance(value, dict):
        if set(value) == {"__float__"}:
            return float(value["__float__"])
        if set(value) == {"__tuple__"}:
            return tuple(from_json_value(v) for v in value["__tuple__"])
        if set(value) == {"__ndarray__", "dtype", "shape"}:
            items = [from_json_value(v) for v in value["__ndarray__"]]
            return np.array(items, dtype=np.dtype(value["dtype"])).reshape(value["shape"])
        return {key: from_json_value(item) for key, item in value.items()}
    return value


def _finite_or_none(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _json_text(document: dict) -> str:
    return json.dumps(document, indent=2, allow_nan=False) + "\n"


# --------------------------------------------------------------------------------------------
# what result.json holds besides the arrays


def versions() -> dict[str, str]:
    """Versions of uavplan, CasADi, numpy and Python."""
    from importlib import metadata

    try:
        uavplan = metadata.version("uavplan")
    except metadata.PackageNotFoundError:
        uavplan = "unknown"
    try:
        import casadi

        casadi_version = str(casadi.__version__)
    except ImportError:  # pragma: no cover - casadi is a hard dependency
        casadi_version = "unknown"
    return {
        "uavplan": uavplan,
        "casadi": casadi_version,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def _min_pair_distance(positions: np.ndarray) -> tuple[float, list[int] | None]:
    """Closest approach between any two UAVs over the run, and the pair (U >= 2)."""
    U = positions.shape[1]
    if U < 2:
        return math.inf, None
    best, pair = math.inf, None
    for a in range(U):
        d = np.hypot(*(positions[:, a + 1 :, :] - positions[:, a : a + 1, :]).transpose(2, 0, 1))
        if d.size and d.min() < best:
            best = float(d.min())
            pair = [a, a + 1 + int(np.unravel_index(np.argmin(d), d.shape)[1])]
    return best, pair


def result_summary(result) -> dict[str, Any]:
    """Summary figures of one result (JSON-able; non-finite numbers as ``None``).

    Keys: ``steps``, ``final_rmse_m`` and ``final_area_1sigma_m2`` and
    ``final_crlb_trace_m2`` (one per team), ``min_distance_to_threats_m`` (one per threat,
    any UAV, any step), ``min_distance_to_emitters_m`` (per team, its own UAVs),
    ``min_distance_between_uavs_m`` with ``closest_uav_pair`` (the two UAVs' numbers, from 1:
    UAV ``n`` is index ``n - 1`` of the arrays), ``median_planning_time_s``,
    ``fallback_steps``, ``keep_out_steps``, ``estimator_failures`` and ``wall_time_s``.
    """
    positions = np.asarray(result.positions, dtype=float)
    team_of_uav = np.asarray(result.team_of_uav)
    emitters = np.asarray(result.emitters, dtype=float)
    summary: dict[str, Any] = {"steps": int(positions.shape[0] - 1)}
    summary["final_rmse_m"] = [_finite_or_none(v) for v in np.sqrt(result.squared_error[-1])]
    summary["final_area_1sigma_m2"] = [_finite_or_none(v) for v in result.area_1sigma[-1]]
    summary["final_crlb_trace_m2"] = [_finite_or_none(v) for v in result.crlb_trace[-1]]
    scenario = result.scenario
    threats = scenario.threat_centers if scenario is not None else np.zeros((0, 2))
    summary["min_distance_to_threats_m"] = [
        _finite_or_none(np.hypot(*(positions - c).transpose(2, 0, 1)).min()) for c in threats
    ]
    summary["min_distance_to_emitters_m"] = [
        _finite_or_none(np.hypot(*(positions[:, team_of_uav == i, :] - e).transpose(2, 0, 1)).min())
        if np.any(team_of_uav == i)
        else None
        for i, e in enumerate(emitters)
    ]
    closest, pair = _min_pair_distance(positions)
    summary["min_distance_between_uavs_m"] = _finite_or_none(closest)
    summary["closest_uav_pair"] = None if pair is None else [u + 1 for u in pair]  # UAV numbers, from 1
    planning = np.asarray(result.planning_time, dtype=float)
    summary["median_planning_time_s"] = _finite_or_none(np.median(planning)) if planning.size else None
    summary["fallback_steps"] = int(np.count_nonzero(result.fallback))
    summary["keep_out_steps"] = int(np.count_nonzero(np.any(result.keep_out_active, axis=-1))) if result.keep_out_active.size else 0
    summary["estimator_failures"] = int(np.count_nonzero(~np.asarray(result.estimator_success, dtype=bool)))
    wall = result.metadata.get("wall_time") if isinstance(result.metadata, dict) else None
    summary["wall_time_s"] = _finite_or_none(wall) if isinstance(wall, (int, float)) else None
    return summary


# --------------------------------------------------------------------------------------------
# arrays


def _arrays_of(result) -> dict[str, np.ndarray]:
    arrays = {}
    for name in type(result).array_fields():
        arr = np.asarray(getattr(result, name))
        if arr.dtype.kind == "O":
            # Object arrays would need pickle; strings are what they hold in practice.
            if not all(isinstance(v, str) for v in arr.ravel()):
                raise TypeError(f"result field {name!r} is an object array that is not all strings; cannot save it")
            arr = arr.astype(str)
        elif arr.dtype.kind not in "biufcUS":
            raise TypeError(f"result field {name!r} has dtype {arr.dtype}, which cannot be saved without pickle")
        if arr.dtype.kind in "fc":
            _check_finite(name, arr, allow_inf=name in getattr(type(result), "UNBOUNDED_FIELDS", ()))
        arrays[name] = arr
    return arrays


def _check_finite(name: str, arr: np.ndarray, *, allow_inf: bool) -> None:
    """Refuse NaN anywhere, and infinities except ``+inf`` in the fields that mean "no information" by it."""
    bad = np.isnan(arr) | (np.isinf(arr) & ((arr < 0) | (not allow_inf)))
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        allowed = "NaN or -inf" if allow_inf else "NaN or infinite values"
        raise ValueError(
            f"result field {name} holds {arr[index]} at index {index} ({int(bad.sum())} such entries): a result with "
            f"{allowed} in {name} is not saved; the run went wrong (a scenario the loader should have refused?)"
        )


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def _read_npz(path: Path, names) -> dict[str, np.ndarray]:
    """Every array of a ``.npz`` result; a damaged or foreign file is a :class:`ResultFileError`."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(_ZIP_MAGIC))
    except OSError as exc:
        raise ResultFileError(path, f"cannot read it: {exc.strerror or exc}") from None
    if not head:
        raise ResultFileError(path, "empty file (0 bytes), not a saved result: the run that wrote it did not finish")
    if head != _ZIP_MAGIC:
        raise ResultFileError(path, "not a .npz archive (it does not start like one): damaged, or not a uavplan result")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}  # reading decompresses: damage shows here
    except ValueError as exc:
        if "pickle" in str(exc):
            raise ResultFileError(path, "holds pickled (object) arrays, which uavplan never writes: not a uavplan result") from None
        raise ResultFileError(path, f"damaged: {_brief(exc)}") from None
    except Exception as exc:  # noqa: BLE001 - zipfile.BadZipFile, EOFError, zlib.error, struct.error, OSError ...
        raise ResultFileError(path, f"damaged or truncated ({type(exc).__name__}: {_brief(exc)})") from None
    missing = [name for name in names if name not in arrays and name not in _LATER_ARRAYS]
    if missing:
        shown = ", ".join(missing[:4]) + (f" and {len(missing) - 4} more" if len(missing) > 4 else "")
        raise ResultFileError(path, f"missing array(s) {shown}; not a complete uavplan result")
    return arrays


def _read_json(path: Path) -> dict:
    """The JSON document of ``result.json``; a damaged file is a :class:`ResultFileError`."""
    try:
        text = path.read_bytes().decode("utf-8")
        return json.loads(text)
    except UnicodeDecodeError:
        raise ResultFileError(path, "not UTF-8 text: damaged, or not a uavplan result") from None
    except json.JSONDecodeError as exc:
        raise ResultFileError(path, f"invalid JSON ({'empty file' if not text.strip() else _brief(exc)}): damaged or truncated") from None
    except RecursionError:
        raise ResultFileError(path, "nested too deeply to read: not a uavplan result") from None
    except OSError as exc:
        raise ResultFileError(path, f"cannot read it: {exc.strerror or exc}") from None


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _check_arrays(result_class, arrays: dict, document: dict, scenario, npz_source: str, json_source: str) -> None:
    """The arrays against the scenario (UAVs, teams), against each other (steps) and against the document."""
    expected_shapes = getattr(result_class, "expected_shapes", None)
    positions, estimates = arrays["positions"], arrays["estimates"]
    if positions.ndim != 3 or positions.shape[0] < 1 or positions.shape[2] != 2:
        raise ResultFileError(npz_source, f"positions has shape {positions.shape}, expected (steps + 1, UAVs, 2)")
    if estimates.ndim != 3 or estimates.shape[2] != 2:
        raise ResultFileError(npz_source, f"estimates has shape {estimates.shape}, expected (steps + 1, teams, 2)")
    steps = positions.shape[0] - 1
    if scenario is not None:
        n_uavs, n_teams, against = scenario.n_uavs, scenario.n_teams, f"the scenario ({json_source})"
        if positions.shape[1] != n_uavs:
            raise ResultFileError(
                npz_source,
                f"holds {_count(positions.shape[1], 'UAV')} (positions has shape {positions.shape}) but {against} has "
                f"{_count(n_uavs, 'UAV')}: "
                f"the files come from different runs",
            )
        if estimates.shape[1] != n_teams:
            raise ResultFileError(
                npz_source,
                f"holds {_count(estimates.shape[1], 'team')} (estimates has shape {estimates.shape}) but {against} has "
                f"{_count(n_teams, 'team')}",
            )
    else:
        n_uavs, n_teams, against = positions.shape[1], estimates.shape[1], "its positions and estimates"
    if expected_shapes is not None:
        for name, (shape, kind) in expected_shapes(steps, n_uavs, n_teams).items():
            arr = arrays[name]
            if arr.shape != shape:
                raise ResultFileError(
                    npz_source,
                    f"{name} has shape {arr.shape}, expected {shape}: {against} has {n_uavs} UAVs in {n_teams} teams "
                    f"and positions {steps} steps",
                )
            if arr.dtype.kind != kind and not (kind == "i" and arr.dtype.kind == "u"):
                names = {"f": "float", "b": "bool", "i": "integer", "U": "text"}
                raise ResultFileError(npz_source, f"{name} has dtype {arr.dtype}, expected {names[kind]}")
    if scenario is not None:
        if not np.array_equal(arrays["team_of_uav"], scenario.team_of_uav):
            raise ResultFileError(
                npz_source, f"team_of_uav {arrays['team_of_uav'].tolist()} does not match the scenario's teams {scenario.team_of_uav.tolist()}"
            )
        if not np.array_equal(arrays["emitters"], scenario.emitters):
            raise ResultFileError(npz_source, f"the emitters {arrays['emitters'].tolist()} do not match the scenario's {scenario.emitters.tolist()}")
    described = document.get("arrays")
    if isinstance(described, dict):
        for name in result_class.array_fields():
            spec = described.get(name)
            arr = arrays[name]
            if isinstance(spec, dict) and (list(arr.shape) != spec.get("shape") or arr.dtype.str != spec.get("dtype")):
                raise ResultFileError(
                    npz_source,
                    f"{name} has shape {arr.shape} and dtype {arr.dtype.str}, but {json_source} describes shape "
                    f"{tuple(spec.get('shape') or ())} and dtype {spec.get('dtype')}: the two files come from different runs",
                )
    metadata = document.get("metadata")
    meta_steps = metadata.get("steps") if isinstance(metadata, dict) else None
    if isinstance(meta_steps, int) and not isinstance(meta_steps, bool) and meta_steps != steps:
        raise ResultFileError(json_source, f"metadata says steps = {meta_steps} but the arrays hold {steps} steps")


def _document(result, *, with_scenario: bool = True) -> dict[str, Any]:
    metadata = dict(result.metadata) if isinstance(result.metadata, dict) else {}
    seed = metadata.get("seed")
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "scenario": scenario_to_dict(result.scenario) if (with_scenario and result.scenario is not None) else None,
        "metadata": to_json_value(metadata),
        "seed": to_json_value(seed),
        "versions": versions(),
        "summary": result_summary(result),
        "arrays": {
            name: {"dtype": arr.dtype.str, "shape": list(arr.shape)} for name, arr in _arrays_of(result).items()
        },
    }


def _check_document(document, source: str) -> None:
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise ResultFileError(source, f"not a uavplan result (expected \"format\": {FORMAT!r})")
    version = document.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise ResultFileError(
            source,
            f"result format_version {version!r} is not supported by this uavplan (reads versions <= {FORMAT_VERSION})",
        )
    if not isinstance(document.get("metadata", {}), (dict, type(None))):
        raise ResultFileError(source, f"\"metadata\" must be a JSON object, got {type(document['metadata']).__name__}")


def _build_result(result_class, arrays: dict[str, np.ndarray], document: dict, source: str, scenario=None, npz_source=None):
    if scenario is None and document.get("scenario") is not None:
        scenario = scenario_from_dict(document["scenario"], source=f"{source} (scenario)")
    arrays = {**{name: make(arrays) for name, make in _LATER_ARRAYS.items() if name not in arrays}, **arrays}
    _check_arrays(result_class, arrays, document, scenario, npz_source or source, source)
    fields = {name: arrays[name] for name in result_class.array_fields()}
    try:
        metadata = from_json_value(document.get("metadata") or {})
    except (RecursionError, TypeError, ValueError) as exc:
        raise ResultFileError(source, f"unreadable metadata ({type(exc).__name__}: {_brief(exc)})") from None
    return result_class(**fields, metadata=metadata, scenario=scenario)


# --------------------------------------------------------------------------------------------
# public functions


def write_result(result, out_dir: str | os.PathLike) -> Path:
    """Write ``result.npz`` and ``result.json`` into ``out_dir`` (created if needed).

    Parameters
    ----------
    result : SimulationResult
    out_dir : str or path-like

    Returns
    -------
    pathlib.Path
        ``out_dir``.
    """
    if not isinstance(out_dir, (str, os.PathLike)):
        raise TypeError(f"out_dir must be a directory path (str or path-like), got {type(out_dir).__name__}")
    out = check_output_directory(Path(out_dir), (RESULT_ARRAYS, RESULT_JSON))
    arrays = _arrays_of(result)
    out.mkdir(parents=True, exist_ok=True)
    clean_directory(out)
    document = _document(result)
    # Arrays first: a result.json always describes a complete result.npz next to it.
    atomic_write_bytes(out / RESULT_ARRAYS, _npz_bytes(arrays))
    atomic_write_text(out / RESULT_JSON, _json_text(document))
    log.info("saved result to %s", out)
    return out


def read_result(out_dir: str | os.PathLike, result_class):
    """Read a result written by :func:`write_result` (or ``uavplan run``) as a ``result_class``.

    Returns
    -------
    SimulationResult
        Arrays, dtypes, metadata and scenario as they were saved.

    Raises
    ------
    FileNotFoundError
        ``out_dir`` does not hold ``result.npz`` and ``result.json``.
    ValueError
        The files are not a uavplan result, or an incomplete one.
    """
    out = Path(out_dir)
    json_path, npz_path = out / RESULT_JSON, out / RESULT_ARRAYS
    for path in (json_path, npz_path):
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: {out} is not a saved uavplan result directory")
    document = _read_json(json_path)
    _check_document(document, str(json_path))
    arrays = _read_npz(npz_path, result_class.array_fields())
    return _build_result(result_class, arrays, document, str(json_path), npz_source=str(npz_path))


def write_result_file(result, path: str | os.PathLike, *, with_scenario: bool = False, extra: dict | None = None) -> Path:
    """Write ``result`` as one ``.npz`` holding its arrays and its JSON document.

    The document (as in ``result.json``, plus ``extra``) is stored as a unicode scalar under
    ``"__json__"``; the scenario is left out unless ``with_scenario`` (a Monte Carlo campaign
    keeps it once, in ``campaign.json``).
    """
    path = Path(path)
    arrays = _arrays_of(result)
    document = _document(result, with_scenario=with_scenario)
    if extra:
        document["extra"] = to_json_value(extra)
    arrays[_JSON_KEY] = np.array(json.dumps(document, allow_nan=False))
    atomic_write_bytes(path, _npz_bytes(arrays))
    return path


def read_result_file(path: str | os.PathLike, result_class, scenario=None):
    """Read a file written by :func:`write_result_file` as a ``result_class``.

    Returns
    -------
    (SimulationResult, dict)
        The result (with ``scenario`` attached if given, else the stored one, if any) and the
        ``extra`` mapping stored with it.
    """
    path = Path(path)
    arrays = _read_npz(path, result_class.array_fields() + (_JSON_KEY,))
    try:
        document = json.loads(str(arrays.pop(_JSON_KEY)))
    except (json.JSONDecodeError, RecursionError) as exc:
        raise ResultFileError(path, f"its JSON document is damaged ({type(exc).__name__}: {_brief(exc)})") from None
    _check_document(document, str(path))
    result = _build_result(result_class, arrays, document, str(path), scenario=scenario)
    return result, from_json_value(document.get("extra") or {})
