"""Maps of runs: the UAV paths, emitters, estimates, threats, hard radii and error ellipses (km); GIFs."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Ellipse, Patch, Polygon

from .._atomic import atomic_path, clean_directory
from .geometry import auto_ellipse_scale, cumulative_fim, error_ellipse
from .style import (
    AREA_STYLE,
    EMITTER_STYLE,
    HARD_CIRCLE_STYLE,
    ZONE_STYLE,
    ESTIMATE_MARKER,
    KM,
    SENSOR_STYLE,
    START_MARKER,
    THREAT_EDGE,
    THREAT_FACE,
    THREAT_MARKER,
    _check_axes,
    _check_result,
    _indices,
    _map_axes,
    _scenario_of,
    run_label,
    _superscript_power,
    _team_indices,
    _team_label,
    team_color,
)


class _Map:
    """One map being drawn: its axes, the zoom window and the legend entries collected so far."""

    def __init__(self, ax: Axes, zoom):
        self.ax = ax
        self.zoom = zoom
        self.entries: list[tuple[object, str]] = []

    def visible(self, points_km, radius_km=0.0) -> bool:
        """Whether any of these points (or discs) reaches into the zoom window."""
        z = self.zoom
        if z is None:
            return True
        p = np.reshape(points_km, (-1, 2))
        return bool(np.any((p[:, 0] + radius_km >= z[0]) & (p[:, 0] - radius_km <= z[1]) & (p[:, 1] + radius_km >= z[2]) & (p[:, 1] - radius_km <= z[3])))

    def add(self, handle, label: str) -> None:
        self.entries.append((handle, label))

    def finish(self, legend) -> None:
        ax, z = self.ax, self.zoom
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("east (km)")
        ax.set_ylabel("north (km)")
        ax.grid(True, alpha=0.3)
        if z is not None:
            ax.set_xlim(z[0], z[1])
            ax.set_ylim(z[2], z[3])
        else:
            ax.autoscale_view()
            ax.margins(0.04)
        if legend:
            handles, labels = [h for h, _ in self.entries], [l for _, l in self.entries]
            if isinstance(legend, str):
                ax.legend(handles, labels, loc=legend, fontsize="small", framealpha=0.9)
            else:
                ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize="small")


def _check_zoom(zoom):
    if zoom is None:
        return None
    z = np.array(zoom, dtype=float)
    if z.shape != (4,) or not np.all(np.isfinite(z)) or not (z[0] < z[1] and z[2] < z[3]):
        raise ValueError(f"zoom must be (x0, x1, y0, y1) km with x0 < x1 and y0 < y1, got {zoom!r}")
    return z


def _draw_threats(m: _Map, scenario) -> bool:
    """Grey discs of radius kappa, a marker at the centre; whether any is in view."""
    centers, kappas = scenario.threat_centers / KM, scenario.threat_kappas / KM
    for c, kappa in zip(centers, kappas):
        m.ax.add_patch(Circle(c, kappa, facecolor=THREAT_FACE, edgecolor=THREAT_EDGE, alpha=0.6, lw=1.0, zorder=1))
    if len(centers):
        m.ax.plot(centers[:, 0], centers[:, 1], THREAT_MARKER, color=THREAT_EDGE, markersize=7, linestyle="none", zorder=2)
    return bool(len(centers) and any(m.visible(c, kappa) for c, kappa in zip(centers, kappas)))


def _draw_airspace(m: _Map, scenario) -> None:
    """No-fly zones (hatched, named), hard threat circles and the operating area (dashed)."""
    zones = getattr(scenario, "no_fly_zones", ())
    for zone in zones:
        V = zone.vertices / KM
        m.ax.add_patch(Polygon(V, closed=True, zorder=1.5, **ZONE_STYLE))
        if zone.name:
            m.ax.annotate(zone.name, V.mean(axis=0), ha="center", va="center", fontsize="small", color=ZONE_STYLE["edgecolor"], zorder=8)
    if zones and any(m.visible(z.vertices / KM) for z in zones):
        m.add(Patch(**{k: v for k, v in ZONE_STYLE.items() if k != "lw"}), "no-fly zone")
    hard = [t for t in scenario.threats if getattr(t, "hard_radius", None)]
    for threat in hard:
        m.ax.add_patch(Circle(threat.center / KM, threat.hard_radius / KM, zorder=2.5, **HARD_CIRCLE_STYLE))
    if hard and any(m.visible(t.center / KM, t.hard_radius / KM) for t in hard):
        m.add(Line2D([], [], color=HARD_CIRCLE_STYLE["edgecolor"], lw=HARD_CIRCLE_STYLE["lw"]), "hard threat circle")
    area = getattr(scenario, "operating_area", None)
    if area is not None:
        m.ax.add_patch(Polygon(area / KM, closed=True, zorder=1.2, **AREA_STYLE))
        m.add(Line2D([], [], color=AREA_STYLE["edgecolor"], lw=AREA_STYLE["lw"], linestyle=AREA_STYLE["linestyle"]), "operating area")


def _draw_paths(m: _Map, result, scenario, idx, team_ids, show_bearings: bool, dt: float) -> None:
    """Each UAV's path in its team's colour, its start, its last sensor; the true emitters."""
    ax = m.ax
    k_first, k_last = int(idx[0]), int(idx[-1])
    kinds_shown: list[str] = []
    starts, emitters = [], []
    for i in team_ids:
        color = team_color(i)
        uavs = np.flatnonzero(result.team_of_uav == i)
        for u in uavs:
            xy = result.positions[idx, u] / KM
            ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.2, zorder=3)
            ax.plot(xy[0, 0], xy[0, 1], START_MARKER, color=color, markersize=7, mew=1.5, zorder=4)
            starts.append(xy[0])
            kind = str(result.sensors[k_last, u])
            style = SENSOR_STYLE[kind]
            ax.plot(xy[-1, 0], xy[-1, 1], style["marker"], mfc=style["color"], mec="k", mew=0.8, markersize=9, zorder=5)
            if kind not in kinds_shown and m.visible(xy[-1]):
                kinds_shown.append(kind)
        m.add(Line2D([], [], color=color, lw=1.5), f"{_team_label(scenario, i)} path")
        s_km = result.emitters[i] / KM
        emitters.append(s_km)
        ax.plot(*s_km, **EMITTER_STYLE)
        if show_bearings:
            for u in uavs:
                p_km = result.positions[k_last, u] / KM
                ax.plot([s_km[0], p_km[0]], [s_km[1], p_km[1]], ":", color="0.25", lw=1.0, zorder=4)

    if m.visible(starts):
        label = "start" if k_first == 0 else f"start of window (t = {k_first * dt:.0f} s)"
        m.add(Line2D([], [], marker=START_MARKER, color="0.3", linestyle="none", markersize=7, mew=1.5), label)
    for kind in SENSOR_STYLE:
        if kind in kinds_shown:
            st = SENSOR_STYLE[kind]
            m.add(
                Line2D([], [], marker=st["marker"], mfc=st["color"], mec="k", linestyle="none", markersize=9),
                f"UAV at t = {k_last * dt:.0f} s, {st['label']}",
            )
    if m.visible(emitters):
        m.add(Line2D([], [], **{**EMITTER_STYLE, "zorder": None}), "true emitter")
    if show_bearings:
        m.add(Line2D([], [], linestyle=":", color="0.25", lw=1.0), f"emitter to UAV at t = {k_last * dt:.0f} s")


def _draw_estimates(m: _Map, result, scenario, k_last, team_ids, show_estimates, show_ellipses, ellipse_scale, dt) -> None:
    """Final estimates with their hard-radius circles, and the magnified CRLB ellipses."""
    ax = m.ax
    estimates = result.estimates[k_last] / KM
    ellipses = {}
    if show_ellipses:
        for i in team_ids:
            try:
                ellipses[i] = error_ellipse(cumulative_fim(result, i, k_last, scenario=scenario))
            except ValueError:
                continue  # singular information: nothing to draw
        if ellipse_scale is None:
            target = min(scenario.teams[i].hard_radius for i in team_ids) / 3.0
            biggest = max((e[0] for e in ellipses.values()), default=math.nan)
            ellipse_scale = auto_ellipse_scale(biggest, target)
    for i in team_ids:
        color = team_color(i)
        est = estimates[i]
        if show_estimates:
            ax.plot(est[0], est[1], ESTIMATE_MARKER, color=color, markersize=13, mew=2.0, zorder=7)
            ax.add_patch(Circle(est, scenario.teams[i].hard_radius / KM, fill=False, linestyle="--", edgecolor=color, lw=1.2, zorder=2))
        if i in ellipses:
            a, b, angle = ellipses[i]
            ax.add_patch(
                Ellipse(
                    est,
                    2 * a * ellipse_scale / KM,
                    2 * b * ellipse_scale / KM,
                    angle=math.degrees(angle),
                    facecolor=color,
                    edgecolor=color,
                    alpha=0.35,
                    lw=1.5,
                    zorder=6.5,  # over the emitter star, which it would otherwise hide
                )
            )
    radii = [scenario.teams[i].hard_radius / KM for i in team_ids]
    if show_estimates and m.visible(estimates[team_ids]):
        m.add(Line2D([], [], marker=ESTIMATE_MARKER, color="0.3", linestyle="none", markersize=11, mew=2.0), f"estimate at t = {k_last * dt:.0f} s")
    if show_estimates and any(m.visible(estimates[i], r) for i, r in zip(team_ids, radii)):
        m.add(Line2D([], [], linestyle="--", color="0.3", lw=1.2), "hard radius $d$ around estimate")
    if ellipses and m.visible(estimates[list(ellipses)]):
        m.add(
            Patch(facecolor="0.5", edgecolor="0.3", alpha=0.5),
            rf"1$\sigma$ error ellipse (CRLB) {_superscript_power(ellipse_scale)}"
            if ellipse_scale != 1.0
            else r"1$\sigma$ error ellipse (CRLB, true size)",
        )


def plot_trajectories(
    result,
    ax: Axes | None = None,
    *,
    scenario=None,
    steps=None,
    teams=None,
    show_estimates: bool = True,
    show_ellipses: bool = True,
    ellipse_scale: float | None = None,
    show_bearings: bool = False,
    zoom: Sequence[float] | None = None,
    legend: bool | str = True,
) -> Axes:
    """Map of the UAV paths, emitters, estimates, threats, hard radii and error ellipses (km).

    Parameters
    ----------
    result : SimulationResult
    ax : matplotlib Axes, optional
    scenario : Scenario, optional
        Default ``result.scenario`` (threats, hard radii, noise, team names).
    steps : None, int or slice
        Time indices shown: all (None), ``0..steps`` (int, negative from the end) or a slice
        of ``0..result.steps``. "Final" below means the last index shown.
    teams : sequence of int, optional
        Team indices (0-based) to draw; default all.
    show_estimates : bool
        Draw each team's final emitter estimate and its hard-radius circle (dashed).
    show_ellipses : bool
        Draw the 1-sigma error ellipse of the inverse cumulative FIM at the true emitter
        (:func:`cumulative_fim`), centred on the final estimate and magnified by
        ``ellipse_scale`` (stated in the legend).
    ellipse_scale : float, optional
        Default: a round factor (1, 2 or 5 times a power of ten) that makes the largest
        ellipse's semi-major axis about a third of the smallest hard radius
        (:func:`auto_ellipse_scale`).
    show_bearings : bool
        Draw thin dotted lines from each true emitter to its team's final UAV positions (the
        geometry :func:`angular_separations` measures).
    zoom : (x0, x1, y0, y1), km, optional
        Axis limits; default the extent of everything drawn.
    legend : bool or str
        ``True``: legend outside, right of the axes; a string: legend inside at that ``loc``.

    Returns
    -------
    Axes

    Notes
    -----
    Paths are coloured per team (:data:`TEAM_COLORS`); start positions are crosses; final
    positions carry the marker and colour (:data:`SENSOR_STYLE`) of the sensor each UAV
    reported last; true emitters are black stars; threats are grey discs of radius ``kappa``
    (eq. 19) with a diamond at the centre; hard threat circles red rings; no-fly zones hatched
    red, the operating area dashed green. Legend entries of things outside ``zoom`` are left out.
    """
    scenario = _scenario_of(_check_result(result), scenario)
    idx = _indices(result, steps)
    team_ids = _team_indices(result, teams)
    m = _Map(_map_axes(_check_axes(ax)), _check_zoom(zoom))
    dt = float(scenario.dt)
    threats_seen = _draw_threats(m, scenario)
    _draw_airspace(m, scenario)
    _draw_paths(m, result, scenario, idx, team_ids, show_bearings, dt)
    if show_estimates or show_ellipses:
        _draw_estimates(m, result, scenario, int(idx[-1]), team_ids, show_estimates, show_ellipses, ellipse_scale, dt)
    if threats_seen:
        m.add(
            (
                Patch(facecolor=THREAT_FACE, edgecolor=THREAT_EDGE, alpha=0.6),
                Line2D([], [], marker=THREAT_MARKER, color=THREAT_EDGE, linestyle="none", markersize=7),
            ),
            r"threat, radius $\kappa$",
        )
    m.finish(legend)
    if not m.ax.get_title():
        m.ax.set_title(run_label(result, scenario))
    return m.ax


def _extent(result, scenario, team_ids) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) km enclosing paths, emitters, hard radii and threat discs, with a margin."""
    uavs = np.isin(result.team_of_uav, team_ids)
    pts = [result.positions[:, uavs].reshape(-1, 2)]
    for i in team_ids:
        r = scenario.teams[i].hard_radius
        pts.append(result.emitters[i] + np.array([[-r, -r], [r, r]]))
    for c, kappa in zip(scenario.threat_centers, scenario.threat_kappas):
        pts.append(c + np.array([[-kappa, -kappa], [kappa, kappa]]))
    pts.extend(z.vertices for z in getattr(scenario, "no_fly_zones", ()))
    pts = np.concatenate(pts) / KM
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.04 * max(hi - lo)
    return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad


def animate_trajectories(
    result, path, *, frames: int = 60, fps: int = 15, scenario=None, teams=None, dpi: int = 80, progress=None
) -> Path:
    """Write an animated GIF of the run: the map of :func:`plot_trajectories` growing in time.

    Parameters
    ----------
    result : SimulationResult
    path : str or Path
        Output ``.gif``; written to a temporary file in the same directory, then moved into
        place (``os.replace``), so a reader never sees half a file.
    frames : int
        Number of frames, spread evenly over indices ``0..result.steps`` (at most
        ``result.steps + 1``: one frame per index).
    fps : int
        Frames per second.
    scenario, teams
        As in :func:`plot_trajectories`.
    dpi : int
    progress : callable, optional
        ``progress(done, total)`` after each frame and once more when the GIF is encoded
        (``total`` = frames drawn + 1; the encoding after the last frame takes a while).

    Returns
    -------
    Path

    Notes
    -----
    Error ellipses are left out: at a magnification that fits the final ellipse the early
    ones would cover the whole map. Hard-radius circles follow the current estimates.
    """
    from matplotlib.animation import PillowWriter

    scenario = _scenario_of(_check_result(result), scenario)
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise ValueError(f"frames must be an integer >= 1, got {frames!r}")
    if isinstance(fps, bool) or not isinstance(fps, (int, np.integer, float)) or not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"path must end in .gif, got {str(path)!r}")
    if progress is not None and not callable(progress):
        raise TypeError(f"progress must be callable as progress(done, total) or None, got {type(progress).__name__}")
    team_ids = _team_indices(result, teams)
    n = result.positions.shape[0]
    ks = np.unique(np.linspace(0, n - 1, min(int(frames), n)).round().astype(int))
    report = progress if progress is not None else (lambda done, total: None)
    zoom = _extent(result, scenario, team_ids)
    dt = float(scenario.dt)
    label = run_label(result, scenario)

    fig = plt.figure(figsize=(7.6, 6.0))
    ax = fig.add_axes((0.09, 0.09, 0.6, 0.83))  # the legend goes right of the axes
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_directory(path.parent)
    try:
        with atomic_path(path) as tmp:
            writer = PillowWriter(fps=fps)
            with writer.saving(fig, str(tmp), dpi):
                for i, k in enumerate(ks):
                    ax.clear()
                    plot_trajectories(
                        result, ax, scenario=scenario, steps=int(k), teams=team_ids, show_ellipses=False, zoom=zoom
                    )
                    ax.set_title(f"{label}\nt = {k * dt:.0f} s (step {k} of {n - 1})", fontsize="medium")
                    writer.grab_frame()
                    report(i + 1, len(ks) + 1)
            report(len(ks) + 1, len(ks) + 1)
    finally:
        plt.close(fig)
    return path


