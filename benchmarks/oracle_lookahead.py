"""How much sooner than the myopic step can a team reach a level at all? The open-loop optimum with the emitter known (a report, not a test).

For every team of a scenario (``lookahead_bunched`` by default) and each level of
:data:`planner.studies.comparison.TARGET_AREAS`: the first step at which the best open-loop
flight with the *true* emitter known (:func:`planner.studies.oracle.earliest_time`, blocks of
10 s, three starts per flight) reaches the level, beside the myopic and horizon times of
``benchmarks/results_lookahead.json`` (seed 0, 2000 steps) and the gains they leave. It is a
local optimum, not a bound (``planner/studies/oracle.py``), but it knows the emitter from the
first second, which no planner does. Writes ``benchmarks/results_oracle.json``.

Usage::

    .venv/bin/python benchmarks/oracle_lookahead.py [--scenario lookahead_bunched] [--levels 1e-3]
    .venv/bin/python benchmarks/oracle_lookahead.py --levels 1e-4 --teams 2 --spreads 20 --between 1420 1640
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
if str(HERE.parent) not in sys.path:  # run from a checkout without installing
    sys.path.insert(1, str(HERE.parent))

from _common import SCENARIOS, atomic_write_json, lookahead_time, machine_info  # noqa: E402


def draw(scenario, rows, path: Path, block: int, spreads) -> None:
    """Each team's optimum flight to its first row's level beside the myopic and horizon flights to the same step; ``A_1sigma`` of all three."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from planner import simulate
    from planner.closed_loop.recorder import info_stats
    from planner.studies.oracle import flight_information, open_loop_optimum

    firsts = {r["team"]: r for r in rows[::-1] if r["optimum_s"] is not None}
    steps = max(r["optimum_s"] for r in firsts.values()) if firsts else 0
    if not steps:
        return
    runs = {mode: simulate(scenario, steps=steps, mode=mode, seed=0) for mode in ("myopic", "horizon")}
    fig, axes = plt.subplots(2, len(scenario.teams), figsize=(6.5 * len(scenario.teams), 11), squeeze=False)
    for i, team in enumerate(scenario.teams):
        row = firsts.get(i + 1)
        if row is None:
            continue
        n = row["optimum_s"]
        best = open_loop_optimum(scenario, i, n, block=block, spreads_deg=spreads)
        ax, ax_a = axes[0, i], axes[1, i]
        uavs = scenario.team_slices[i]
        for mode, style in (("myopic", "C0"), ("horizon", "C3")):
            P = np.asarray(runs[mode].positions)[: n + 1, uavs] / 1e3
            for j in range(P.shape[1]):
                ax.plot(P[:, j, 0], P[:, j, 1], color=style, lw=0.8, label=mode if j == 0 else None)
            ax_a.semilogy(np.arange(n + 1), np.asarray(runs[mode].area_1sigma)[: n + 1, i], color=style, label=mode)
        for j in range(best.positions.shape[1]):
            ax.plot(best.positions[:, j, 0] / 1e3, best.positions[:, j, 1] / 1e3, "k", lw=1.2, label="open-loop optimum" if j == 0 else None)
        gathered = np.cumsum([flight_information(best.positions[k : k + 1], team.sensors, team.emitter, scenario.noise) for k in range(n + 1)], axis=0)
        ax_a.semilogy(np.arange(n + 1), [info_stats(F)[0] for F in gathered], "k", label="open-loop optimum")
        circle = np.linspace(0, 2 * np.pi, 200)
        ex, ey = np.asarray(team.emitter) / 1e3
        ax.plot(ex + team.hard_radius / 1e3 * np.cos(circle), ey + team.hard_radius / 1e3 * np.sin(circle), "g--", lw=0.8, label="hard circle")
        ax.plot(ex, ey, "g*", ms=10)
        ax.set_aspect("equal")
        ax.set_title(f"{team.name}: flights to {n} s (where the optimum reaches {row['level_m2']:g} m$^2$)")
        ax.set_xlabel("x (km)")
        ax.set_ylabel("y (km)")
        ax.legend(loc="best", fontsize=8)
        ax_a.axhline(row["level_m2"], color="grey", lw=0.8, ls=":")
        ax_a.set_ylim(row["level_m2"] / 5, 1e2)
        ax_a.set_xlabel("time (s)")
        ax_a.set_ylabel("A_1sigma at the true emitter (m$^2$)")
        ax_a.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{scenario.name}: the best open-loop flight with the emitter known (benchmarks/oracle_lookahead.py)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    from planner import load_scenario
    from planner.studies.comparison import TARGET_AREAS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="lookahead_bunched")
    parser.add_argument("--levels", type=float, nargs="+", default=list(TARGET_AREAS))
    parser.add_argument("--block", type=int, default=10)
    parser.add_argument("--spreads", type=float, nargs="+", default=[10.0, 20.0, 40.0], help="the starts' fans, deg")
    parser.add_argument("--low", type=float, default=0.5, help="the bisection's first flight, as a share of the myopic time")
    parser.add_argument("--high-from", choices=("myopic", "horizon"), default="myopic", help="the bisection's last flight: that mode's time")
    parser.add_argument("--teams", type=int, nargs="+", default=None, metavar="T", help="only these teams (1-based; default: all)")
    parser.add_argument("--between", type=int, nargs=2, default=None, metavar=("LOW_S", "HIGH_S"),
                        help="bisect between these flight lengths (s) instead of --low and --high-from")
    parser.add_argument("--figure", type=Path, default=None,
                        help="also draw the optimum's flights to the first level beside both modes' (seed 0) into this PNG")
    parser.add_argument("--out", type=Path, default=HERE / "results_oracle.json")
    parser.add_argument("--figure-only", action="store_true", help="draw --figure from the rows already in --out")
    args = parser.parse_args(argv)
    scenario = load_scenario(SCENARIOS / f"{args.scenario}.toml")
    if args.teams is not None and not all(1 <= t <= len(scenario.teams) for t in args.teams):
        parser.error(f"--teams: {args.scenario} has teams 1..{len(scenario.teams)}")
    if args.between is not None and not 0 < args.between[0] < args.between[1]:
        parser.error("--between LOW_S HIGH_S needs 0 < LOW_S < HIGH_S")
    if args.figure_only:
        if args.figure is None:
            parser.error("--figure-only needs --figure")
        draw(scenario, json.loads(args.out.read_text())["rows"], args.figure, args.block, tuple(args.spreads))
        print(f"wrote {args.figure}")
        return 0
    runs = json.loads((HERE / "results_lookahead.json").read_text()).get("runs", [])
    rows, t_start = [], time.perf_counter()
    run_rows(args, scenario, runs, rows, t_start)
    print(f"\nwrote {args.out}")
    if args.figure is not None:
        draw(scenario, rows, args.figure, args.block, tuple(args.spreads))
        print(f"wrote {args.figure}")
    return 0


def run_rows(args, scenario, runs, rows, t_start) -> None:
    import math

    from planner.studies.oracle import earliest_time

    print("| team | A_1sigma (m^2) | myopic (s) | horizon (s) | open-loop optimum (s) | horizon's gain | optimum's gain |")
    print("|---|---|---|---|---|---|---|")
    teams = range(len(scenario.teams)) if args.teams is None else [t - 1 for t in args.teams]
    for i in teams:
        for level in args.levels:
            tm, th = (lookahead_time(runs, args.scenario, mode, i, level) for mode in ("myopic", "horizon"))
            high = {"myopic": tm, "horizon": th}[args.high_from]
            high = int(high) if high is not None else 2000
            low = int(args.low * (tm or high))
            if args.between is not None:
                low, high = args.between
            t0 = time.perf_counter()
            t_opt, seen = earliest_time(scenario, i, level, low=low, high=high, block=args.block, spreads_deg=tuple(args.spreads))
            gain = lambda t: None if t is None or tm is None else round(100.0 * (tm - t) / tm, 2)  # noqa: E731
            rows.append({"team": i + 1, "level_m2": level, "myopic_s": tm, "horizon_s": th, "optimum_s": t_opt,
                         "horizon_gain_pct": gain(th), "optimum_gain_pct": gain(t_opt),
                         "flights": {str(k): (v if math.isfinite(v) else None) for k, v in sorted(seen.items())}, "elapsed_s": round(time.perf_counter() - t0, 1)})
            fmt = lambda g: "-" if g is None else f"{g:.1f} %"  # noqa: E731
            print(f"| {i + 1} | {level:g} | {tm} | {th} | {t_opt if t_opt is not None else f'> {high}'} | {fmt(gain(th))} | "
                  f"{fmt(gain(t_opt))} |", flush=True)
            write(args, rows, t_start)  # after every row: a long run loses nothing


def write(args, rows, t_start) -> None:
    atomic_write_json(args.out, {"format": "uavplan-oracle-lookahead", "format_version": 1, "scenario": args.scenario,
                                 "block": args.block, "spreads_deg": args.spreads, "machine": {**machine_info(), "command": " ".join(["python", *sys.argv])},
                                 "rows": rows, "elapsed_s": round(time.perf_counter() - t_start, 1)})


if __name__ == "__main__":
    raise SystemExit(main())
