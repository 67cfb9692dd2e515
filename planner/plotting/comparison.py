"""Several runs of one scenario side by side: their maps and their error-ellipse areas."""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .geometry import auto_ellipse_scale, cumulative_fim, error_ellipse
from .maps import plot_trajectories
from .style import MODE_LINESTYLES, _check_result, _dt, _indices, _label_figure, _nothing_to_plot, run_label, _positive, _scenario_of, _team_indices, _team_label, team_color


def plot_comparison(results: Mapping[str, object], *, scenario=None, teams=None, steps=None, targets=None) -> Figure:
    """Trajectories of several runs side by side and their A_1sigma on one axes.

    Parameters
    ----------
    results : dict of str to SimulationResult
        One run per key (e.g. ``{"myopic": r1, "horizon": r2}``), same scenario.
    scenario : Scenario, optional
        Default each result's own.
    teams : sequence of int, optional
    steps : None, int or slice
        As in :func:`plot_trajectories`.
    targets : sequence of float, optional
        ``A_1sigma`` levels (m^2) to mark: a dotted line each, a marker where each run's
        curve first reaches it, and a box with the first crossing of each run and team and
        the gain of every later run over the first, ``(t_first - t_run) / t_first``.

    Returns
    -------
    Figure
        Top row: one map per run; bottom: ``A_1sigma`` over time, colour per team, line style
        per run.
    """
    if not isinstance(results, Mapping) or not results:
        raise ValueError("results must be a non-empty dict of name -> SimulationResult")
    for key, value in results.items():
        _check_result(value, f"results[{key!r}]")
    names = list(results)
    n = len(names)
    fig = plt.figure(figsize=(4.6 * n + 2.4, 9.0), layout="constrained")
    grid = fig.add_gridspec(2, n, height_ratios=(1.5, 1.0))
    map_axes = [fig.add_subplot(grid[0, c]) for c in range(n)]
    area_ax = fig.add_subplot(grid[1, :])
    # One ellipse magnification for all panels, so their sizes compare.
    scale = None
    first = results[names[0]]
    sc0 = _scenario_of(first, scenario)
    team_ids = _team_indices(first, teams)
    biggest = 0.0
    for name in names:
        r = results[name]
        k_last = int(_indices(r, steps)[-1])
        for i in team_ids:
            try:
                biggest = max(biggest, error_ellipse(cumulative_fim(r, i, k_last, scenario=scenario))[0])
            except ValueError:
                pass
    if biggest > 0:
        scale = auto_ellipse_scale(biggest, min(sc0.teams[i].hard_radius for i in team_ids) / 3.0)
    for c, name in enumerate(names):
        r = results[name]
        plot_trajectories(
            r, map_axes[c], scenario=scenario, steps=steps, teams=teams, ellipse_scale=scale, legend=(c == n - 1)
        )
        mode_seed = run_label(r, scenario).split(", ", 1)[1]  # "myopic, seed 0"
        map_axes[c].set_title(mode_seed if name == r.metadata.get("mode") else f"{name}: {mode_seed}")
    scenario_name = getattr(sc0, "name", "") or "unnamed scenario"
    _label_figure(fig, f"{scenario_name}: {' against '.join(names)}")
    area_title = r"error-ellipse area $\pi/\sqrt{\det \Phi}$ (cumulative FIM at the truth)"
    if all(results[name].positions.shape[0] < 2 for name in names):
        area_ax.set_title(area_title, fontsize="medium")
        _nothing_to_plot(area_ax)
        return fig
    for c, name in enumerate(names):
        r = results[name]
        t = np.arange(r.positions.shape[0]) * _dt(r)
        sc = r.scenario if scenario is None else scenario
        for i in team_ids:
            area_ax.plot(
                t,
                _positive(r.area_1sigma[:, i]),
                color=team_color(i),
                linestyle=MODE_LINESTYLES[c % len(MODE_LINESTYLES)],
                label=f"{name}, {_team_label(sc, i)}",
            )
    if targets:
        _mark_targets(area_ax, results, names, team_ids, sorted(targets, reverse=True), scenario)
    area_ax.set_yscale("log")
    area_ax.set_xlabel("time (s)")
    area_ax.set_ylabel(r"$A_{1\sigma}$ (m$^2$)")
    area_ax.set_title(area_title, fontsize="medium")
    area_ax.grid(True, alpha=0.3)
    area_ax.legend(fontsize="small", loc="upper right", ncol=max(1, n))
    return fig



_CROSSING_MARKERS = ("o", "s", "^", "D")


def _mark_targets(ax, results, names, team_ids, targets, scenario) -> None:
    """Dotted lines at the ``targets``, markers at each run's first crossing, and the crossing times with the gains."""
    times = {name: np.stack([results[name].time_to_area(a) for a in targets]) for name in names}  # (targets, N)
    for a in targets:
        ax.axhline(a, color="0.45", linestyle=":", linewidth=0.9, zorder=0)
    for c, name in enumerate(names):
        for t, a in enumerate(targets):
            for i in team_ids:
                if np.isfinite(times[name][t, i]):
                    ax.plot(times[name][t, i], a, _CROSSING_MARKERS[c % len(_CROSSING_MARKERS)], color=team_color(i),
                            markerfacecolor="white", markersize=6, zorder=5)
    sc = _scenario_of(results[names[0]], scenario)
    levels = " / ".join(f"{a:g}" for a in targets)
    lines = [f"time to A_1sigma = {levels} m^2"]
    for i in team_ids:
        base = times[names[0]][:, i]
        for c, name in enumerate(names):
            cells = " / ".join(f"{v:.0f}" if np.isfinite(v) else "never" for v in times[name][:, i])
            text = f"{_team_label(sc, i)}, {name}: {cells} s"
            if c:
                gains = [f"{100 * (b - v) / b:+.1f} %" if np.isfinite(b) and np.isfinite(v) and b > 0 else "-" for b, v in zip(base, times[name][:, i])]
                text += f" ({' / '.join(gains)} against {names[0]})"
            lines.append(text)
    ax.text(0.01, 0.02, "\n".join(lines), transform=ax.transAxes, fontsize="small", va="bottom", ha="left", family="monospace",
            bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.85, "edgecolor": "0.7"})
