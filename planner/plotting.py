"""Figures of closed-loop runs: maps of the UAV paths, metric curves, sensor allocation, GIFs.

Every plotting function takes ``ax=None`` (a new figure is made when it is ``None``) and
returns what it drew on; nothing here calls ``plt.show()``, so the module works under the
Agg backend. Maps are in kilometres (east, north) with equal aspect; metrics in m^2 on log
axes. One colour and marker per sensor kind (:data:`SENSOR_STYLE`) and one colour per team
(:data:`TEAM_COLORS`) are used throughout.

>>> import matplotlib; matplotlib.use("Agg")                      # doctest: +SKIP
>>> from planner import load_scenario, simulate                   # doctest: +SKIP
>>> from planner.plotting import plot_trajectories, save_figure   # doctest: +SKIP
>>> result = simulate(load_scenario("examples/scenarios/fig1a_sc_sc.toml"), steps=500)  # doctest: +SKIP
>>> ax = plot_trajectories(result)                                # doctest: +SKIP
>>> save_figure(ax.figure, "out/fig1a.png")                       # doctest: +SKIP
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Ellipse, Patch

from models import build_fim

from ._atomic import atomic_path

__all__ = [
    "SENSOR_STYLE",
    "TEAM_COLORS",
    "team_color",
    "plot_trajectories",
    "plot_metrics",
    "plot_allocation",
    "plot_comparison",
    "animate_trajectories",
    "save_figure",
    "cumulative_fim",
    "error_ellipse",
    "auto_ellipse_scale",
    "angular_separations",
    "closest_approach",
    "METRICS",
]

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
MODE_LINESTYLES = ("-", "--", ":", "-.")
KM = 1000.0


def team_color(team: int) -> str:
    """The path colour of team index ``team`` (0-based)."""
    return TEAM_COLORS[int(team) % len(TEAM_COLORS)]


# --------------------------------------------------------------------------------------------
# helpers


def _scenario_of(result, scenario):
    scenario = result.scenario if scenario is None else scenario
    if scenario is None:
        raise ValueError(
            "scenario is needed (threats, hard radii, noise) but result.scenario is None: pass scenario="
        )
    return scenario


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


# --------------------------------------------------------------------------------------------
# analysis helpers


def cumulative_fim(result, team: int, k: int = -1, *, scenario=None) -> np.ndarray:
    """Fisher information a team gathered over indices ``0..k``, at the TRUE emitter.

    Parameters
    ----------
    result : SimulationResult
    team : int
        Team index (0-based).
    k : int
        Last time index included (negative counts from the end).
    scenario : Scenario, optional
        Default ``result.scenario`` (for the noise model).

    Returns
    -------
    (2, 2) ndarray, 1/m^2
        ``sum_{j <= k} Phi_H(positions[j], sensors[j])`` (paper eq. 9 summed over steps);
        ``pi / sqrt(det)`` of it is ``result.area_1sigma[k, team]``.
    """
    scenario = _scenario_of(result, scenario)
    (team,) = _team_indices(result, [team])
    k = _index(result, k)
    uavs = np.flatnonzero(result.team_of_uav == team)
    noise = scenario.noise.as_vector()
    emitter = result.emitters[team]
    measured = getattr(result, "measured", None)
    if measured is None or np.size(measured) == 0:
        measured = np.ones(result.sensors.shape, dtype=bool)
    # Only the UAVs that reported at a step count (faults: lost UAVs, dropouts).
    keys = []
    for j in range(k + 1):
        who = uavs[np.asarray(measured[j, uavs], dtype=bool)]
        keys.append((tuple(int(u) for u in who), tuple(str(kd) for kd in result.sensors[j, who])))
    total = np.zeros((2, 2))
    # Dynamic teams change kinds; group the steps by combination and evaluate each group with
    # one mapped call (columns of P are [x_0 y_0 x_1 y_1 ...] for the mapped steps).
    for who, kinds in sorted(set(keys)):
        if not who:
            continue
        steps = np.array([j for j, key in enumerate(keys) if key == (who, kinds)])
        P = result.positions[steps][:, list(who)]  # (n, K, 2)
        P_cat = np.transpose(P, (1, 0, 2)).reshape(len(who), 2 * steps.size)
        fim = np.array(build_fim(kinds).map(steps.size)(P_cat, emitter, noise))  # (2, 2n)
        total += fim.reshape(2, steps.size, 2).sum(axis=1)
    return 0.5 * (total + total.T)


def error_ellipse(fim, scale: float = 1.0) -> tuple[float, float, float]:
    """The 1-sigma error ellipse of the CRLB ``fim^-1``.

    Parameters
    ----------
    fim : (2, 2) array, 1/m^2
        Positive definite Fisher information.
    scale : float
        Magnification of both semi-axes.

    Returns
    -------
    semi_major, semi_minor : float, m (times ``scale``)
        ``scale * sqrt`` of the eigenvalues of ``fim^-1``; ``pi a b = pi sqrt(det CRLB) scale^2``.
    angle : float, rad
        Direction of the major axis from +x (east), in (-pi/2, pi/2].

    Raises
    ------
    ValueError
        If ``fim`` is not a finite positive definite 2 x 2 matrix.
    """
    F = np.array(fim, dtype=float)
    if F.shape != (2, 2) or not np.all(np.isfinite(F)):
        raise ValueError(f"fim must be a finite (2, 2) matrix, got shape {F.shape}")
    if not (isinstance(scale, (int, float, np.floating)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    F = 0.5 * (F + F.T)
    lam, vec = np.linalg.eigh(F)  # ascending: the smallest information is the major axis
    if not lam[0] > 0:
        raise ValueError(f"fim must be positive definite, got eigenvalues {lam.tolist()}")
    angle = math.atan2(vec[1, 0], vec[0, 0])
    if angle <= -math.pi / 2:
        angle += math.pi
    elif angle > math.pi / 2:
        angle -= math.pi
    return scale / math.sqrt(lam[0]), scale / math.sqrt(lam[1]), angle


def auto_ellipse_scale(semi_major: float, target: float) -> float:
    """A round magnification (1, 2 or 5 times a power of ten) that makes ``semi_major`` (m) about ``target`` (m).

    Rounds down, so the magnified semi-axis lies in ``(target / 2.5, target]``; never below 1.

    >>> auto_ellipse_scale(2.06e-3, 1667.0)
    500000.0
    """
    if not (semi_major > 0 and math.isfinite(semi_major)):
        return 1.0
    want = target / semi_major
    if want <= 1.0:
        return 1.0
    power = 10.0 ** math.floor(math.log10(want))
    mantissa = max(m for m in (1.0, 2.0, 5.0) if m * power <= want * (1 + 1e-12))
    return mantissa * power


def angular_separations(result, team: int, k: int = -1) -> np.ndarray:
    """Angular gaps between a team's UAVs as seen from its TRUE emitter, at index ``k``.

    The UAVs' bearings from the emitter are sorted around the circle; the gaps between
    neighbours (the last one wrapping round) are returned sorted, in degrees. They sum to 360:
    three UAVs 120 degrees apart give ``[120, 120, 120]``; an AOA team at 60 degrees
    ``[60, 60, 240]``; an SC pair on opposite sides with an AOA UAV at 90 degrees ``[90, 90, 180]``.

    Returns
    -------
    (K,) ndarray, deg, ascending
    """
    (team,) = _team_indices(result, [team])
    k = _index(result, k)
    uavs = np.flatnonzero(result.team_of_uav == team)
    d = result.positions[k, uavs] - result.emitters[team]
    bearings = np.sort(np.mod(np.degrees(np.arctan2(d[:, 1], d[:, 0])), 360.0))
    if bearings.size < 2:
        return np.array([360.0])
    gaps = np.diff(np.append(bearings, bearings[0] + 360.0))
    return np.sort(gaps)


def closest_approach(result, teams: tuple[int, int] | None = None) -> dict:
    """The closest two UAVs of different teams ever came (at the same time index).

    Parameters
    ----------
    result : SimulationResult
    teams : (int, int), optional
        The two teams to compare; default every pair of different teams.

    Returns
    -------
    dict
        ``k`` (time index), ``uavs`` (the two UAV indices), ``distance`` (m),
        ``midpoint`` ((2,) m). ``distance`` is ``inf`` when there is only one team.
    """
    team_of = result.team_of_uav
    if teams is not None:
        a, b = _team_indices(result, list(teams))
        if a == b:
            raise ValueError(f"teams must name two different teams, got {teams!r}")
        keep = (team_of == a) | (team_of == b)
    else:
        keep = np.ones(team_of.shape, dtype=bool)
    P = result.positions  # (T, U, 2)
    D = np.linalg.norm(P[:, :, None, :] - P[:, None, :, :], axis=-1)  # (T, U, U)
    other = (team_of[:, None] != team_of[None, :]) & keep[:, None] & keep[None, :]
    D = np.where(other[None], D, np.inf)
    flat = int(np.argmin(D))
    k, u, v = np.unravel_index(flat, D.shape)
    dist = float(D[k, u, v])
    return {
        "k": int(k),
        "uavs": (int(min(u, v)), int(max(u, v))),
        "distance": dist,
        "midpoint": 0.5 * (P[k, u] + P[k, v]),
    }


# --------------------------------------------------------------------------------------------
# maps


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
    (eq. 19) with a diamond at the centre. Legend entries of things outside ``zoom`` are left out.
    """
    scenario = _scenario_of(result, scenario)
    idx = _indices(result, steps)
    k_first, k_last = int(idx[0]), int(idx[-1])
    team_ids = _team_indices(result, teams)
    z = None
    if zoom is not None:
        z = np.array(zoom, dtype=float)
        if z.shape != (4,) or not np.all(np.isfinite(z)) or not (z[0] < z[1] and z[2] < z[3]):
            raise ValueError(f"zoom must be (x0, x1, y0, y1) km with x0 < x1 and y0 < y1, got {zoom!r}")
    ax = _map_axes(ax)
    dt = float(scenario.dt)

    def visible(points_km, radius_km=0.0) -> bool:
        """Whether any of these points (or discs) reaches into the zoom window."""
        if z is None:
            return True
        p = np.reshape(points_km, (-1, 2))
        return bool(np.any((p[:, 0] + radius_km >= z[0]) & (p[:, 0] - radius_km <= z[1]) & (p[:, 1] + radius_km >= z[2]) & (p[:, 1] - radius_km <= z[3])))

    entries: list[tuple[object, str]] = []

    # threats: grey discs of radius kappa, a marker at the centre
    centers, kappas = scenario.threat_centers / KM, scenario.threat_kappas / KM
    for c, kappa in zip(centers, kappas):
        ax.add_patch(Circle(c, kappa, facecolor=THREAT_FACE, edgecolor=THREAT_EDGE, alpha=0.6, lw=1.0, zorder=1))
    if len(centers):
        ax.plot(centers[:, 0], centers[:, 1], THREAT_MARKER, color=THREAT_EDGE, markersize=7, linestyle="none", zorder=2)
    threats_seen = len(centers) and any(visible(c, kappa) for c, kappa in zip(centers, kappas))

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
            if kind not in kinds_shown and visible(xy[-1]):
                kinds_shown.append(kind)
        entries.append((Line2D([], [], color=color, lw=1.5), f"{_team_label(scenario, i)} path"))
        s_km = result.emitters[i] / KM
        emitters.append(s_km)
        ax.plot(*s_km, **EMITTER_STYLE)
        if show_bearings:
            for u in uavs:
                p_km = result.positions[k_last, u] / KM
                ax.plot([s_km[0], p_km[0]], [s_km[1], p_km[1]], ":", color="0.25", lw=1.0, zorder=4)

    if visible(starts):
        label = "start" if k_first == 0 else f"start of window (t = {k_first * dt:.0f} s)"
        entries.append((Line2D([], [], marker=START_MARKER, color="0.3", linestyle="none", markersize=7, mew=1.5), label))
    for kind in SENSOR_STYLE:
        if kind in kinds_shown:
            st = SENSOR_STYLE[kind]
            entries.append(
                (
                    Line2D([], [], marker=st["marker"], mfc=st["color"], mec="k", linestyle="none", markersize=9),
                    f"UAV at t = {k_last * dt:.0f} s, {st['label']}",
                )
            )
    if visible(emitters):
        entries.append((Line2D([], [], **{**EMITTER_STYLE, "zorder": None}), "true emitter"))
    if show_bearings:
        entries.append((Line2D([], [], linestyle=":", color="0.25", lw=1.0), f"emitter to UAV at t = {k_last * dt:.0f} s"))

    if show_estimates or show_ellipses:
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
                ax.add_patch(
                    Circle(est, scenario.teams[i].hard_radius / KM, fill=False, linestyle="--", edgecolor=color, lw=1.2, zorder=2)
                )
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
        if show_estimates and visible(estimates[team_ids]):
            entries.append(
                (Line2D([], [], marker=ESTIMATE_MARKER, color="0.3", linestyle="none", markersize=11, mew=2.0), f"estimate at t = {k_last * dt:.0f} s")
            )
        if show_estimates and any(visible(estimates[i], r) for i, r in zip(team_ids, radii)):
            entries.append((Line2D([], [], linestyle="--", color="0.3", lw=1.2), "hard radius $d$ around estimate"))
        if ellipses and visible(estimates[list(ellipses)]):
            entries.append(
                (
                    Patch(facecolor="0.5", edgecolor="0.3", alpha=0.5),
                    rf"1$\sigma$ error ellipse (CRLB) {_superscript_power(ellipse_scale)}"
                    if ellipse_scale != 1.0
                    else r"1$\sigma$ error ellipse (CRLB, true size)",
                )
            )
    if threats_seen:
        entries.append(
            (
                (
                    Patch(facecolor=THREAT_FACE, edgecolor=THREAT_EDGE, alpha=0.6),
                    Line2D([], [], marker=THREAT_MARKER, color=THREAT_EDGE, linestyle="none", markersize=7),
                ),
                r"threat, radius $\kappa$",
            )
        )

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
        handles, labels = [h for h, _ in entries], [l for _, l in entries]
        if isinstance(legend, str):
            ax.legend(handles, labels, loc=legend, fontsize="small", framealpha=0.9)
        else:
            ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize="small")
    return ax


# --------------------------------------------------------------------------------------------
# metrics and allocation


def _positive(y: np.ndarray) -> np.ndarray:
    y = np.array(y, dtype=float)
    y[~(np.isfinite(y) & (y > 0))] = np.nan
    return y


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
    emitter (NOTES.md); the squared error ``||s_hat - s||^2`` is of one run, so the bound
    ``tr CRLB`` (dashed in its panel) holds for its mean, not for every sample.
    """
    if isinstance(metrics, str) or not metrics or any(m not in METRICS for m in metrics):
        raise ValueError(f"metrics must be a non-empty sequence of {tuple(METRICS)}, got {metrics!r}")
    if axes is None:
        _, axes = plt.subplots(len(metrics), 1, figsize=(8.0, 1.0 + 2.4 * len(metrics)), sharex=True, layout="constrained", squeeze=False)
    axes = np.asarray(axes, dtype=object).ravel()
    if axes.size != len(metrics):
        raise ValueError(f"axes must hold {len(metrics)} Axes, one per metric {tuple(metrics)}, got {axes.size}")
    team_ids = _team_indices(result, teams)
    scenario = result.scenario
    t = np.arange(result.positions.shape[0]) * _dt(result)
    for a, metric in zip(axes, metrics):
        ylabel, title, field = METRICS[metric]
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
    scenario = result.scenario
    if teams is None and scenario is not None:
        dynamic = [i for i, team in enumerate(scenario.teams) if getattr(team, "is_dynamic", False)]
        teams = dynamic or None
    team_ids = _team_indices(result, teams)
    if ax is None:
        n_rows = int(sum(np.sum(result.team_of_uav == i) for i in team_ids))
        _, ax = plt.subplots(figsize=(9.0, 1.0 + 0.45 * n_rows), layout="constrained")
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


# --------------------------------------------------------------------------------------------
# comparison and animation


def plot_comparison(results: Mapping[str, object], *, scenario=None, teams=None, steps=None) -> Figure:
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

    Returns
    -------
    Figure
        Top row: one map per run; bottom: ``A_1sigma`` over time, colour per team, line style
        per run.
    """
    if not isinstance(results, Mapping) or not results:
        raise ValueError("results must be a non-empty dict of name -> SimulationResult")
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
        map_axes[c].set_title(name)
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
    area_ax.set_yscale("log")
    area_ax.set_xlabel("time (s)")
    area_ax.set_ylabel(r"$A_{1\sigma}$ (m$^2$)")
    area_ax.set_title(r"error-ellipse area $\pi/\sqrt{\det \Phi}$ (cumulative FIM at the truth)", fontsize="medium")
    area_ax.grid(True, alpha=0.3)
    area_ax.legend(fontsize="small", loc="upper right", ncol=max(1, n))
    return fig


def _extent(result, scenario, team_ids) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) km enclosing paths, emitters, hard radii and threat discs, with a margin."""
    uavs = np.isin(result.team_of_uav, team_ids)
    pts = [result.positions[:, uavs].reshape(-1, 2)]
    for i in team_ids:
        r = scenario.teams[i].hard_radius
        pts.append(result.emitters[i] + np.array([[-r, -r], [r, r]]))
    for c, kappa in zip(scenario.threat_centers, scenario.threat_kappas):
        pts.append(c + np.array([[-kappa, -kappa], [kappa, kappa]]))
    pts = np.concatenate(pts) / KM
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.04 * max(hi - lo)
    return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad


def animate_trajectories(
    result, path, *, frames: int = 60, fps: int = 15, scenario=None, teams=None, dpi: int = 80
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

    Returns
    -------
    Path

    Notes
    -----
    Error ellipses are left out: at a magnification that fits the final ellipse the early
    ones would cover the whole map. Hard-radius circles follow the current estimates.
    """
    from matplotlib.animation import PillowWriter

    scenario = _scenario_of(result, scenario)
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise ValueError(f"frames must be an integer >= 1, got {frames!r}")
    if isinstance(fps, bool) or not isinstance(fps, (int, np.integer, float)) or not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"path must end in .gif, got {str(path)!r}")
    team_ids = _team_indices(result, teams)
    n = result.positions.shape[0]
    ks = np.unique(np.linspace(0, n - 1, min(int(frames), n)).round().astype(int))
    zoom = _extent(result, scenario, team_ids)
    dt = float(scenario.dt)

    fig = plt.figure(figsize=(7.6, 6.0))
    ax = fig.add_axes((0.09, 0.09, 0.6, 0.83))  # the legend goes right of the axes
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_path(path) as tmp:
            writer = PillowWriter(fps=fps)
            with writer.saving(fig, str(tmp), dpi):
                for k in ks:
                    ax.clear()
                    plot_trajectories(
                        result, ax, scenario=scenario, steps=int(k), teams=team_ids, show_ellipses=False, zoom=zoom
                    )
                    ax.set_title(f"t = {k * dt:.0f} s (step {k} of {n - 1})")
                    writer.grab_frame()
    finally:
        plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# files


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
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, dpi=dpi, **savefig_kwargs)
    finally:
        if close:
            plt.close(fig)
    return path
