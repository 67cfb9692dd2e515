"""What a Monte Carlo campaign yields: per-run rows, statistics of the time series over runs."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..results import SimulationResult, versions
from ..scenario import Scenario

CAMPAIGN_VERSION = 1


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
        ``seed_entropy``, ``seed_spawn_key``, then per team ``n = 1, 2, ...`` (one-based, as
        people number teams; team ``n`` is index ``n - 1`` of the arrays)
        ``team{n}_final_rmse_m``, ``team{n}_final_area_1sigma_m2``,
        ``team{n}_time_to_target_s`` (first time ``A_1sigma <= target_area``; ``nan`` if
        never), and ``fallback_steps``, ``estimator_failures``, ``wall_time_s``.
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
            key = _team_key(t)
            rows_rmse = np.array([row[f"{key}_final_rmse_m"] for row in self.table], dtype=float)
            rows_area = np.array([row[f"{key}_final_area_1sigma_m2"] for row in self.table], dtype=float)
            rows_time = np.array([row[f"{key}_time_to_target_s"] for row in self.table], dtype=float)
            final[key] = {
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
            "final": final,  # "team1", "team2", ...: one-based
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


def _team_key(index: int) -> str:
    """``"team1"`` for team index 0: the keys of ``runs.csv`` and ``summary.json`` are one-based."""
    return f"team{index + 1}"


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
        key = _team_key(t)
        row[f"{key}_final_rmse_m"] = float(rmse[t])
        row[f"{key}_final_area_1sigma_m2"] = float(area[t])
        row[f"{key}_time_to_target_s"] = float(below[0] * dt) if below.size else math.nan
    row["fallback_steps"] = int(np.count_nonzero(result.fallback))
    row["estimator_failures"] = int(np.count_nonzero(~result.estimator_success))
    row["wall_time_s"] = float(md.get("wall_time", math.nan))
    return row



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

