"""The safety figure: closest approaches over time, against the limits the safety layer keeps."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .geometry import boundary_clearance_series, separation_series
from .style import _check_axes, _check_result, _dt, _label_figure, _nothing_to_plot, _scenario_of, _time_label, run_label

_BOUNDARY_COLORS = {"no-fly zones": "#a61c00", "hard threat circles": "#cc4125", "operating area": "#38761d", "keep-out": "#3d85c6"}


def plot_safety(result, axes=None, *, scenario=None) -> np.ndarray:
    """Closest UAV-UAV distance and closest approach to every hard boundary, per step, on the chords.

    Parameters
    ----------
    result : SimulationResult
    axes : two Axes, optional
    scenario : Scenario, optional
        Default ``result.scenario`` (the limits and the boundaries).

    Returns
    -------
    ndarray of two Axes
        Top: the closest two active UAVs came during each step (log scale), with
        ``min_separation``; bottom: the closest any UAV's chord came to a no-fly zone, a hard
        threat circle, the operating area's edge and its team's keep-out circle (0 is the
        boundary). Steps the safety layer flagged ``unsafe`` are marked.
    """
    scenario = _scenario_of(_check_result(result), scenario)
    if axes is None:
        fig, axes = plt.subplots(2, 1, figsize=(8.0, 6.2), sharex=True, layout="constrained")
        _label_figure(fig, run_label(result, scenario))
    axes = np.asarray(axes, dtype=object).ravel()
    for i, a in enumerate(axes):
        _check_axes(a, f"axes[{i}]")
    steps = result.positions.shape[0] - 1
    if steps == 0:
        for a in axes:
            _nothing_to_plot(a, "nothing to plot: a run of 0 steps has no step whose chords could be checked")
        return axes
    t = (np.arange(steps) + 0.5) * _dt(result)
    sep = separation_series(result)
    top, bottom = axes
    if np.isfinite(sep).any():
        top.plot(t, np.where(np.isfinite(sep), sep, np.nan), color="k", lw=1.0, label="closest two UAVs")
    if scenario.min_separation > 0:
        top.axhline(scenario.min_separation, color="#a61c00", lw=1.2, linestyle="--", label=f"min_separation = {scenario.min_separation:g} m")
    top.set_yscale("log")
    top.set_ylabel("distance (m)")
    top.set_title("closest approach between UAVs, on the chords of each step", fontsize="medium")
    for name, series in boundary_clearance_series(result, scenario).items():
        finite = np.isfinite(series)
        if finite.any():
            bottom.plot(t, np.where(finite, series, np.nan) / 1000.0, color=_BOUNDARY_COLORS[name], lw=1.0, label=name)
    bottom.axhline(0.0, color="#a61c00", lw=1.2, linestyle="--", label="boundary")
    bottom.set_ylabel("clearance (km)")
    bottom.set_xlabel(_time_label(result))
    bottom.set_title("closest approach to a hard boundary (< 0: inside)", fontsize="medium")
    unsafe = np.flatnonzero(np.asarray(getattr(result, "unsafe", np.zeros((steps, 1), bool))).any(axis=1))
    for a in axes:
        if unsafe.size:
            a.plot(t[unsafe], np.full(unsafe.size, 0.02), "|", color="#cc0000", transform=a.get_xaxis_transform(), markersize=8,
                   label=f"unsafe steps ({unsafe.size})")
        a.grid(True, alpha=0.3)
        a.legend(fontsize="small", loc="upper right")
    return axes
