"""Paper Fig. 1: how close the paths come to the three ground threats.

The paper (Section VI) avoids three ground threats by the soft factors of eq. (19) with
``kappa = 500, 500, 2000 m`` but gives neither their positions nor the start positions. The
shipped scenarios (``examples/scenarios``) place them where the UAV paths pass in runs
without threats, so that each one bends the paths near it. This runs the four scenarios
(myopic) and prints, per scenario and threat, the closest approach of any UAV over kappa: the
factor ``1 - exp(-r / kappa)`` is 0.63 at one kappa, 0.86 at two and 0.95 at three, so a
threat met at many kappa never shaped a path.

Writes ``threats.png`` (the four maps side by side). With several seeds the table gives the
smallest and largest closest approach over the seeds.

Run ``python examples/paper_threats.py --steps 4000 --out out/paper_threats``.
"""

# %%
from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib.pyplot as plt

from planner import load_scenario, simulate
from planner.plotting import plot_trajectories, save_figure, threat_clearances

SCENARIOS = Path(__file__).resolve().parent / "scenarios"
NAMES = ("fig1a_sc_sc", "fig1d_tdoa_aoa", "fig1e_mixed", "fig2_dynamic")
# The threats lie on the approach (the UAVs pass them within the first 1000 s); 4000 steps
# also covers the circling, which stays far from them.
DEFAULT_STEPS = 4000


# %% Runs and the table
def clearance_table(steps: int = DEFAULT_STEPS, seeds=(0,), names=NAMES) -> tuple[list[dict], dict]:
    """Closest approach to every threat of every scenario, over ``seeds``.

    Returns
    -------
    rows : list of dict
        One per scenario and threat: ``scenario``, ``threat`` (1-based), ``center`` (m),
        ``kappa`` (m), ``ratio_min``, ``ratio_max`` (closest approach over kappa, over the
        seeds), ``distance`` (m), ``uav`` (1-based across teams), ``team`` (1-based) and
        ``t`` (s) of the first seed.
    results : dict
        scenario -> the run of the first seed.
    """
    rows, results = [], {}
    for name in names:
        scenario = load_scenario(SCENARIOS / f"{name}.toml").replace(min_separation=0.0)  # paper mode: soft factors alone
        per_seed = []
        for seed in seeds:
            t0 = time.perf_counter()
            result = simulate(scenario, steps=steps, mode="myopic", seed=seed)
            print(f"{name}, seed {seed}: {steps} steps in {time.perf_counter() - t0:.1f} s", flush=True)
            per_seed.append(threat_clearances(result))
            results.setdefault(name, result)
        for j, threat in enumerate(scenario.threats):
            first = per_seed[0][j]
            ratios = [c[j]["ratio"] for c in per_seed]
            rows.append(
                {
                    "scenario": name, "threat": j + 1, "center": tuple(float(x) for x in threat.center),
                    "kappa": float(threat.kappa), "ratio_min": min(ratios), "ratio_max": max(ratios),
                    "distance": first["distance"], "uav": first["uav"] + 1, "team": first["team"] + 1,
                    "t": first["k"] * scenario.dt,
                }
            )
    return rows, results


def markdown(rows: list[dict], n_seeds: int = 1) -> str:
    """The table as Markdown (the README's)."""
    many = n_seeds > 1
    head = "| scenario | threat | centre (km) | kappa (m) | closest (m) | closest / kappa | by UAV (team) | at t (s) |"
    if many:
        head += f" closest / kappa, {n_seeds} seeds |"
    lines = [head, "|" + "---|" * (9 if many else 8)]
    for r in rows:
        line = (
            f"| {r['scenario']} | {r['threat']} | [{r['center'][0] / 1e3:g}, {r['center'][1] / 1e3:g}] | {r['kappa']:.0f} | "
            f"{r['distance']:.0f} | {r['distance'] / r['kappa']:.2f} | "
            f"{r['uav']} ({r['team']}) | {r['t']:.0f} |"
        )
        if many:
            line += f" {r['ratio_min']:.2f}-{r['ratio_max']:.2f} |"
        lines.append(line)
    return "\n".join(lines)


# %% The maps
def maps(results: dict):
    fig, axes = plt.subplots(2, 2, figsize=(13.0, 12.0), layout="constrained", squeeze=False)
    for ax, (name, result) in zip(axes.ravel(), results.items()):
        plot_trajectories(result, ax, legend=False, show_ellipses=False)
        for j, c in enumerate(threat_clearances(result)):
            x, y = result.scenario.threats[j].center / 1e3
            ax.annotate(f"{j + 1}: {c['ratio']:.1f} $\\kappa$", (x, y), xytext=(6, 6), textcoords="offset points", fontsize="small")
        ax.set_title(f"{name}: closest approach to each threat over kappa")
    for ax in axes.ravel()[len(results):]:
        ax.set_visible(False)
    return fig


# %%
def main(show: bool = True, steps: int = DEFAULT_STEPS, out_dir="out/paper_threats", seeds=(0,)) -> dict:
    """Run the shipped scenarios, print the clearance table, write ``threats.png``.

    Returns
    -------
    dict
        ``rows`` (see :func:`clearance_table`), ``table`` (Markdown), ``files``, ``results``.
    """
    seeds = tuple(seeds)
    rows, results = clearance_table(steps, seeds)
    table = markdown(rows, len(seeds))
    print(f"\nclosest approach of any UAV to each threat ({steps} steps, myopic, seed{'s' if len(seeds) > 1 else ''} "
          f"{', '.join(str(s) for s in seeds)})\n")
    print(table)
    files = [save_figure(maps(results), Path(out_dir) / "threats.png", close=not show)]
    for path in files:
        print(f"wrote {path}")
    if show:
        plt.show()
    return {"rows": rows, "table": table, "files": files, "results": results}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"planning steps per run (default {DEFAULT_STEPS})")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="measurement-noise seeds (default 0)")
    parser.add_argument("--out", default="out/paper_threats", help="output directory (default out/paper_threats)")
    parser.add_argument("--no-show", action="store_true", help="only write the files, open no window")
    args = parser.parse_args()
    main(show=not args.no_show, steps=args.steps, out_dir=args.out, seeds=args.seeds)
