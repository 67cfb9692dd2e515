"""Monte Carlo campaigns: many seeded closed-loop runs, on local processes or a Dask cluster.

Run ``i`` of a campaign with seed ``s`` always uses child ``i`` of
``numpy.random.SeedSequence(s)`` (what ``SeedSequence(s).spawn(runs)[i]`` gives, whatever
``runs`` is), so a run's numbers do not depend on the number of workers, on the backend, on
the order runs finish in or on which runs shared a worker process.

Execution goes through one code path: any :class:`concurrent.futures.Executor`. By default a
local :class:`~concurrent.futures.ProcessPoolExecutor`; ``dask.distributed.Client(address)
.get_executor()`` runs the same tasks on a cluster (``uavplan montecarlo --scheduler``). A
task carries only the scenario as TOML text, the run index, the seed's entropy and spawn key,
the mode and the step count; each worker process builds the planner (its CasADi functions and
IPOPT solvers) once per scenario and keeps it in a module-level cache, so nothing compiled is
ever pickled.

With ``out_dir``, every finished run is written at once, atomically, to
``out_dir/runs/run_00042.npz``; running the same campaign into the same directory again skips
the runs already there (resume), after checking in ``out_dir/campaign.json`` that the
campaign is the same one. At the end ``runs.csv`` (one row per run), ``summary.json`` (time
series statistics per team) and ``montecarlo.png`` (median and 5-95 % bands over time) are
written, atomically too.

The local pool starts its workers with the ``spawn`` method (no fork of a process that holds
CasADi and BLAS threads), so a script calling :func:`montecarlo` with several workers needs
the usual ``if __name__ == "__main__":`` guard. Runs inside one process execute one at a
time even under a threaded executor: the compiled CasADi functions are shared within a
process and are not evaluated concurrently (results would change); parallelism comes from
processes (Dask: ``threads_per_worker=1`` and several worker processes).

Examples
--------
>>> from planner import load_scenario
>>> from planner.montecarlo import montecarlo
>>> summary = montecarlo(load_scenario("examples/scenarios/fig1a_sc_sc.toml"), runs=4, steps=50)  # doctest: +SKIP
>>> summary.table[0]["team0_final_rmse_m"]  # doctest: +SKIP
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import hashlib
import io
import json
import logging
import math
import multiprocessing
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ._atomic import atomic_path, atomic_write_text, remove_stale_temporaries
from .results_io import load_result_file, save_result_file, to_json_value, versions
from .scenario import Scenario, dump_scenario_toml, load_scenario, scenario_from_dict, scenario_to_dict
from .simulation import MODES, SimulationResult, simulate

__all__ = [
    "MonteCarloSummary",
    "SeriesStats",
    "CampaignMismatchError",
    "montecarlo",
    "run_seed",
    "plot_montecarlo",
    "DEFAULT_TARGET_AREA",
]

log = logging.getLogger(__name__)

DEFAULT_TARGET_AREA = 10.0
"""m^2: the ``A_1sigma`` level whose first crossing ``runs.csv`` reports (``time_to_target``)."""

CAMPAIGN_FORMAT = "uavplan-montecarlo"
CAMPAIGN_VERSION = 1
RUNS_DIR = "runs"
_RUN_FILE = re.compile(r"^run_(\d{5,})\.npz$")


class CampaignMismatchError(ValueError):
    """``out_dir`` holds a different campaign than the one asked for (resume refused)."""


# --------------------------------------------------------------------------------------------
# seeds


def _seed_sequence(seed) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if seed is None or (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0):
        return np.random.SeedSequence(None if seed is None else int(seed))
    raise TypeError(f"seed must be a whole number >= 0, None or a numpy.random.SeedSequence, got {seed!r}")


def run_seed(entropy, spawn_key: tuple, run: int) -> np.random.SeedSequence:
    """Child ``run`` of ``SeedSequence(entropy, spawn_key=spawn_key)``, built directly.

    Equal to ``SeedSequence(entropy, spawn_key=spawn_key).spawn(n)[run]`` for any ``n > run``.
    """
    return np.random.SeedSequence(entropy, spawn_key=tuple(spawn_key) + (int(run),))


# --------------------------------------------------------------------------------------------
# the worker side: one task = one run


# One run at a time per process. The compiled CasADi functions and solvers are shared
# (module-level caches), and evaluating them from several threads at once changes results
# (seen with a ThreadPoolExecutor): a threaded executor, or a Dask worker with several
# threads, runs its tasks one after the other, so its numbers stay those of a serial run.
# Use processes for parallelism.
_RUN_LOCK = threading.Lock()
_PLANNERS: dict[tuple, tuple[Scenario, object]] = {}
_CACHE_SIZE = 4


def _planner_for(scenario_toml: str, mode: str, horizon: int, gradient: str):
    """The scenario and planner for a task, built once per worker process (call under the lock)."""
    key = (hashlib.sha256(scenario_toml.encode()).hexdigest(), mode, horizon, gradient)
    cached = _PLANNERS.get(key)
    if cached is None:
        scenario = scenario_from_dict(_toml_loads(scenario_toml), source="<campaign scenario>")
        if mode == "myopic":
            from .myopic import MyopicPlanner

            planner = MyopicPlanner(scenario, gradient=gradient)
        else:
            from .horizon import RecedingHorizonPlanner

            planner = RecedingHorizonPlanner(scenario, horizon=horizon, gradient=gradient)
        while len(_PLANNERS) >= _CACHE_SIZE:
            _PLANNERS.pop(next(iter(_PLANNERS)))
        cached = _PLANNERS[key] = (scenario, planner)
        log.debug("built a %s planner in process %d", mode, os.getpid())
    return cached


def _toml_loads(text: str) -> dict:
    import tomllib

    return tomllib.loads(text)


@dataclass(frozen=True)
class _Task:
    """What is shipped to a worker for one run: plain data only."""

    scenario_toml: str
    run: int
    entropy: int
    spawn_key: tuple
    mode: str
    steps: int
    horizon: int
    gradient: str


def _run_task(task: _Task) -> SimulationResult:
    """Run one seeded simulation (module level: pickled by reference)."""
    seed = run_seed(task.entropy, task.spawn_key, task.run)
    with _RUN_LOCK:
        scenario, planner = _planner_for(task.scenario_toml, task.mode, task.horizon, task.gradient)
        if hasattr(planner, "reset"):
            planner.reset()  # a run must not warm-start from the previous run in this process
        result = simulate(
            scenario,
            steps=task.steps,
            mode=task.mode,
            seed=seed,
            gradient=task.gradient,
            horizon=task.horizon,
            planner=planner,
        )
    metadata = dict(result.metadata)
    metadata.update(
        run=task.run,
        seed_entropy=task.entropy,
        seed_spawn_key=list(seed.spawn_key),
        worker=f"{os.uname().nodename if hasattr(os, 'uname') else 'local'}:{os.getpid()}",
    )
    # The scenario travels back only as the parent's copy: drop it from the reply.
    return replace(result, metadata=metadata, scenario=None)


# --------------------------------------------------------------------------------------------
# summary


@dataclass(frozen=True, eq=False)
class SeriesStats:
    """Statistics over runs of a per-team time series; every array is ``(steps+1, N)``."""

    mean: np.ndarray
    median: np.ndarray
    p5: np.ndarray
    p95: np.ndarray

    def to_dict(self) -> dict[str, list]:
        return {name: _json_series(getattr(self, name)) for name in ("mean", "median", "p5", "p95")}


@dataclass(frozen=True, eq=False)
class MonteCarloSummary:
    """What a campaign produced.

    Attributes
    ----------
    table : tuple of dict
        One row per run, ordered by run index (the rows of ``runs.csv``): ``run``,
        ``seed_entropy``, ``seed_spawn_key``, then per team ``t`` ``team{t}_final_rmse_m``,
        ``team{t}_final_area_1sigma_m2``, ``team{t}_time_to_target_s`` (first time
        ``A_1sigma <= target_area``; ``nan`` if never), and ``fallback_steps``,
        ``estimator_failures``, ``wall_time_s``.
    time : (steps+1,) ndarray, s
    rmse, area_1sigma : SeriesStats
        Mean, median, 5th and 95th percentile over runs of each run's estimation error
        (``SimulationResult.rmse``, m) and of ``A_1sigma`` (m^2), per team and time.
    rmse_ensemble : (steps+1, N) ndarray, m
        ``sqrt`` of the mean over runs of the squared error: the Monte Carlo RMSE.
    run_rmse, run_area_1sigma : (R, steps+1, N) ndarray
        The per-run series the statistics come from.
    runs : tuple of SimulationResult
        The runs themselves (empty with ``keep_runs=False``).
    """

    scenario: Scenario
    mode: str
    steps: int
    seed: int | None
    seed_entropy: int
    seed_spawn_key: tuple
    horizon: int | None
    gradient: str
    target_area: float
    time: np.ndarray
    table: tuple
    rmse: SeriesStats
    area_1sigma: SeriesStats
    rmse_ensemble: np.ndarray
    run_rmse: np.ndarray
    run_area_1sigma: np.ndarray
    runs: tuple = ()
    resumed: int = 0
    wall_time: float = 0.0
    backend: str = ""
    out_dir: str | None = None
    team_names: tuple = field(default=())

    @property
    def n_runs(self) -> int:
        return len(self.table)

    @property
    def n_teams(self) -> int:
        return int(self.run_rmse.shape[2])

    def to_dict(self) -> dict[str, Any]:
        """The content of ``summary.json`` (standard JSON: non-finite numbers as ``null``)."""
        final = {}
        for t in range(self.n_teams):
            rows_rmse = np.array([row[f"team{t}_final_rmse_m"] for row in self.table], dtype=float)
            rows_area = np.array([row[f"team{t}_final_area_1sigma_m2"] for row in self.table], dtype=float)
            rows_time = np.array([row[f"team{t}_time_to_target_s"] for row in self.table], dtype=float)
            final[f"team{t}"] = {
                "name": self.team_names[t] if t < len(self.team_names) else "",
                "final_rmse_m": _stats_dict(rows_rmse),
                "final_area_1sigma_m2": _stats_dict(rows_area),
                "time_to_target_s": _stats_dict(rows_time[np.isfinite(rows_time)]),
                "runs_reaching_target": int(np.count_nonzero(np.isfinite(rows_time))),
            }
        return {
            "format": "uavplan-montecarlo-summary",
            "format_version": CAMPAIGN_VERSION,
            "runs": self.n_runs,
            "mode": self.mode,
            "steps": self.steps,
            "seed": self.seed,
            "seed_entropy": self.seed_entropy,
            "seed_spawn_key": list(self.seed_spawn_key),
            "horizon": self.horizon,
            "gradient": self.gradient,
            "target_area_m2": self.target_area,
            "resumed_runs": self.resumed,
            "wall_time_s": self.wall_time,
            "backend": self.backend,
            "versions": versions(),
            "final": final,
            "time_s": _json_series(self.time),
            "series": {
                "layout": "[time index][team]",
                "rmse_m": self.rmse.to_dict(),
                "area_1sigma_m2": self.area_1sigma.to_dict(),
                "rmse_ensemble_m": _json_series(self.rmse_ensemble),
            },
        }

    def table_csv(self) -> str:
        """``runs.csv`` as text."""
        buffer = io.StringIO()
        if not self.table:
            return ""
        writer = csv.DictWriter(buffer, fieldnames=list(self.table[0]), lineterminator="\n")
        writer.writeheader()
        for row in self.table:
            writer.writerow({k: (" ".join(map(str, v)) if isinstance(v, (list, tuple)) else _csv_value(v)) for k, v in row.items()})
        return buffer.getvalue()


def _csv_value(value):
    if isinstance(value, float):
        return repr(value)  # shortest round-tripping text
    return value


def _json_series(arr) -> list:
    """An array as nested lists of floats, non-finite entries as ``None`` (standard JSON)."""
    arr = np.asarray(arr, dtype=float)
    out = arr.astype(object)
    out[~np.isfinite(arr)] = None
    return out.tolist()


def _stats_dict(values: np.ndarray) -> dict[str, float | None]:
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {"mean": None, "median": None, "p5": None, "p95": None}
    stats = _series_stats(values[:, None, None])
    return {name: (float(getattr(stats, name)[0, 0]) if math.isfinite(getattr(stats, name)[0, 0]) else None) for name in ("mean", "median", "p5", "p95")}


def _quantile(data: np.ndarray, q: float) -> np.ndarray:
    """Linear-interpolation quantile over axis 0 that keeps ``inf`` where both neighbours are."""
    x = np.sort(data, axis=0)
    n = x.shape[0]
    pos = q * (n - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    a, b = x[lo], x[hi]
    with np.errstate(invalid="ignore"):
        out = a + (b - a) * (pos - lo)
    return np.where(a == b, a, out)


def _series_stats(data: np.ndarray) -> SeriesStats:
    """Statistics over axis 0 (runs) of ``(R, T, N)`` data."""
    with np.errstate(invalid="ignore"):
        mean = np.mean(data, axis=0)
    return SeriesStats(mean=mean, median=_quantile(data, 0.5), p5=_quantile(data, 0.05), p95=_quantile(data, 0.95))


def _row(result: SimulationResult, run: int, dt: float, target_area: float) -> dict[str, Any]:
    md = result.metadata
    row: dict[str, Any] = {
        "run": run,
        "seed_entropy": md.get("seed_entropy"),
        "seed_spawn_key": list(md.get("seed_spawn_key", [])),
    }
    rmse, area = result.rmse[-1], result.area_1sigma[-1]
    for t in range(rmse.shape[0]):
        below = np.flatnonzero(result.area_1sigma[:, t] <= target_area)
        row[f"team{t}_final_rmse_m"] = float(rmse[t])
        row[f"team{t}_final_area_1sigma_m2"] = float(area[t])
        row[f"team{t}_time_to_target_s"] = float(below[0] * dt) if below.size else math.nan
    row["fallback_steps"] = int(np.count_nonzero(result.fallback))
    row["estimator_failures"] = int(np.count_nonzero(~result.estimator_success))
    row["wall_time_s"] = float(md.get("wall_time", math.nan))
    return row


# --------------------------------------------------------------------------------------------
# the campaign directory


def _campaign_identity(scenario_toml: str, mode, steps, seq: np.random.SeedSequence, horizon, gradient) -> dict:
    return {
        "scenario_sha256": hashlib.sha256(scenario_toml.encode()).hexdigest(),
        "mode": mode,
        "steps": steps,
        "seed_entropy": int(seq.entropy) if not isinstance(seq.entropy, (list, tuple)) else list(seq.entropy),
        "seed_spawn_key": list(seq.spawn_key),
        "horizon": horizon if mode == "horizon" else None,
        "gradient": gradient,
    }


def _identity_id(identity: dict) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]


def _prepare_directory(out: Path, identity: dict, scenario: Scenario, seed, runs: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / RUNS_DIR).mkdir(exist_ok=True)
    path = out / "campaign.json"
    if path.exists():
        try:
            stored = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise CampaignMismatchError(f"{path}: cannot read the campaign description ({exc}); use another directory") from exc
        if stored.get("format") != CAMPAIGN_FORMAT:
            raise CampaignMismatchError(f"{path} is not a uavplan Monte Carlo campaign; use another directory")
        old = stored.get("identity", {})
        differ = [key for key in identity if old.get(key) != identity[key]]
        if differ:
            details = "; ".join(f"{k}: this campaign has {_show(identity[k])}, {out} holds {_show(old.get(k))}" for k in differ)
            raise CampaignMismatchError(
                f"{out} holds a different Monte Carlo campaign ({details}); resume only with the same scenario, "
                f"mode, steps, seed, horizon and gradient, or choose another output directory"
            )
    else:
        if any((out / RUNS_DIR).iterdir()):
            raise CampaignMismatchError(
                f"{out / RUNS_DIR} holds files but {path} is missing: not a campaign this version can resume; "
                f"choose another output directory"
            )
    document = {
        "format": CAMPAIGN_FORMAT,
        "format_version": CAMPAIGN_VERSION,
        "identity": identity,
        "campaign_id": _identity_id(identity),
        "seed": to_json_value(seed),
        "runs_requested": runs,
        "scenario": scenario_to_dict(scenario),
        "versions": versions(),
    }
    atomic_write_text(path, json.dumps(document, indent=2, allow_nan=False) + "\n")


def _show(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _run_path(out: Path, run: int) -> Path:
    return out / RUNS_DIR / f"run_{run:05d}.npz"


def _load_finished(out: Path, runs: int, campaign_id: str, scenario: Scenario) -> dict[int, SimulationResult]:
    """Runs already on disk from this campaign (unreadable or foreign files are recomputed)."""
    removed = remove_stale_temporaries(out / RUNS_DIR)
    if removed:
        log.info("removed %d temporary file(s) an interrupted campaign left in %s", len(removed), out / RUNS_DIR)
    done: dict[int, SimulationResult] = {}
    for entry in sorted((out / RUNS_DIR).iterdir()):
        match = _RUN_FILE.match(entry.name)
        if not match:
            continue
        run = int(match.group(1))
        if run >= runs:
            continue
        try:
            result, extra = load_result_file(entry, scenario=scenario)
        except Exception as exc:  # a damaged file is recomputed, not fatal
            log.warning("cannot read %s (%s); running it again", entry, exc)
            continue
        if extra.get("campaign_id") != campaign_id or result.metadata.get("run") != run:
            raise CampaignMismatchError(f"{entry} belongs to another campaign; choose another output directory")
        done[run] = result
    return done


# --------------------------------------------------------------------------------------------
# the campaign


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def montecarlo(
    scenario,
    runs: int = 16,
    mode: str = "myopic",
    steps: int = 500,
    seed=0,
    executor: cf.Executor | None = None,
    *,
    out_dir: str | os.PathLike | None = None,
    horizon: int = 20,
    gradient: str = "exact",
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    target_area: float = DEFAULT_TARGET_AREA,
    keep_runs: bool = True,
    figure: bool = True,
) -> MonteCarloSummary:
    """Run ``runs`` seeded closed-loop simulations and summarise them.

    Parameters
    ----------
    scenario : Scenario or path to a scenario file
    runs : int
        Number of runs R; run ``i`` uses child ``i`` of ``SeedSequence(seed)``.
    mode : {"myopic", "horizon"}
    steps : int
        Planning steps per run.
    seed : int >= 0, numpy.random.SeedSequence or None
        Campaign seed (``None``: fresh entropy, recorded in the summary).
    executor : concurrent.futures.Executor, optional
        Where the runs execute (e.g. ``dask.distributed.Client(address).get_executor()``);
        it is not shut down. ``None``: a local process pool of ``workers`` processes, or
        in this process when ``workers == 1``.
    out_dir : path, optional
        Campaign directory: runs are saved as they finish and a rerun resumes
        (see the module docstring); ``runs.csv``, ``summary.json`` and ``montecarlo.png``
        are written at the end.
    horizon : int
        Horizon length of the horizon mode.
    gradient : {"exact", "finite-difference"}
    workers : int, optional
        Local processes when ``executor`` is None (default: the CPUs this process may use).
    progress : callable, optional
        ``progress(done, total)`` after each finished run (also once at the start).
    target_area : float, m^2
        ``A_1sigma`` level of the ``time_to_target`` columns.
    keep_runs : bool
        Keep every :class:`SimulationResult` in :attr:`MonteCarloSummary.runs`.
    figure : bool
        Write ``montecarlo.png`` into ``out_dir``.

    Returns
    -------
    MonteCarloSummary

    Raises
    ------
    CampaignMismatchError
        ``out_dir`` holds another campaign.
    """
    t_start = time.perf_counter()
    if isinstance(scenario, (str, os.PathLike)):
        scenario = load_scenario(scenario)
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario or a path to a scenario file, got {type(scenario).__name__}")
    for name, value, low in (("runs", runs, 1), ("steps", steps, 0), ("horizon", horizon, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be a whole number >= {low}, got {value!r}")
    runs, steps, horizon = int(runs), int(steps), int(horizon)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1):
        raise ValueError(f"workers must be a whole number >= 1, got {workers!r}")
    if not (isinstance(target_area, (int, float)) and math.isfinite(target_area) and target_area > 0):
        raise ValueError(f"target_area must be a finite number > 0 (m^2), got {target_area!r}")
    from .myopic import GRADIENTS

    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
    seq = _seed_sequence(seed)
    if isinstance(seq.entropy, (list, tuple)) or seq.entropy is None:
        raise ValueError("seed: a SeedSequence with a list of entropy words is not supported; give an int")
    scenario_toml = dump_scenario_toml(scenario)
    identity = _campaign_identity(scenario_toml, mode, steps, seq, horizon, gradient)
    campaign_id = _identity_id(identity)
    out = Path(out_dir) if out_dir is not None else None

    results: dict[int, SimulationResult] = {}
    if out is not None:
        _prepare_directory(out, identity, scenario, seed if not isinstance(seed, np.random.SeedSequence) else None, runs)
        results = _load_finished(out, runs, campaign_id, scenario)
        if not keep_runs:
            results = {run: _light(result) for run, result in results.items()}
        if results:
            log.info("resuming %s: %d of %d runs already done", out, len(results), runs)
    resumed = len(results)
    pending = [i for i in range(runs) if i not in results]
    tasks = [
        _Task(scenario_toml, i, int(seq.entropy), tuple(seq.spawn_key), mode, steps, horizon, gradient) for i in pending
    ]

    def finished(result: SimulationResult) -> None:
        run = int(result.metadata["run"])
        result = replace(result, scenario=scenario)
        if out is not None:
            save_result_file(result, _run_path(out, run), extra={"campaign_id": campaign_id})
        results[run] = result if keep_runs else _light(result)
        if progress is not None:
            progress(len(results), runs)

    if progress is not None:
        progress(len(results), runs)
    n_workers = workers if workers is not None else _default_workers()
    if executor is not None:
        backend = type(executor).__name__
        _execute(executor, tasks, finished)
    elif n_workers == 1 or len(tasks) <= 1:
        backend = "serial"
        for task in tasks:
            finished(_run_task(task))
    else:
        n_workers = min(n_workers, len(tasks))
        backend = f"ProcessPoolExecutor({n_workers})"
        context = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=n_workers, mp_context=context) as pool:
            _execute(pool, tasks, finished)

    ordered = [results[i] for i in range(runs)]
    summary = _summarise(
        ordered, scenario, mode, steps, seed, seq, horizon, gradient, target_area, keep_runs, resumed,
        time.perf_counter() - t_start, backend, out,
    )
    if out is not None:
        atomic_write_text(out / "runs.csv", summary.table_csv())
        atomic_write_text(out / "summary.json", json.dumps(summary.to_dict(), indent=1, allow_nan=False) + "\n")
        if figure:
            _save_plot(summary, out / "montecarlo.png")
    return summary


def _light(result: SimulationResult):
    """What the summary needs of a run, without its trajectories (``keep_runs=False``)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        rmse=result.rmse,
        area_1sigma=result.area_1sigma,
        squared_error=result.squared_error,
        fallback=result.fallback,
        estimator_success=result.estimator_success,
        metadata=result.metadata,
    )


def _execute(executor: cf.Executor, tasks: list[_Task], finished: Callable) -> None:
    """Submit every task, hand each result to ``finished`` as it arrives (in this thread)."""
    futures = [executor.submit(_run_task, task) for task in tasks]
    try:
        for future in cf.as_completed(futures):
            finished(future.result())
    except BaseException:
        for future in futures:
            future.cancel()
        raise


def _summarise(ordered, scenario, mode, steps, seed, seq, horizon, gradient, target_area, keep_runs, resumed, wall, backend, out):
    run_rmse = np.stack([r.rmse for r in ordered])
    run_area = np.stack([r.area_1sigma for r in ordered])
    run_sq = np.stack([r.squared_error for r in ordered])
    table = tuple(_row(r, i, scenario.dt, target_area) for i, r in enumerate(ordered))
    return MonteCarloSummary(
        scenario=scenario,
        mode=mode,
        steps=steps,
        seed=int(seed) if isinstance(seed, (int, np.integer)) else None,
        seed_entropy=int(seq.entropy),
        seed_spawn_key=tuple(seq.spawn_key),
        horizon=horizon if mode == "horizon" else None,
        gradient=gradient,
        target_area=float(target_area),
        time=np.arange(steps + 1) * scenario.dt,
        table=table,
        rmse=_series_stats(run_rmse),
        area_1sigma=_series_stats(run_area),
        rmse_ensemble=np.sqrt(np.mean(run_sq, axis=0)),
        run_rmse=run_rmse,
        run_area_1sigma=run_area,
        runs=tuple(ordered) if keep_runs else (),
        resumed=resumed,
        wall_time=wall,
        backend=backend,
        out_dir=None if out is None else str(out),
        team_names=tuple(t.name for t in scenario.teams),
    )


# --------------------------------------------------------------------------------------------
# the figure


def plot_montecarlo(summary: MonteCarloSummary, axes=None):
    """Median and 5-95 % bands over time of the error and of ``A_1sigma``, per team, log y.

    Parameters
    ----------
    summary : MonteCarloSummary
    axes : sequence of two matplotlib Axes, optional

    Returns
    -------
    ndarray of Axes
        ``[error axes, area axes]``.
    """
    import matplotlib.pyplot as plt

    from .plotting import team_color

    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    axes = np.asarray(axes).ravel()
    t = summary.time
    for ax, stats, label, unit in (
        (axes[0], summary.rmse, "estimation error", "m"),
        (axes[1], summary.area_1sigma, r"$A_{1\sigma}$", r"m$^2$"),
    ):
        for team in range(summary.n_teams):
            color = team_color(team)
            name = _team_label(summary, team)
            low, high = _positive(stats.p5[:, team]), _positive(stats.p95[:, team])
            ax.fill_between(t, low, high, color=color, alpha=0.25, linewidth=0, label=f"{name}: 5-95 %")
            ax.plot(t, _positive(stats.median[:, team]), color=color, linewidth=1.6, label=f"{name}: median")
        if stats is summary.rmse:
            for team in range(summary.n_teams):
                ax.plot(t, _positive(summary.rmse_ensemble[:, team]), color=team_color(team),
                        linestyle="--", linewidth=0.9, label=f"{_team_label(summary, team)}: RMSE over runs")
        ax.set_yscale("log")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{label} ({unit})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
    axes[0].set_title(f"{summary.n_runs} runs, {summary.mode} planner: estimation error")
    axes[1].set_title(r"error-ellipse area $A_{1\sigma}$ (cumulative FIM at the truth)")
    return axes


def _team_label(summary: MonteCarloSummary, team: int) -> str:
    names = summary.team_names
    return names[team] if team < len(names) and names[team] else f"team {team}"


def _positive(values: np.ndarray) -> np.ndarray:
    # A log axis cannot show zeros or infinities: leave gaps there.
    values = np.asarray(values, dtype=float)
    return np.where(np.isfinite(values) & (values > 0), values, np.nan)


def _save_plot(summary: MonteCarloSummary, path: Path) -> None:
    import matplotlib.pyplot as plt

    from .plotting import save_figure

    axes = plot_montecarlo(summary)
    fig = axes[0].figure
    try:
        with atomic_path(path) as tmp:
            save_figure(fig, tmp, close=False)
    finally:
        plt.close(fig)
