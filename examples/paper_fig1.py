"""Paper Fig. 1: myopic paths of two UAV teams for four sensor mixes.

Reproduces the five panels of Fig. 1 of Dogancay, Hmam, Drake and Finn, "Centralized path
planning for UAVs with a heterogeneous mix of sensors" (Section VI), with the scenarios of
``examples/scenarios`` (paper parameters; the start and threat positions are our choice, the
paper gives none):

- ``fig1a.png``: both teams SC, SC, SC;
- ``fig1b.png``: close-up of (a) where UAVs of the two teams come closest (collision avoidance);
- ``fig1c.png``: team 2 circling its emitter on the hard radius over the last part of the run;
- ``fig1d.png``: team 1 TDOA, TDOA, TDOA; team 2 AOA, AOA, AOA;
- ``fig1e.png``: team 1 SC, SC, AOA; team 2 TDOA, TDOA, AOA.

It prints the angular separations of every team's UAVs around its emitter at the end of the
run and between their mean bearings over its last quarter (the geometry a team holds while
each UAV swings about its station on the keep-out loops; ``examples/paper_geometry.py``
measures both). The paper reports equiangular (120 degree) separation for SC and TDOA teams,
60 or 120 degrees for AOA teams, and perpendicular bearing lines for the mixed teams.

Run ``python examples/paper_fig1.py --steps 4000 --out out/paper_fig1``.
"""

# %%
from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from planner import load_scenario, simulate
from planner.plotting import (
    TEAM_COLORS,
    angular_separations,
    closest_approach,
    mean_angular_separations,
    plot_trajectories,
    save_figure,
)

SCENARIOS = Path(__file__).resolve().parent / "scenarios"
# The UAVs start about 40 km out at 30 m/s: they reach the hard radius after 1100-1300 steps
# and have settled on it a few hundred steps later; 4000 steps shows them circling for long.
DEFAULT_STEPS = 4000


def sensor_mix(scenario) -> str:
    """``"team 1: SC, SC, SC; team 2: ..."`` for a title."""
    return "; ".join(
        f"{team.name or f'team {i + 1}'}: {', '.join(team.sensors) if not team.is_dynamic else 'dynamic'}"
        for i, team in enumerate(scenario.teams)
    )


def separations(result, team: int, last_fraction: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Sorted angular gaps (deg) at the end, and those between the mean bearings over the last part of the run."""
    n = result.steps + 1
    first = min(n - 1, max(0, int(round(n * (1.0 - last_fraction)))))
    return angular_separations(result, team), mean_angular_separations(result, team, slice(first, None))


# %% Runs: one myopic closed-loop run per scenario


def run(name: str, steps: int, seed: int = 0):
    scenario = load_scenario(SCENARIOS / f"{name}.toml").replace(min_separation=0.0)  # paper mode: soft factors alone
    t0 = time.perf_counter()
    result = simulate(scenario, steps=steps, mode="myopic", seed=seed)
    print(f"{name}: {steps} steps in {time.perf_counter() - t0:.1f} s")
    return result


# %% Panels


def panel_map(result, title: str):
    """(a), (d), (e): the whole scene."""
    fig, ax = plt.subplots(figsize=(8.5, 7.0), layout="constrained")
    plot_trajectories(result, ax, show_bearings=True)
    ax.set_title(title)
    return fig


def panel_close_up(result, title: str, half_width_km: float = 2.0):
    """(b): paths up to the moment UAVs of different teams are closest, zoomed there."""
    near = closest_approach(result)
    k, (u, v), dist = near["k"], near["uavs"], near["distance"]
    cx, cy = near["midpoint"] / 1000.0
    w = max(half_width_km, 0.75 * dist / 1000.0)
    fig, ax = plt.subplots(figsize=(8.5, 7.0), layout="constrained")
    plot_trajectories(
        result,
        ax,
        steps=slice(0, k + 1),
        show_estimates=False,
        show_ellipses=False,
        zoom=(cx - w, cx + w, cy - w, cy + w),
    )
    # Where the UAVs went afterwards, thinner, so the avoidance manoeuvre can be read.
    dt = result.scenario.dt
    for uav, team in enumerate(result.team_of_uav):
        after = result.positions[k:, uav] / 1000.0
        ax.plot(after[:, 0], after[:, 1], ":", color=TEAM_COLORS[team % len(TEAM_COLORS)], lw=1.0, zorder=3)
    pu, pv = result.positions[k, u] / 1000.0, result.positions[k, v] / 1000.0
    ax.plot([pu[0], pv[0]], [pu[1], pv[1]], "-", color="k", lw=1.0, zorder=6)
    ax.annotate(
        f"closest approach between teams:\n{dist:.0f} m at t = {k * dt:.0f} s",
        xy=((pu[0] + pv[0]) / 2, (pu[1] + pv[1]) / 2),
        xytext=(0.03, 0.04),
        textcoords="axes fraction",
        fontsize="small",
        bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.9},
        arrowprops={"arrowstyle": "->", "color": "k", "lw": 0.8},
    )
    ax.set_title(title + f"\npaths up to t = {k * dt:.0f} s, dotted afterwards")
    return fig, near


def panel_circling(result, team: int, title: str, last_steps: int = 1000):
    """(c): one team's UAVs on the hard radius over the last ``last_steps`` steps."""
    scenario = result.scenario
    s = result.emitters[team] / 1000.0
    r = 1.3 * scenario.teams[team].hard_radius / 1000.0
    first = max(0, result.steps - last_steps)
    fig, ax = plt.subplots(figsize=(8.5, 7.0), layout="constrained")
    plot_trajectories(
        result, ax, steps=slice(first, None), teams=[team], show_bearings=True, zoom=(s[0] - r, s[0] + r, s[1] - r, s[1] + r)
    )
    gaps, mean_gaps = separations(result, team)
    ax.text(
        0.02,
        0.02,
        "angular gaps around the emitter (deg)\n"
        f"final: {', '.join(f'{g:.0f}' for g in gaps)}\n"
        f"of the mean bearings, last quarter: {', '.join(f'{g:.0f}' for g in mean_gaps)}",
        transform=ax.transAxes,
        fontsize="small",
        bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.9},
    )
    dt = scenario.dt
    ax.set_title(title + f"\nt = {first * dt:.0f} to {result.steps * dt:.0f} s")
    return fig


# %% Everything: run, draw, print the angular separations
def main(show: bool = True, steps: int = DEFAULT_STEPS, out_dir="out/paper_fig1", seed: int = 0) -> dict:
    """Run the three scenarios, write ``fig1a.png`` ... ``fig1e.png`` into ``out_dir``.

    Returns
    -------
    dict
        ``files`` (the PNG paths), ``separations`` (scenario -> team -> final sorted gaps,
        deg), ``closest_approach`` (of (a)) and ``results`` (scenario -> SimulationResult).
    """
    out = Path(out_dir)
    results = {name: run(name, steps, seed) for name in ("fig1a_sc_sc", "fig1d_tdoa_aoa", "fig1e_mixed")}
    a, d, e = results["fig1a_sc_sc"], results["fig1d_tdoa_aoa"], results["fig1e_mixed"]

    files = []
    fig = panel_map(a, f"Fig. 1(a): {sensor_mix(a.scenario)}")
    files.append(save_figure(fig, out / "fig1a.png", close=not show))
    fig, near = panel_close_up(a, "Fig. 1(b): close-up of (a) where the teams' paths cross")
    files.append(save_figure(fig, out / "fig1b.png", close=not show))
    fig = panel_circling(a, 1, f"Fig. 1(c): {a.scenario.teams[1].name or 'team 2'} circling its emitter", last_steps=max(1, steps // 4))
    files.append(save_figure(fig, out / "fig1c.png", close=not show))
    fig = panel_map(d, f"Fig. 1(d): {sensor_mix(d.scenario)}")
    files.append(save_figure(fig, out / "fig1d.png", close=not show))
    fig = panel_map(e, f"Fig. 1(e): {sensor_mix(e.scenario)}")
    files.append(save_figure(fig, out / "fig1e.png", close=not show))

    print("\nangular gaps between a team's UAVs around its true emitter (deg, sorted)")
    table = {}
    for name, result in results.items():
        table[name] = {}
        for i, team in enumerate(result.scenario.teams):
            gaps, mean_gaps = separations(result, i)
            table[name][i] = gaps
            print(
                f"  {name:15s} {team.name or f'team {i + 1}'} ({', '.join(team.sensors)}): "
                f"final {np.round(gaps).astype(int).tolist()}, "
                f"of the mean bearings over the last quarter {np.round(mean_gaps).astype(int).tolist()}"
            )
    print(f"closest approach between the teams in (a): {near['distance']:.0f} m at step {near['k']}")
    for path in files:
        print(f"wrote {path}")
    if show:
        plt.show()
    return {"files": files, "separations": table, "closest_approach": near, "results": results}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"planning steps per run (default {DEFAULT_STEPS})")
    parser.add_argument("--out", default="out/paper_fig1", help="output directory (default out/paper_fig1)")
    parser.add_argument("--seed", type=int, default=0, help="measurement-noise seed (default 0)")
    parser.add_argument("--no-show", action="store_true", help="only write the files, open no window")
    args = parser.parse_args()
    main(show=not args.no_show, steps=args.steps, out_dir=args.out, seed=args.seed)
