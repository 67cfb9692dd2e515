"""Myopic against horizon mode: per-team figures of merit on the same scenario and noise seed."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..results import result_summary
from ..steering.horizon_nlp import DEFAULT_IPOPT
from ..steering.stagewise_nlp import STAGEWISE_FATROP

DEFAULT_TARGET_AREA = 1e-3
"""m^2: the ``A_1sigma`` target of comparisons and Monte Carlo campaigns (``--target-area``).

About a 2.5 cm x 1.3 cm 1-sigma ellipse at the paper's noise levels, reached after roughly
800-1200 s in the paper scenarios; a campaign of fewer steps reports how many runs reached it.
"""


TARGET_AREAS = (1e-3, 1e-4)
"""m^2: the ``A_1sigma`` levels whose first crossings :func:`target_gains` compares (issue 12's quality target)."""


def time_to_target(result, target_area: float) -> np.ndarray:
    """First time (s) each team's ``A_1sigma`` is at or below ``target_area``; ``inf`` if never (:meth:`SimulationResult.time_to_area`)."""
    return result.time_to_area(target_area)


def mean_log_det(result) -> np.ndarray:
    """Mean over the run of ``log det`` of each team's cumulative information at the truth.

    ``A_1sigma = pi / sqrt(det)``, so this is ``mean(2 log(pi / A_1sigma))``.
    """
    return np.mean(2.0 * np.log(math.pi / np.asarray(result.area_1sigma)), axis=0)


@dataclass(frozen=True)
class TargetGain:
    """When one team reached one ``A_1sigma`` level in two modes, and the gain of the second.

    ``gain`` is ``(base_s - other_s) / base_s``: the fraction of the base mode's time the
    other mode saves (positive: the other mode, the horizon, is sooner); ``nan`` unless both
    reached the level, ``-inf`` if only the base did, ``inf`` if only the other did.
    """

    team: int
    target_area_m2: float
    base: str
    other: str
    base_s: float
    other_s: float

    @property
    def gain(self) -> float:
        b, o = self.base_s, self.other_s
        if math.isfinite(b) and math.isfinite(o):
            return (b - o) / b if b > 0 else (0.0 if o == b else -math.inf)
        if math.isfinite(b):
            return -math.inf
        return math.inf if math.isfinite(o) else math.nan

    @property
    def no_later(self) -> bool:
        """The other mode reached the level no later than the base mode (or neither reached it)."""
        return self.other_s <= self.base_s or not (math.isfinite(self.base_s) or math.isfinite(self.other_s))


def target_gains(results: dict, targets=TARGET_AREAS, base: str = "myopic", other: str = "horizon") -> list[TargetGain]:
    """Per team and target level, the first crossing in mode ``base`` and in mode ``other``."""
    _checked(results)
    for key in (base, other):
        if key not in results:
            raise ValueError(f"results has no {key!r} run (it has {sorted(results)})")
    times = {key: np.stack([time_to_target(results[key], a) for a in targets]) for key in (base, other)}
    n_teams = times[base].shape[1]
    return [
        TargetGain(team=i, target_area_m2=float(a), base=base, other=other, base_s=float(times[base][t, i]), other_s=float(times[other][t, i]))
        for i in range(n_teams)
        for t, a in enumerate(targets)
    ]


def format_gain(gain: float, base: str = "base", other: str = "other") -> str:
    """``"+12.3 %"``, ``"-4.0 %"``; ``"<base> only"`` / ``"<other> only"`` / ``"-"`` where one or neither reached the level."""
    if math.isnan(gain):
        return "-"
    if math.isinf(gain):
        return f"{base} only" if gain < 0 else f"{other} only"
    return f"{100 * gain:+.1f} %"


def format_gains(gains: list[TargetGain], team_names=None) -> str:
    """The time to each target level per team and mode, with the gain, as a plain-text table."""
    if not gains:
        return ""
    base, other = gains[0].base, gains[0].other
    head = ("team", "A_1sigma [m^2]", f"{base} [s]", f"{other} [s]", f"{other} sooner by")
    rows = []
    for g in gains:
        name = team_names[g.team] if team_names else f"team {g.team + 1}"
        cells = [f"{t:.0f}" if math.isfinite(t) else "never" for t in (g.base_s, g.other_s)]
        label = format_gain(g.gain, base, other)
        rows.append((name, f"{g.target_area_m2:g}", *cells, label))
    widths = [max(len(r[c]) for r in (head, *rows)) for c in range(len(head))]
    line = lambda r: "  ".join(f"{v:<{w}}" if c == 0 else f"{v:>{w}}" for c, (v, w) in enumerate(zip(r, widths)))  # noqa: E731
    return "\n".join([line(head), *(line(r) for r in rows)])


@dataclass(frozen=True)
class PlanningTimes:
    """How long one mode's planning took, per step, all teams together (ms).

    One planning call plans every team, so these are figures of the run, not of a team.
    :attr:`solver` is the horizon NLP's solver (``result.metadata["solver"]``: ``"fatrop"``,
    the default, or ``"ipopt"``; ``None`` in myopic mode). :attr:`max_solver_ms` is the longest
    time inside it; IPOPT's ``max_wall_time`` (0.5 s by default, :data:`IPOPT_LIMIT_MS`) bounds
    it (a solve that reaches it falls back to the myopic step), fatrop has no time limit, only
    ``max_iter`` (:data:`FATROP_MAX_ITER` by default); a planning
    call also builds the NLP's parameters, evaluates the start and checks the plan, and the
    first call of a run builds the NLP itself (0.25-1.5 s), so :attr:`first_ms` can exceed the
    limit without any fallback. :attr:`max_after_first_ms` is the longest of the later calls.
    """

    mode: str
    median_ms: float
    first_ms: float
    max_after_first_ms: float
    max_solver_ms: float
    fallback_steps: int
    solver: str | None = None


IPOPT_LIMIT_MS = 1e3 * DEFAULT_IPOPT["max_wall_time"]
"""IPOPT's default wall-time limit of a horizon solve, ms: what bounds :attr:`PlanningTimes.max_solver_ms` with ``solver="ipopt"``."""
FATROP_MAX_ITER = STAGEWISE_FATROP["max_iter"]
"""fatrop's default iteration limit of a horizon solve (fatrop has no wall-time limit)."""


def solver_time_label(solver) -> str:
    """The table's label of :attr:`PlanningTimes.max_solver_ms`, naming the solver that was used and its limit."""
    if solver == "ipopt":
        return f"max IPOPT time [ms] (IPOPT's limit: {IPOPT_LIMIT_MS:g})"
    if solver == "fatrop":
        return f"max fatrop time [ms] (no time limit; max_iter {FATROP_MAX_ITER:g})"
    return f"max {solver} time [ms]" if solver else "max solver time [ms]"


def planning_times(results: dict) -> dict[str, PlanningTimes]:
    """:class:`PlanningTimes` of every result, keyed like ``results``."""
    out = {}
    for mode, result in _checked(results).items():
        planning = np.asarray(result.planning_time, dtype=float) * 1e3
        solver = np.asarray(result.solver_time, dtype=float) * 1e3
        horizon = result.metadata.get("mode") == "horizon"
        out[mode] = PlanningTimes(
            mode=mode,
            median_ms=float(np.median(planning)) if planning.size else math.nan,
            first_ms=float(planning[0]) if planning.size else math.nan,
            max_after_first_ms=float(planning[1:].max()) if planning.size > 1 else math.nan,
            max_solver_ms=float(solver.max()) if (solver.size and horizon) else math.nan,
            fallback_steps=int(np.count_nonzero(result.fallback)),
            solver=result.metadata.get("solver") if horizon else None,
        )
    return out


def _checked(results):
    from collections.abc import Mapping

    from ..results import SimulationResult

    if not isinstance(results, Mapping):
        raise TypeError(f"results must be a dict of mode -> SimulationResult, got {type(results).__name__}")
    for key, value in results.items():
        if not isinstance(value, SimulationResult):
            raise TypeError(f"results[{key!r}] must be a planner.SimulationResult, got {type(value).__name__}")
    return results


@dataclass(frozen=True)
class TeamComparison:
    """Figures of merit of one team in one mode.

    ``median_planning_ms`` and ``max_planning_ms`` are of the planning call of all teams, the
    same for every team of a mode (kept for scripts that read them; :func:`planning_times`
    tells them apart, with the first call and IPOPT's own time).
    """

    team: int
    mode: str
    time_to_target_s: float
    final_rmse_m: float
    final_area_1sigma_m2: float
    mean_log_det: float
    min_distance_to_threats_m: float
    min_distance_to_other_uavs_m: float
    median_planning_ms: float
    max_planning_ms: float


def compare_results(results: dict, target_area: float = DEFAULT_TARGET_AREA) -> list[TeamComparison]:
    """Per-team figures of merit of results keyed by mode (each from the same scenario and seed)."""
    _checked(results)
    rows = []
    for mode, result in results.items():
        summary = result_summary(result)
        ttt = time_to_target(result, target_area)
        mld = mean_log_det(result)
        P = np.asarray(result.positions)
        team_of = np.asarray(result.team_of_uav)
        threats = result.scenario.threat_centers if result.scenario is not None else np.zeros((0, 2))
        planning = np.asarray(result.planning_time) * 1e3
        for i in range(len(result.emitters)):
            own = P[:, team_of == i]
            other = P[:, team_of != i]
            d_threat = min((np.linalg.norm(own - c, axis=-1).min() for c in threats), default=math.inf)
            pairs = np.linalg.norm(own[:, :, None] - P[:, None], axis=-1)
            mine = np.flatnonzero(team_of == i)
            pairs[:, np.arange(len(mine)), mine] = np.inf  # a UAV and itself
            d_uav = float(pairs.min()) if P.shape[1] > 1 else math.inf
            del other
            rows.append(
                TeamComparison(
                    team=i,
                    mode=mode,
                    time_to_target_s=float(ttt[i]),
                    final_rmse_m=float(summary["final_rmse_m"][i] or math.nan),
                    final_area_1sigma_m2=float(result.area_1sigma[-1, i]),
                    mean_log_det=float(mld[i]),
                    min_distance_to_threats_m=float(d_threat),
                    min_distance_to_other_uavs_m=d_uav,
                    median_planning_ms=float(np.median(planning)) if planning.size else math.nan,
                    max_planning_ms=float(np.max(planning)) if planning.size else math.nan,
                )
            )
    return rows


def format_table(
    rows: list[TeamComparison], team_names=None, target_area: float = DEFAULT_TARGET_AREA, planning: dict | None = None
) -> str:
    """The comparison as a plain-text table: one block per team, one column per mode.

    The planning times are the run's, not a team's (one call plans every team): they come
    once, in a last block "all teams", from ``planning`` (:func:`planning_times`) or, without
    it, from the rows.
    """
    modes = list(dict.fromkeys(r.mode for r in rows))
    teams = sorted({r.team for r in rows})
    fields = (
        (f"time to A_1sigma <= {target_area:g} m^2 [s]", "time_to_target_s", "{:.0f}"),
        ("final RMSE [m]", "final_rmse_m", "{:.3g}"),
        ("final A_1sigma [m^2]", "final_area_1sigma_m2", "{:.3g}"),
        ("mean log det of information", "mean_log_det", "{:.3f}"),
        ("min distance to threats [m]", "min_distance_to_threats_m", "{:.0f}"),
        ("min distance to other UAVs [m]", "min_distance_to_other_uavs_m", "{:.1f}"),
    )
    if planning is not None:
        solvers = list(dict.fromkeys(planning[m].solver for m in modes if planning[m].solver))
        solver_label = solver_time_label(solvers[0]) if len(solvers) == 1 else f"max solver time [ms] ({', '.join(solvers) or 'none'})"
        run_fields = (
            ("median planning time [ms]", "median_ms", "{:.3g}"),
            ("first planning call [ms] (with its set-up)", "first_ms", "{:.3g}"),
            ("max planning time, later steps [ms]", "max_after_first_ms", "{:.3g}"),
            (solver_label, "max_solver_ms", "{:.3g}"),
            ("fallback steps", "fallback_steps", "{:d}"),
        )
        by_mode = {m: planning[m] for m in modes}
    else:
        run_fields = (("median planning time [ms]", "median_planning_ms", "{:.3g}"), ("max planning time [ms]", "max_planning_ms", "{:.3g}"))
        by_mode = {m: next(r for r in rows if r.mode == m) for m in modes}
    width = max(len(f[0]) for f in fields + run_fields) + 2

    def cell(value, fmt, attr) -> str:
        if isinstance(value, float) and not math.isfinite(value):
            return f"{'never' if attr == 'time_to_target_s' else '-':>12}"
        return f"{fmt.format(value):>12}"

    lines = []
    for t in teams:
        name = team_names[t] if team_names else f"team {t + 1}"
        lines.append(f"{name:{width}}" + "".join(f"{m:>12}" for m in modes))
        for label, attr, fmt in fields:
            cells = [cell(next(getattr(r, attr) for r in rows if r.team == t and r.mode == m), fmt, attr) for m in modes]
            lines.append(f"  {label:{width - 2}}" + "".join(cells))
    lines.append(f"{'all teams (one planning call a step)':{width}}" + "".join(f"{m:>12}" for m in modes))
    for label, attr, fmt in run_fields:
        lines.append(f"  {label:{width - 2}}" + "".join(cell(getattr(by_mode[m], attr), fmt, attr) for m in modes))
    return "\n".join(lines)
