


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
>>> from planner.studies.montecarlo import montecarlo
>>> summary = montecarlo(load_scenario("examples/scenarios/fig1a_sc_sc.toml"), runs=4, steps=50)  # doctest: +SKIP
>>> summary.table[0]["team0_final_rmse_m"]  # doctest: +SKIP
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import logging
import math
import multiprocessing
import os
import re
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .._atomic import atomic_write_text, check_output_directory, clean_directory
from ..closed_loop import MODES, simulate
from ..results import SimulationResult, load_result_file, save_result_file, to_json_value, versions
from ..scenario import Scenario, dump_scenario_toml, load_scenario, scenario_from_dict, scenario_to_dict
from ..steering import GRADIENTS, MyopicPlanner, RecedingHorizonPlanner
from .campaign_summary import CAMPAIGN_VERSION, MonteCarloSummary, SeriesStats, _light, _summarise
from .comparison import DEFAULT_TARGET_AREA  # one default for campaigns and comparisons: 1e-3 m^2

__all__ = [
    "MonteCarloSummary",
    "SeriesStats",
    "CampaignMismatchError",
    "montecarlo",
    "run_seed",
    "DEFAULT_TARGET_AREA",
]

log = logging.getLogger(__name__)




CAMPAIGN_FORMAT = "uavplan-montecarlo"
RUNS_DIR = "runs"
CAMPAIGN_FILES = ("campaign.json", "runs.csv", "summary.json", "montecarlo.png")
"""The files a campaign writes into its directory (besides ``runs/``)."""
_RUN_FILE = re.compile(r"^run_(\d{5,})\.npz$")


class CampaignMismatchError(ValueError):
    """``out_dir`` holds a different campaign than the one asked for (resume refused)."""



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



# One run at a time per process. The compiled CasADi functions and solvers are shared
# (module-level caches), and evaluating them from several threads at once changes results
# (seen with a ThreadPoolExecutor): a threaded executor, or a Dask worker with several
# threads, runs its tasks one after the other, so its numbers stay those of a serial run.
# Use processes for parallelism.
_RUN_LOCK = threading.Lock()
_PLANNERS: dict[tuple, tuple[Scenario, object]] = {}
_CACHE_SIZE = 4


def _planner_for(scenario_toml: str, mode: str, horizon: int, gradient: str, options: tuple = ()):
    """The scenario and planner for a task, built once per worker process (call under the lock)."""
    key = (hashlib.sha256(scenario_toml.encode()).hexdigest(), mode, horizon, gradient, options)
    cached = _PLANNERS.get(key)
    if cached is None:
        scenario = scenario_from_dict(_toml_loads(scenario_toml), source="<campaign scenario>")
        if mode == "myopic":
            planner = MyopicPlanner(scenario, gradient=gradient)
        else:
            planner = RecedingHorizonPlanner(scenario, horizon=horizon, gradient=gradient, **dict(options))
        while len(_PLANNERS) >= _CACHE_SIZE:
            _PLANNERS.pop(next(iter(_PLANNERS)))
        cached = _PLANNERS[key] = (scenario, planner)
        log.debug("built a %s planner in process %d", mode, os.getpid())
    return cached


def _horizon_options(scenario, horizon: int, gradient: str, options) -> tuple:
    """``options`` as sorted plain pairs, checked by building a planner here (errors before any run)."""
    if options is None:
        return ()
    if not isinstance(options, dict):
        raise TypeError(f"horizon_options must be a dict, got {type(options).__name__}")
    for key in ("horizon", "gradient"):
        if key in options:
            raise ValueError(f"horizon_options must not hold {key!r}: pass {key}= to montecarlo()")
    RecedingHorizonPlanner(scenario, horizon=horizon, gradient=gradient, **options)
    return tuple(sorted(options.items()))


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
    horizon_options: tuple = ()  # sorted (name, value) pairs of RecedingHorizonPlanner options


def _run_task(task: _Task) -> SimulationResult:
    """Run one seeded simulation (module level: pickled by reference)."""
    seed = run_seed(task.entropy, task.spawn_key, task.run)
    with _RUN_LOCK:
        scenario, planner = _planner_for(task.scenario_toml, task.mode, task.horizon, task.gradient, task.horizon_options)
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



def _campaign_identity(scenario_toml: str, mode, steps, seq: np.random.SeedSequence, horizon, gradient, options=()) -> dict:
    identity = {
        "scenario_sha256": hashlib.sha256(scenario_toml.encode()).hexdigest(),
        "mode": mode,
        "steps": steps,
        "seed_entropy": int(seq.entropy) if not isinstance(seq.entropy, (list, tuple)) else list(seq.entropy),
        "seed_spawn_key": list(seq.spawn_key),
        "horizon": horizon if mode == "horizon" else None,
        "gradient": gradient,
    }
    if options and mode == "horizon":  # only when given: campaigns begun before the options resume
        identity["horizon_options"] = dict(options)
    return _comparable(identity)


NOT_IDENTITY = ("jit",)
"""Horizon options that change the speed, never the numbers (compiled callbacks compute what the virtual machine does): not part of a campaign's identity."""


def _comparable(identity: dict) -> dict:
    """``identity`` without the options of :data:`NOT_IDENTITY`, and without ``horizon_options`` where none is left (a stored one: campaigns begun when they counted resume)."""
    options = identity.get("horizon_options")
    if not isinstance(options, dict):
        return identity
    kept = {k: v for k, v in options.items() if k not in NOT_IDENTITY}
    return {**{k: v for k, v in identity.items() if k != "horizon_options"}, **({"horizon_options": kept} if kept else {})}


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
        old = _comparable(stored.get("identity", {}))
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
    clean_directory(out)
    clean_directory(out / RUNS_DIR)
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



PARENT_POLL = 0.5
"""s: how often a pool worker checks that the process that started it is still there."""


def _end_with_parent(parent: int) -> None:
    """Pool initializer: the worker ends when ``parent`` (the campaign) dies, even by SIGKILL.

    A parent killed outright never tells its pool: its workers would finish their runs and
    wait for more forever, each holding its planners (tens of MB), and the resource tracker
    with them. On Linux the kernel kills the worker with its parent (``PR_SET_PDEATHSIG``);
    everywhere a daemon thread polls the parent's process id, which changes when the parent
    is gone, and ends the worker at once.
    """
    if parent <= 1:
        return
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            PR_SET_PDEATHSIG = 1
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the thread below does it
            pass

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(70)  # the parent is gone: nothing to return the runs to
            time.sleep(PARENT_POLL)

    if os.getppid() != parent:  # died before the kernel was told
        os._exit(70)
    threading.Thread(target=watch, name="uavplan-parent-watch", daemon=True).start()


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
    horizon_options: dict | None = None,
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
    horizon_options : dict, optional
        Further options of the horizon mode's :class:`~planner.steering.RecedingHorizonPlanner`
        (plain values: ``solver``, ``jit``, ``circle_horizon``, ...).
    gradient : {"exact", "finite-difference"}
    workers : int, optional
        Local processes when ``executor`` is None (default: the CPUs this process may use).
    progress : callable, optional
        ``progress(done, total)`` after each finished run (also once at the start).
    target_area : float, m^2
        ``A_1sigma`` level of the ``time_to_target`` columns (default
        :data:`~planner.studies.comparison.DEFAULT_TARGET_AREA`, 1e-3 m^2, as in the comparison).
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
    ValueError
        ``out_dir`` (or its ``runs/``) cannot be a writable directory: checked before any run.
    """
    t_start = time.perf_counter()
    scenario, runs, steps, horizon = _check_arguments(
        scenario, runs, mode, steps, horizon, gradient, workers, target_area, executor, progress
    )
    seq = _seed_sequence(seed)
    if isinstance(seq.entropy, (list, tuple)) or seq.entropy is None:
        raise ValueError("seed: a SeedSequence with a list of entropy words is not supported; give an int")
    scenario_toml = dump_scenario_toml(scenario)
    options = _horizon_options(scenario, horizon, gradient, horizon_options) if mode == "horizon" else ()
    identity = _campaign_identity(scenario_toml, mode, steps, seq, horizon, gradient, options)
    campaign_id = _identity_id(identity)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        check_output_directory(out, CAMPAIGN_FILES)  # before any run: a bad directory costs nothing
        check_output_directory(out / RUNS_DIR)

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
        _Task(scenario_toml, i, int(seq.entropy), tuple(seq.spawn_key), mode, steps, horizon, gradient, options) for i in pending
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
    backend = _dispatch(tasks, finished, executor, workers)
    ordered = [results[i] for i in range(runs)]
    summary = _summarise(
        ordered, scenario, mode, steps, seed, seq, horizon, gradient, target_area, keep_runs, resumed,
        time.perf_counter() - t_start, backend, out,
    )
    if out is not None:
        _write_outputs(summary, out, figure)
    return summary


def _check_arguments(scenario, runs, mode, steps, horizon, gradient, workers, target_area, executor=None, progress=None):
    """The campaign's arguments checked: ``(scenario, runs, steps, horizon)``."""
    if isinstance(scenario, (str, os.PathLike)):
        scenario = load_scenario(scenario)
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario or a path to a scenario file, got {type(scenario).__name__}")
    for name, value, low in (("runs", runs, 1), ("steps", steps, 0), ("horizon", horizon, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be a whole number >= {low}, got {value!r}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1):
        raise ValueError(f"workers must be a whole number >= 1, got {workers!r}")
    if not (isinstance(target_area, (int, float)) and math.isfinite(target_area) and target_area > 0):
        raise ValueError(f"target_area must be a finite number > 0 (m^2), got {target_area!r}")
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise TypeError(
            f"executor must be a concurrent.futures.Executor (anything with submit(), e.g. "
            f"dask.distributed.Client(address).get_executor()) or None, got {type(executor).__name__} {executor!r:.40}"
        )
    if progress is not None and not callable(progress):
        raise TypeError(f"progress must be callable as progress(done, total) or None, got {type(progress).__name__} {progress!r:.40}")
    return scenario, int(runs), int(steps), int(horizon)


def _dispatch(tasks: list, finished: Callable, executor, workers) -> str:
    """Run the tasks on ``executor``, a local process pool or in this process; the backend's name."""
    n_workers = workers if workers is not None else _default_workers()
    if executor is not None:
        _execute(executor, tasks, finished)
        return type(executor).__name__
    if n_workers == 1 or len(tasks) <= 1:
        for task in tasks:
            finished(_run_task(task))
        return "serial"
    n_workers = min(n_workers, len(tasks))
    context = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(
        max_workers=n_workers, mp_context=context, initializer=_end_with_parent, initargs=(os.getpid(),)
    ) as pool:
        _execute(pool, tasks, finished)
    return f"ProcessPoolExecutor({n_workers})"


def _write_outputs(summary: MonteCarloSummary, out: Path, figure: bool) -> None:
    """``runs.csv``, ``summary.json`` and (with ``figure``) ``montecarlo.png``, atomically."""
    atomic_write_text(out / "runs.csv", summary.table_csv())
    atomic_write_text(out / "summary.json", json.dumps(summary.to_dict(), indent=1, allow_nan=False) + "\n")
    if figure:
        from ..plotting import plot_montecarlo, save_figure  # matplotlib only when a figure is asked for

        save_figure(plot_montecarlo(summary)[0].figure, out / "montecarlo.png")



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

