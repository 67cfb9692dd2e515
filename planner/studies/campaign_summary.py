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
class BoundRatio:
    """The Monte Carlo MSE over the mean CRLB trace, with its confidence band; arrays ``(steps+1, N)``.

    ``ratio = mean_i ||e_i||^2 / mean_i tr CRLB_i`` over the R runs ``i`` (the CRLB of each run
    is the inverse of the information it gathered at the true emitter). An efficient estimator
    gives 1; above 1 it falls short of the bound. ``low`` and ``high`` are the chi-square
    confidence interval of the ratio: if each run's error is ``N(0, c CRLB_i)``, the sum of
    squared errors is ``c`` times a weighted sum of 2R chi-square(1) variables (weights: the
    eigenvalues of the CRLBs), which Satterthwaite's approximation makes ``c g chi2(nu)`` with
    ``nu = (sum lambda)^2 / sum lambda^2`` (``dof``; 2R for circular error ellipses) and
    ``g nu = sum lambda``; so ``c`` lies in ``[ratio nu / chi2_{nu, (1+conf)/2},
    ratio nu / chi2_{nu, (1-conf)/2}]``. NaN where a run has no information yet.
    """

    ratio: np.ndarray
    low: np.ndarray
    high: np.ndarray
    dof: np.ndarray
    confidence: float

    METHOD = (
        "ratio = mean over runs of ||e||^2 / mean over runs of tr CRLB; band: chi-square interval for c in "
        "e_i ~ N(0, c CRLB_i), Satterthwaite dof nu = (sum lambda)^2 / sum lambda^2 over the eigenvalues of the runs' "
        "CRLBs: [ratio nu / chi2_nu((1+conf)/2), ratio nu / chi2_nu((1-conf)/2)]"
    )

    def to_dict(self) -> dict[str, Any]:
        return {
            "confidence": self.confidence,
            "method": self.METHOD,
            "ratio": _json_series(self.ratio),
            "low": _json_series(self.low),
            "high": _json_series(self.high),
            "dof": _json_series(self.dof),
        }

    def at(self, k: int, team: int) -> dict[str, float | None]:
        """The values at time index ``k`` for one team (JSON-able)."""
        values = {name: _finite_float(getattr(self, name)[k, team]) for name in ("ratio", "low", "high", "dof")}
        return dict(values, confidence=self.confidence)


def bound_ratio(squared_error, crlb_trace, area_1sigma, confidence: float = 0.95) -> BoundRatio:
    """:class:`BoundRatio` of R runs' ``(R, ...)`` squared errors, CRLB traces and ``A_1sigma``.

    ``A_1sigma = pi sqrt(det CRLB)`` gives each CRLB's determinant, and with its trace its two
    eigenvalues, which set the band's degrees of freedom.
    """
    from scipy.stats import chi2

    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    squared = np.asarray(squared_error, dtype=float)
    trace = np.asarray(crlb_trace, dtype=float)
    det = (np.asarray(area_1sigma, dtype=float) / math.pi) ** 2
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        known = np.all(np.isfinite(trace) & (trace > 0) & np.isfinite(det) & np.isfinite(squared), axis=0)
        # sum of squared eigenvalues of each CRLB: tr^2 - 2 det, never below tr^2 / 2 (equal eigenvalues)
        lam2 = np.maximum(trace**2 - 2.0 * det, 0.5 * trace**2)
        total = np.sum(trace, axis=0)
        ratio = np.sum(squared, axis=0) / total
        dof = total**2 / np.sum(lam2, axis=0)
        dof = np.where(known, dof, 1.0)
        low = ratio * dof / chi2.ppf(0.5 + 0.5 * confidence, dof)
        high = ratio * dof / chi2.ppf(0.5 - 0.5 * confidence, dof)
    nan = np.full(known.shape, np.nan)
    return BoundRatio(
        ratio=np.where(known, ratio, nan),
        low=np.where(known, low, nan),
        high=np.where(known, high, nan),
        dof=np.where(known, dof, nan),
        confidence=float(confidence),
    )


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
        never), ``team{n}_final_crlb_trace_m2`` and ``team{n}_final_squared_error_over_crlb``
        (the run's final ``||e||^2 / tr CRLB``), and ``fallback_steps``,
        ``estimator_failures``, ``wall_time_s``.
    time : (steps+1,) ndarray, s
    rmse, area_1sigma : SeriesStats
        Mean, median, 5th and 95th percentile over runs of each run's estimation error
        (``SimulationResult.rmse``, m) and of ``A_1sigma`` (m^2), per team and time.
    rmse_ensemble : (steps+1, N) ndarray, m
        ``sqrt`` of the mean over runs of the squared error: the Monte Carlo RMSE.
    run_rmse, run_area_1sigma : (R, steps+1, N) ndarray
        The per-run series the statistics come from.
    crlb_trace : SeriesStats
        Mean (the bound the Monte Carlo MSE is held against), median, 5th and 95th percentile
        over runs of each run's CRLB trace (m^2).
    run_crlb_trace : (R, steps+1, N) ndarray
    mse_over_crlb : BoundRatio
        Monte Carlo MSE over the mean CRLB trace, per team and time, with its 95 %
        chi-square band: about 1 for an efficient estimator.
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
    crlb_trace: SeriesStats
    run_crlb_trace: np.ndarray
    mse_over_crlb: BoundRatio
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
            rows_crlb = np.array([row[f"{key}_final_crlb_trace_m2"] for row in self.table], dtype=float)
            final[key] = {
                "name": self.team_names[t] if t < len(self.team_names) else "",
                "final_rmse_m": _stats_dict(rows_rmse),
                "final_area_1sigma_m2": _stats_dict(rows_area),
                "time_to_target_s": _stats_dict(rows_time[np.isfinite(rows_time)]),
                "runs_reaching_target": int(np.count_nonzero(np.isfinite(rows_time))),
                "final_crlb_trace_m2": _stats_dict(rows_crlb),
                "final_mse_m2": _finite_float(np.mean(rows_rmse**2)) if rows_rmse.size else None,
                "mse_over_crlb": self.mse_over_crlb.at(-1, t),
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
                "crlb_trace_m2": self.crlb_trace.to_dict(),
                "mse_m2": _json_series(self.rmse_ensemble**2),
                "mse_over_crlb": self.mse_over_crlb.to_dict(),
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


def _finite_float(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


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
        crlb = float(result.crlb_trace[-1, t])
        row[f"{key}_final_crlb_trace_m2"] = crlb
        with np.errstate(invalid="ignore", divide="ignore"):
            row[f"{key}_final_squared_error_over_crlb"] = float(result.squared_error[-1, t] / crlb) if math.isfinite(crlb) and crlb > 0 else math.nan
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
        crlb_trace=result.crlb_trace,
        fallback=result.fallback,
        estimator_success=result.estimator_success,
        metadata=result.metadata,
    )



def _summarise(ordered, scenario, mode, steps, seed, seq, horizon, gradient, target_area, keep_runs, resumed, wall, backend, out):
    run_rmse = np.stack([r.rmse for r in ordered])
    run_area = np.stack([r.area_1sigma for r in ordered])
    run_sq = np.stack([r.squared_error for r in ordered])
    run_crlb = np.stack([r.crlb_trace for r in ordered])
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
        crlb_trace=_series_stats(run_crlb),
        run_crlb_trace=run_crlb,
        mse_over_crlb=bound_ratio(run_sq, run_crlb, run_area),
        runs=tuple(ordered) if keep_runs else (),
        resumed=resumed,
        wall_time=wall,
        backend=backend,
        out_dir=None if out is None else str(out),
        team_names=tuple(t.name for t in scenario.teams),
    )

