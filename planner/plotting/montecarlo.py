"""The figure of a Monte Carlo campaign: median and 5-95 % bands of the error and of A_1sigma."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


from .style import _check_axes, _label_figure, _nothing_to_plot, _positive, team_color


def plot_montecarlo(summary, axes=None):
    """A campaign over time, per team: the error against the bound, ``A_1sigma``, MSE / tr CRLB.

    Parameters
    ----------
    summary : planner.studies.montecarlo.MonteCarloSummary
    axes : sequence of three matplotlib Axes, optional

    Returns
    -------
    ndarray of Axes
        ``[error axes, area axes, bound axes]``: the median and 5-95 % band of the
        estimation error with the Monte Carlo RMSE and the root of the mean CRLB trace (the
        bound on it); the median and band of ``A_1sigma``; the ratio of the Monte Carlo MSE to
        the mean CRLB trace with its confidence band (1: the estimator reaches the bound).
    """
    missing = [name for name in ("time", "rmse", "area_1sigma", "rmse_ensemble", "n_teams", "n_runs", "mode", "team_names") if not hasattr(summary, name)]
    if missing:
        raise TypeError(
            f"summary must be a MonteCarloSummary (from planner.montecarlo), got {type(summary).__name__} "
            f"without {', '.join(missing[:3])}"
        )
    if axes is None:
        fig, axes = plt.subplots(1, 3, figsize=(16, 4.4), layout="constrained")
        _label_figure(fig, campaign_label(summary))
    axes = np.asarray(axes, dtype=object).ravel()
    if axes.size != 3:
        raise ValueError(f"axes must hold 3 Axes (error, A_1sigma, MSE / tr CRLB), got {axes.size}")
    for i, a in enumerate(axes):
        if a is None:
            raise TypeError(f"axes[{i}] must be a matplotlib Axes, got None")
        _check_axes(a, f"axes[{i}]")
    titles = (
        f"{summary.n_runs} runs, {summary.mode} planner: estimation error",
        r"error-ellipse area $A_{1\sigma}$ (cumulative FIM at the truth)",
        "Monte Carlo MSE / mean tr CRLB (1: the bound is reached)",
    )
    for ax, title in zip(axes, titles):
        ax.set_title(title, fontsize="medium")
    t = summary.time
    if t.size < 2:
        for ax in axes:
            _nothing_to_plot(ax)
        return axes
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
        ax.set_yscale("log")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{label} ({unit})")
        ax.grid(True, which="both", alpha=0.3)
    crlb = getattr(summary, "crlb_trace", None)
    for team in range(summary.n_teams):
        name = _team_label(summary, team)
        axes[0].plot(t, _positive(summary.rmse_ensemble[:, team]), color=team_color(team), linestyle="--", linewidth=0.9,
                     label=f"{name}: RMSE over runs")
        if crlb is not None:
            axes[0].plot(t, _positive(np.sqrt(crlb.mean[:, team])), color=team_color(team), linestyle=":", linewidth=1.4,
                         label=f"{name}: " + r"$\sqrt{\mathrm{mean\ tr\ CRLB}}$")
    band = getattr(summary, "mse_over_crlb", None)
    ax = axes[2]
    if band is not None:
        for team in range(summary.n_teams):
            color, name = team_color(team), _team_label(summary, team)
            ax.fill_between(t, band.low[:, team], band.high[:, team], color=color, alpha=0.25, linewidth=0,
                            label=f"{name}: {100 * band.confidence:.0f} % band")
            ax.plot(t, band.ratio[:, team], color=color, linewidth=1.4, label=f"{name}: MSE / tr CRLB")
        ax.axhline(1.0, color="k", linewidth=0.9, linestyle="--", label="the bound")
        ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("MSE / mean tr CRLB")
    ax.grid(True, which="both", alpha=0.3)
    for a in axes:
        a.legend(fontsize="small")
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
