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

from .comparison import plot_comparison
from .geometry import (
    angular_separations,
    auto_ellipse_scale,
    boundary_clearance_series,
    closest_approach,
    cumulative_fim,
    error_ellipse,
    mean_angular_separations,
    mean_bearings,
    separation_series,
    threat_clearances,
)
from .maps import animate_trajectories, plot_trajectories
from .montecarlo import plot_montecarlo
from .safety import plot_safety
from .series import METRICS, plot_allocation, plot_metrics
from .style import SENSOR_STYLE, TEAM_COLORS, save_figure, team_color

__all__ = [
    "SENSOR_STYLE",
    "TEAM_COLORS",
    "team_color",
    "plot_trajectories",
    "plot_metrics",
    "plot_allocation",
    "plot_comparison",
    "plot_montecarlo",
    "plot_safety",
    "separation_series",
    "boundary_clearance_series",
    "animate_trajectories",
    "save_figure",
    "cumulative_fim",
    "error_ellipse",
    "auto_ellipse_scale",
    "angular_separations",
    "closest_approach",
    "mean_bearings",
    "mean_angular_separations",
    "threat_clearances",
    "METRICS",
]
