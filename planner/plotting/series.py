"""Curves over time: error-ellipse area, CRLB trace and squared error; the sensor allocation."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Patch

from .style import (
    SENSOR_STYLE,
    _check_axes,
    _check_result,
    _dt,
    _label_figure,
    _nothing_to_plot,
    _positive,
    _team_indices,
    _team_label,
    _time_label,
    run_label,
    team_color,
)


def _switch_times(result, team: int) -> np.ndarray:
    uavs = np.flatnonzero(result.team_of_uav == team)
    rows = result.sensors[:, uavs]
    changed = np.any(rows[1:] != rows[:-1], axis=1)
    return (np.flatnonzero(changed) + 1) * _dt(result)


METRICS: dict[str, tuple[str, str, str]] = {
    "area_1sigma": (
        r"$A_{1\sigma}$ (m$^2$)",
        r"error-ellipse area $A_{1\sigma} = \pi/\sqrt{\det \Phi}$ (cumulative FIM at the truth)",
        "area_1sigma",
    ),
    "crlb_trace": (r"tr CRLB (m$^2$)", r"CRLB trace $\mathrm{tr}\,\Phi^{-1}$", "crlb_trace"),
    "squared_error": (
        r"squared error (m$^2$)",
        r"squared estimation error $\|\hat s - s\|^2$ (one run; dashed: tr CRLB)",
        "squared_error",
    ),
}
"""What :func:`plot_metrics` can draw: name -> (y label, title, SimulationResult field)."""


def plot_metrics(
    result, axes=None, *, teams=None, metrics: Sequence[str] = ("area_1sigma", "crlb_trace", "squared_error"), mark_switches: bool = False
) -> np.ndarray:
    """Error-ellipse area, CRLB trace and squared estimation error over time, per team (log y).

    Parameters
    ----------
    result : SimulationResult
    axes : sequence of Axes, optional
        One per entry of ``metrics``; default a new figure with one row each (shared x).
    teams : sequence of int, optional
        Team indices (0-based); default all.
    metrics : sequence of {"area_1sigma", "crlb_trace", "squared_error"}
        Which panels, in order (:data:`METRICS`).
    mark_switches : bool
        Draw a dashed vertical line in the team's colour wherever its sensor combination changes.

    Returns
    -------
    ndarray of Axes, one per metric

    Notes
    -----
    ``A_1sigma = pi / sqrt(det Phi)`` and ``tr Phi^-1`` of the cumulative FIM at the true
    emitter (docs/paper-notes.md); the squared error ``||s_hat - s||^2`` is of one run, so the bound
    ``tr CRLB`` (dashed in its panel) holds for its mean, not for every sample.
    """
    _check_result(result)
    if isinstance(metrics, str) or not metrics or any(m not in METRICS for m in metrics):
        raise ValueError(f"metrics must be a non-empty sequence of {tuple(METRICS)}, got {metrics!r}")
    if axes is None:
        fig, axes = plt.subplots(len(metrics), 1, figsize=(8.0, 1.0 + 2.4 * len(metrics)), sharex=True, layout="constrained", squeeze=False)
        _label_figure(fig, run_label(result))
    axes = np.asarray(axes, dtype=object).ravel()
    if axes.size != len(metrics):
        raise ValueError(f"axes must hold {len(metrics)} Axes, one per metric {tuple(metrics)}, got {axes.size}")
    for i, a in enumerate(axes):
        if a is None:
            raise TypeError(f"axes[{i}] must be a matplotlib Axes, got None")
        _check_axes(a, f"axes[{i}]")
    team_ids = _team_indices(result, teams)
    scenario = result.scenario
    t = np.arange(result.positions.shape[0]) * _dt(result)
    for a, metric in zip(axes, metrics):
        ylabel, title, field = METRICS[metric]
        if t.size < 2:
            a.set_title(title, fontsize="medium")
            _nothing_to_plot(a)
            continue
        for i in team_ids:
            color, label = team_color(i), _team_label(scenario, i)
            if metric == "squared_error":
                a.plot(t, _positive(result.squared_error[:, i]), color=color, lw=1.0, label=f"{label}, squared error")
                a.plot(t, _positive(result.crlb_trace[:, i]), color=color, lw=1.0, linestyle="--", label=f"{label}, tr CRLB")
            else:
                a.plot(t, _positive(getattr(result, field)[:, i]), color=color, label=label)
            if mark_switches:
                for ts in _switch_times(result, i):
                    a.axvline(ts, color=color, lw=1.0, alpha=0.7, linestyle=(0, (4, 3)), zorder=0)
        a.set_yscale("log")
        a.set_ylabel(ylabel)
        a.set_title(title, fontsize="medium")
        a.grid(True, which="major", alpha=0.3)
        a.legend(fontsize="small", loc="upper right", ncol=2 if metric == "squared_error" else 1)
    axes[-1].set_xlabel(_time_label(result))
    return axes


def plot_allocation(result, ax: Axes | None = None, *, teams=None) -> Axes:
    """Which sensor each UAV reported over time: one row per UAV, coloured by :data:`SENSOR_STYLE`.

    Parameters
    ----------
    result : SimulationResult
    ax : Axes, optional
    teams : sequence of int, optional
        Team indices (0-based); default the dynamic teams, or every team if none is dynamic
        (then the rows are constant).

    Returns
    -------
    Axes

    Notes
    -----
    Dynamic teams choose their combination at every step by paper eq. (21) (Table I).
    """
    scenario = _check_result(result).scenario
    _check_axes(ax)
    if teams is None and scenario is not None:
        dynamic = [i for i, team in enumerate(scenario.teams) if getattr(team, "is_dynamic", False)]
        teams = dynamic or None
    team_ids = _team_indices(result, teams)
    if ax is None:
        n_rows = int(sum(np.sum(result.team_of_uav == i) for i in team_ids))
        fig, ax = plt.subplots(figsize=(9.0, 1.0 + 0.45 * n_rows), layout="constrained")
        _label_figure(fig, run_label(result))
    dt = _dt(result)
    n = result.sensors.shape[0]
    row, yticks, ylabels, kinds_used = 0, [], [], set()
    for n_team, i in enumerate(team_ids):
        if n_team:
            ax.axhline(row - 0.5, color="k", lw=1.0)
        for j, u in enumerate(np.flatnonzero(result.team_of_uav == i)):
            column = result.sensors[:, u]
            starts = np.flatnonzero(np.r_[True, column[1:] != column[:-1]])
            ends = np.r_[starts[1:], n]
            for kind in SENSOR_STYLE:
                runs = [(s * dt, (e - s) * dt) for s, e in zip(starts, ends) if column[s] == kind]
                if runs:
                    kinds_used.add(kind)
                    ax.broken_barh(runs, (row - 0.4, 0.8), facecolors=SENSOR_STYLE[kind]["color"], edgecolor="none")
            yticks.append(row)
            ylabels.append(f"{_team_label(scenario, i)}, UAV {j + 1}")
            row += 1
    ax.set_yticks(yticks, ylabels)
    ax.set_ylim(row - 0.5, -0.5)  # first UAV on top
    ax.set_xlim(0.0, n * dt)
    ax.set_xlabel(_time_label(result))
    ax.set_title("sensor reported by each UAV", fontsize="medium")
    handles = [Patch(facecolor=SENSOR_STYLE[k]["color"], label=SENSOR_STYLE[k]["label"]) for k in SENSOR_STYLE if k in kinds_used]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize="small")
    return ax

