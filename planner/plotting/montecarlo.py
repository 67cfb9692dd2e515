"""The figure of a Monte Carlo campaign: median and 5-95 % bands of the error and of A_1sigma."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


from .style import _check_axes, _label_figure, _nothing_to_plot, _positive, team_color


def plot_montecarlo(summary, axes=None):
    """Median and 5-95 % bands over time of the error and of ``A_1sigma``, per team, log y.

    Parameters
    ----------
    summary : planner.studies.montecarlo.MonteCarloSummary
    axes : sequence of two matplotlib Axes, optional

    Returns
    -------
    ndarray of Axes
        ``[error axes, area axes]``.
    """
    missing = [name for name in ("time", "rmse", "area_1sigma", "rmse_ensemble", "n_teams", "n_runs", "mode", "team_names") if not hasattr(summary, name)]
    if missing:
        raise TypeError(
            f"summary must be a MonteCarloSummary (from planner.montecarlo), got {type(summary).__name__} "
            f"without {', '.join(missing[:3])}"
        )
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
        _label_figure(fig, campaign_label(summary))
    axes = np.asarray(axes, dtype=object).ravel()
    for i, a in enumerate(axes):
        _check_axes(a, f"axes[{i}]")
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



def campaign_label(summary) -> str:
    """``"fig1a_sc_sc, myopic, 16 runs, seed 0"``: what a campaign's figure shows."""
    scenario = getattr(summary, "scenario", None)
    name = (getattr(scenario, "name", "") or "unnamed scenario") if scenario is not None else "unknown scenario"
    seed = getattr(summary, "seed", None)
    seed_text = f"seed {seed}" if seed is not None else f"seed entropy {getattr(summary, 'seed_entropy', '?')}"
    return f"{name}, {summary.mode}, {summary.n_runs} runs, {seed_text}"


def _team_label(summary, team: int) -> str:
    names = summary.team_names
    return names[team] if team < len(names) and names[team] else f"team {team + 1}"
