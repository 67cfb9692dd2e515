"""Myopic against horizon mode on the paper's scenarios.

Runs the paper's myopic steering and the receding-horizon planner (IPOPT, H = 20 nodes
spanning 80 s) on Fig. 1(a), (d), (e) and the dynamic-allocation scenario of Fig. 2, with the
same measurement-noise seed, and prints per team: the time for ``A_1sigma`` to fall below a
target (1e-3 m^2 by default), the final RMSE, the mean log det of the information, the
closest approach to a threat and to any other UAV; and per mode the median planning time,
the first call (which builds the horizon NLP), the longest later call and IPOPT's own time.
Writes ``compare_<scenario>.png`` per scenario: the trajectories side by side and
``A_1sigma`` over time for both modes; and each run's ``result.npz``/``result.json`` in
``<scenario>/<mode>/``.

Run ``python examples/compare_modes.py --steps 3000 --out out/compare`` (about 10 minutes on
two cores; the horizon mode takes some 30-40 ms a step).
"""

# %%
from __future__ import annotations

import argparse
import time
from pathlib import Path

from planner import load_scenario, simulate
from planner.studies.comparison import DEFAULT_TARGET_AREA, compare_results, format_table, planning_times
from planner.plotting import plot_comparison, save_figure

SCENARIOS = Path(__file__).resolve().parent / "scenarios"
NAMES = ("fig1a_sc_sc", "fig1d_tdoa_aoa", "fig1e_mixed", "fig2_dynamic")
DEFAULT_STEPS = 3000


# %%
def compare(name: str, steps: int, seed: int, horizon: int, target_area: float, out_dir: Path) -> list:
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    results = {}
    for mode in ("myopic", "horizon"):
        t0 = time.perf_counter()
        results[mode] = simulate(scenario, steps=steps, mode=mode, seed=seed, horizon=horizon)
        print(f"{name}: {mode} {steps} steps in {time.perf_counter() - t0:.1f} s")
        results[mode].save(out_dir / name / mode)
    rows = compare_results(results, target_area)
    names = [team.name or f"team {i + 1}" for i, team in enumerate(scenario.teams)]
    print(f"\n{name} (seed {seed}, {steps} steps)")
    print(format_table(rows, names, target_area, planning=planning_times(results)))
    print()
    save_figure(plot_comparison(results), out_dir / f"compare_{name}.png")
    return rows


# %%
def main(show: bool = True, steps: int = DEFAULT_STEPS, out_dir="out/compare", seed: int = 0, horizon: int = 20,
         target_area: float = DEFAULT_TARGET_AREA, names=NAMES) -> dict:
    """Run every scenario in both modes; return ``{scenario: [TeamComparison, ...]}``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    table = {name: compare(name, steps, seed, horizon, target_area, out_dir) for name in names}
    wins = [(n, r.team) for n, rows in table.items() for r in rows if r.mode == "horizon"
            and r.time_to_target_s < next(m.time_to_target_s for m in rows if m.mode == "myopic" and m.team == r.team)]
    total = sum(1 for rows in table.values() for r in rows if r.mode == "horizon")
    print(f"horizon reached A_1sigma <= {target_area:g} m^2 sooner for {len(wins)} of {total} teams")
    if show:
        import matplotlib.pyplot as plt

        plt.show()
    return table


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    parser.add_argument("--out", default="out/compare")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--target-area", type=float, default=DEFAULT_TARGET_AREA)
    parser.add_argument("--only", nargs="*", default=list(NAMES), choices=NAMES)
    args = parser.parse_args()
    main(show=False, steps=args.steps, out_dir=args.out, seed=args.seed, horizon=args.horizon,
         target_area=args.target_area, names=tuple(args.only))
