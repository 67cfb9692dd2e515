"""Myopic against horizon mode: where look-ahead matters, and on the paper's scenarios.

Runs the paper's myopic steering and the receding-horizon planner (fatrop, H = 20 nodes
spanning 80 s) with the same measurement-noise seed, by default on the look-ahead scenarios
(``lookahead_bunched``, ``lookahead_pocket``, ``lookahead_threat``; README, "Where look-ahead
matters"), with ``--only`` on any shipped scenario (the paper's ``fig1a_sc_sc``,
``fig1d_tdoa_aoa``, ``fig1e_mixed``, ``fig2_dynamic``, ...). Prints per scenario and team:
the time for ``A_1sigma`` to fall to 1e-3 and to 1e-4 m^2 in both modes and the horizon's gain
(the share of the myopic time it saves; ``planner.studies.comparison.target_gains``); then
the figures of merit (final RMSE, mean log det of the information, closest approach to a
threat and to any other UAV) and per mode the planning times. Writes ``compare_<scenario>.png``
per scenario: the trajectories side by side and ``A_1sigma`` over time for both modes, the
crossings marked; and each run's ``result.npz``/``result.json`` in ``<scenario>/<mode>/``.

Run ``python examples/compare_modes.py --steps 2000 --out out/compare`` (the three look-ahead
scenarios, a few minutes on two cores: the horizon takes some 20-60 ms a step), or
``--only fig1a_sc_sc fig1e_mixed --steps 3000`` for the paper's. ``--steps 300`` is a quick
look (too short for ``A_1sigma`` to reach 1e-4 m^2: the table then says ``never``).
``--guide`` flies the horizon's far-out teams by the mission guide (``guide=True``; the
scenarios with no-fly zones or hard threat circles run without it, and say so).
"""

# %%
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from planner import RecedingHorizonPlanner, load_scenario, simulate
from planner.plotting import plot_comparison, save_figure
from planner.steering.guide import unsupported
from planner.studies.comparison import (
    DEFAULT_TARGET_AREA,
    TARGET_AREAS,
    compare_results,
    format_gains,
    format_table,
    planning_times,
    target_gains,
)

SCENARIOS = Path(__file__).resolve().parent / "scenarios"
LOOKAHEAD = ("lookahead_bunched", "lookahead_pocket", "lookahead_threat")
NAMES = tuple(sorted(p.stem for p in SCENARIOS.glob("*.toml")))
DEFAULT_STEPS = 2000


# %%
def compare(name: str, steps: int, seed: int, horizon: int, target_area: float, out_dir: Path, guide: bool = False) -> dict:
    """Both modes on one scenario: ``{"rows": [TeamComparison, ...], "gains": [TargetGain, ...]}``.

    ``guide``: the horizon flies far-out teams by the mission guide where the scenario allows it.
    """
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    planner = None
    if guide and unsupported(scenario):
        print(f"{name}: the guide plans no {' or '.join(unsupported(scenario))}: the horizon runs without it")
    elif guide:
        planner = RecedingHorizonPlanner(scenario, horizon=horizon, guide=True)
    results = {}
    for mode in ("myopic", "horizon"):
        t0 = time.perf_counter()
        results[mode] = simulate(scenario, steps=steps, mode=mode, seed=seed, horizon=horizon, planner=planner if mode == "horizon" else None)
        print(f"{name}: {mode} {steps} steps in {time.perf_counter() - t0:.1f} s")
        results[mode].save(out_dir / name / mode)
    rows = compare_results(results, target_area)
    gains = target_gains(results, TARGET_AREAS)
    names = [team.name or f"team {i + 1}" for i, team in enumerate(scenario.teams)]
    print(f"\n{name} (seed {seed}, {steps} steps, H = {horizon})")
    print(format_gains(gains, names))
    print()
    print(format_table(rows, names, target_area, planning=planning_times(results)))
    print()
    save_figure(plot_comparison(results), out_dir / f"compare_{name}.png")
    return {"rows": rows, "gains": gains}


# %%
def main(show: bool = True, steps: int = DEFAULT_STEPS, out_dir="out/compare", seed: int = 0, horizon: int = 20,
         target_area: float = DEFAULT_TARGET_AREA, names=LOOKAHEAD, guide: bool = False) -> dict:
    """Run every scenario in both modes; return ``{scenario: {"rows": [...], "gains": [...]}}``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    table = {name: compare(name, steps, seed, horizon, target_area, out_dir, guide) for name in names}
    gains = [g for entry in table.values() for g in entry["gains"]]
    for level in TARGET_AREAS:
        mine = [g for g in gains if g.target_area_m2 == level]
        reached = [g for g in mine if math.isfinite(g.base_s) or math.isfinite(g.other_s)]
        sooner = [g for g in reached if g.gain > 0]
        later = [g for g in reached if not g.no_later]
        print(f"A_1sigma <= {level:g} m^2: reached by either mode for {len(reached)} of {len(mine)} teams; "
              f"the horizon sooner for {len(sooner)}, later for {len(later)}")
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
    parser.add_argument("--target-area", type=float, default=DEFAULT_TARGET_AREA,
                        help="the A_1sigma level of the figures-of-merit table (the gains table has 1e-3 and 1e-4 m^2)")
    parser.add_argument("--only", nargs="*", default=list(LOOKAHEAD), choices=NAMES, help="scenarios (default: the look-ahead ones)")
    parser.add_argument("--guide", action="store_true", help="the horizon flies far-out teams by the mission guide (where allowed)")
    args = parser.parse_args()
    main(show=False, steps=args.steps, out_dir=args.out, seed=args.seed, horizon=args.horizon,
         target_area=args.target_area, names=tuple(args.only), guide=args.guide)
