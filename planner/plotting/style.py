"""What every figure shares: colours and markers, team labels, time axes, atomic saving.

One colour and marker per sensor kind (:data:`SENSOR_STYLE`) and one colour per team
(:data:`TEAM_COLORS`) are used throughout; maps are in kilometres (east, north) with equal
aspect.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from .._atomic import atomic_path, clean_directory

SENSOR_STYLE: dict[str, dict[str, str]] = {
    "AOA": {"color": "#d62728", "marker": "^", "label": "AOA"},
    "TDOA": {"color": "#2ca02c", "marker": "s", "label": "TDOA"},
    "SC": {"color": "#1f77b4", "marker": "o", "label": "SC"},
}
"""Colour and marker of each sensor kind, used by every figure of this module."""

TEAM_COLORS: tuple[str, ...] = ("#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")
"""Path colour of team ``i`` (cycled); kept apart from the sensor colours."""

START_MARKER = "x"
EMITTER_STYLE = {"marker": "*", "color": "k", "markersize": 15, "linestyle": "none", "zorder": 6}
ESTIMATE_MARKER = "+"
THREAT_EDGE, THREAT_FACE, THREAT_MARKER = "0.3", "0.85", "D"
ZONE_STYLE = {"facecolor": "#f4cccc", "edgecolor": "#a61c00", "hatch": "////", "lw": 1.2, "alpha": 0.8}
HARD_CIRCLE_STYLE = {"fill": False, "edgecolor": "#a61c00", "lw": 1.6}
AREA_STYLE = {"fill": False, "edgecolor": "#38761d", "lw": 1.6, "linestyle": (0, (6, 3))}
MODE_LINESTYLES = ("-", "--", ":", "-.")
KM = 1000.0


def team_color(team: int) -> str:
    """The path colour of team index ``team`` (0-based)."""
    return TEAM_COLORS[int(team) % len(TEAM_COLORS)]


# --------------------------------------------------------------------------------------------
# helpers


def _check_result(result, name: str = "result"):
    """``result`` if it is a SimulationResult, else a TypeError naming the argument."""
    from ..results import SimulationResult

    if not isinstance(result, SimulationResult):
        raise TypeError(f"{name} must be a planner.SimulationResult (from simulate or SimulationResult.load), got {type(result).__name__}")
    return result


def _check_axes(ax, name: str = "ax"):
    """``ax`` if it is None or a matplotlib Axes, else a TypeError naming the argument."""
    if ax is not None and not isinstance(ax, Axes):
        raise TypeError(f"{name} must be a matplotlib Axes or None, got {type(ax).__name__} {ax!r:.40}")
    return ax


def _scenario_of(result, scenario):
    scenario = result.scenario if scenario is None else scenario
    if scenario is None:
        raise ValueError(
            "scenario is needed (threats, hard radii, noise) but result.scenario is None: pass scenario="
        )
    return scenario


def run_label(result, scenario=None) -> str:
    """``"fig1a_sc_sc, myopic, seed 0"``: the scenario, mode and seed of a run, for titles."""
    scenario = result.scenario if scenario is None else scenario
    name = (getattr(scenario, "name", "") or "unnamed scenario") if scenario is not None else "unknown scenario"
    metadata = result.metadata if isinstance(result.metadata, dict) else {}
    seed = metadata.get("seed")
    seed_text = f"seed {seed}" if seed is not None else "seeded by a SeedSequence"
    return f"{name}, {metadata.get('mode', 'unknown mode')}, {seed_text}"


def _label_figure(fig, label: str) -> None:
    """A figure-wide title, for figures a plotting function made itself."""
    fig.suptitle(label, fontsize="medium")


NOTHING_TO_PLOT = "nothing to plot: a run of 0 steps has one time index, no curve over time"


def _nothing_to_plot(ax: Axes, text: str = NOTHING_TO_PLOT) -> None:
    """Say so on ``ax`` instead of drawing an empty frame with a meaningless axis."""
    ax.set_xticks([])
    ax.set_yticks([])
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.35", wrap=True)


def _team_label(scenario, team: int) -> str:
    name = getattr(scenario.teams[team], "name", "") if scenario is not None else ""
    return name or f"team {team + 1}"


def _team_indices(result, teams) -> list[int]:
    n = result.emitters.shape[0]
    if teams is None:
        return list(range(n))
    if isinstance(teams, (int, np.integer)):
        teams = [teams]
    out = []
    for t in teams:
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t < n:
            raise ValueError(f"teams must hold team indices in 0..{n - 1}, got {teams!r}")
        out.append(int(t))
    if not out:
        raise ValueError("teams must name at least one team, got none")
    return out


def _indices(result, steps) -> np.ndarray:
    """Time indices selected by ``steps`` (None: all; int k: 0..k; slice: that slice of 0..steps)."""
    n = result.positions.shape[0]
    if steps is None:
        idx = np.arange(n)
    elif isinstance(steps, slice):
        idx = np.arange(n)[steps]
    elif isinstance(steps, (int, np.integer)) and not isinstance(steps, bool):
        k = int(steps) + n if steps < 0 else int(steps)
        if not 0 <= k < n:
            raise ValueError(f"steps must be an index in -{n}..{n - 1} or a slice, got {steps}")
        idx = np.arange(k + 1)
    else:
        raise TypeError(f"steps must be None, an int index or a slice, got {type(steps).__name__} {steps!r}")
    if idx.size == 0:
        raise ValueError(f"steps {steps!r} selects no time index of a run with {n} indices")
    return idx


def _index(result, k) -> int:
    n = result.positions.shape[0]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not -n <= k < n:
        raise ValueError(f"k must be an index in -{n}..{n - 1}, got {k!r}")
    return int(k) % n


def _dt(result) -> float:
    """Seconds per index (1 when the result carries no scenario: the axis is then in steps)."""
    scenario = result.scenario
    return float(scenario.dt) if scenario is not None else 1.0


def _time_label(result) -> str:
    return "time (s)" if result.scenario is not None else "step"


def _map_axes(ax):
    if ax is None:
        _, ax = plt.subplots(figsize=(8.0, 7.0), layout="constrained")
    return ax


def _superscript_power(scale: float) -> str:
    """``"x 10^6"`` or ``"x 5 x 10^5"`` in mathtext."""
    exponent = math.floor(math.log10(scale) + 1e-12)
    mantissa = scale / 10.0**exponent
    if abs(mantissa - 1.0) < 1e-9:
        return rf"$\times 10^{{{exponent}}}$"
    if abs(mantissa - round(mantissa)) < 1e-9:
        return rf"$\times {round(mantissa)} \cdot 10^{{{exponent}}}$"
    return rf"$\times {scale:.3g}$"



def _positive(y: np.ndarray) -> np.ndarray:
    """``y`` with zeros, negatives and non-finite values as NaN: gaps on a log axis."""
    y = np.array(y, dtype=float)
    y[~(np.isfinite(y) & (y > 0))] = np.nan
    return y


def save_figure(fig, path, *, dpi: int = 150, close: bool = True, **savefig_kwargs) -> Path:
    """Write a figure atomically (temporary file in the same directory, then ``os.replace``).

    Parameters
    ----------
    fig : Figure or Axes
        An Axes stands for its figure.
    path : str or Path
        Output file; its suffix picks the format (``.png``, ``.pdf``, ``.svg``, ...).
        Missing parent directories are created.
    dpi : int
    close : bool
        Close the figure afterwards (default), so scripts do not pile up open figures.
    **savefig_kwargs
        Passed on to :meth:`Figure.savefig` (default ``bbox_inches="tight"``, which keeps
        legends placed outside the axes).

    Returns
    -------
    Path
    """
    if isinstance(fig, Axes):
        fig = fig.figure
    if not isinstance(fig, Figure):
        raise TypeError(f"fig must be a matplotlib Figure or Axes, got {type(fig).__name__}")
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if not fmt:
        raise ValueError(f"path must have a suffix naming the format (e.g. .png), got {str(path)!r}")
    savefig_kwargs.setdefault("bbox_inches", "tight")
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_directory(path.parent)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, dpi=dpi, **savefig_kwargs)
    finally:
        if close:
            plt.close(fig)
    return path

