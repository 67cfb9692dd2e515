"""Paper Fig. 2: joint path optimization and dynamic sensor allocation.

Reproduces Fig. 2 of Dogancay, Hmam, Drake and Finn, "Centralized path planning for UAVs with a
heterogeneous mix of sensors" (Section VI) with ``examples/scenarios/fig2_dynamic.toml``: both
teams choose at every step, by eq. (21), the permissible sensor combination of Table I that
maximizes the determinant of the next step's Fisher information (``sigma_S = 5e-8 s``, the
other parameters as in Fig. 1).

Writes ``fig2.png``: the sensor each UAV reported over time (per team), the squared
estimation error (the paper's MSE, here of one run, with the CRLB trace dashed) and the
error-ellipse area ``A_1sigma``, on log axes; dashed vertical lines in the team's colour
mark its changes of combination. The paper notes that the error jumps at these changes while
``A_1sigma`` keeps falling (the ellipse's axes turn). Also writes ``fig2_paths.png``, the map of the run.

Run ``python examples/paper_fig2.py --steps 4000 --out out/paper_fig2``.
"""

# %%
from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib.pyplot as plt

from planner import load_scenario, simulate
from planner.plotting import plot_allocation, plot_metrics, plot_trajectories, save_figure

SCENARIO = Path(__file__).resolve().parent / "scenarios" / "fig2_dynamic.toml"
# Long enough for both teams to reach their hard radii (about 1100-1300 s) and settle.
DEFAULT_STEPS = 4000


def combination_changes(result, team: int) -> list[tuple[int, tuple[str, ...]]]:
    """``[(k, kinds), ...]``: the index where each of a team's combinations starts."""
    rows = [tuple(str(s) for s in row) for row in result.sensors[:, result.team_of_uav == team]]
    return [(k, rows[k]) for k in range(len(rows)) if k == 0 or rows[k] != rows[k - 1]]


# %% The figure: allocation, squared error, A_1sigma on one time axis
def figure_2(result):
    n_rows = result.positions.shape[1]
    fig, axes = plt.subplots(
        3, 1, figsize=(9.5, 9.0), sharex=True, layout="constrained", height_ratios=(0.25 * n_rows, 2.0, 2.0)
    )
    plot_allocation(result, axes[0])
    plot_metrics(result, axes[1:], metrics=("squared_error", "area_1sigma"), mark_switches=True)
    axes[0].set_title("Fig. 2: dynamic sensor allocation (eq. 21); sensor reported by each UAV")
    axes[0].set_xlabel("")  # the time axis is shared with the panels below
    return fig


# %%
def main(show: bool = True, steps: int = DEFAULT_STEPS, out_dir="out/paper_fig2", seed: int = 0) -> dict:
    """Run the dynamic-allocation scenario (myopic), write ``fig2.png`` and ``fig2_paths.png``.

    Returns
    -------
    dict
        ``files`` (the PNG paths), ``changes`` (team -> list of (k, combination)) and ``result``.
    """
    out = Path(out_dir)
    scenario = load_scenario(SCENARIO)
    t0 = time.perf_counter()
    result = simulate(scenario, steps=steps, mode="myopic", seed=seed)
    print(f"fig2_dynamic: {steps} steps in {time.perf_counter() - t0:.1f} s")

    files = [save_figure(figure_2(result), out / "fig2.png", close=not show)]
    fig, ax = plt.subplots(figsize=(8.5, 7.0), layout="constrained")
    plot_trajectories(result, ax, show_bearings=True)
    ax.set_title("Fig. 2 scenario: paths with dynamic sensor allocation")
    files.append(save_figure(fig, out / "fig2_paths.png", close=not show))

    dt = scenario.dt
    changes = {}
    for i, team in enumerate(scenario.teams):
        changes[i] = combination_changes(result, i)
        history = ", ".join(f"t = {k * dt:.0f} s: {'/'.join(kinds)}" for k, kinds in changes[i])
        print(f"  {team.name or f'team {i + 1}'}: {history}")
        print(
            f"    final A_1sigma {result.area_1sigma[-1, i]:.3g} m^2, squared error "
            f"{result.squared_error[-1, i]:.3g} m^2, tr CRLB {result.crlb_trace[-1, i]:.3g} m^2"
        )
    for path in files:
        print(f"wrote {path}")
    if show:
        plt.show()
    return {"files": files, "changes": changes, "result": result}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"planning steps (default {DEFAULT_STEPS})")
    parser.add_argument("--out", default="out/paper_fig2", help="output directory (default out/paper_fig2)")
    parser.add_argument("--seed", type=int, default=0, help="measurement-noise seed (default 0)")
    parser.add_argument("--no-show", action="store_true", help="only write the files, open no window")
    args = parser.parse_args()
    main(show=not args.no_show, steps=args.steps, out_dir=args.out, seed=args.seed)
