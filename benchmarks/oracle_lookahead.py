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

from _common import SCENARIOS, atomic_write_json, machine_info  # noqa: E402


def measured(runs, scenario: str, mode: str, team: int, level: float, steps: int = 2000):
    for r in runs:
        if (r["scenario"], r["seed"], r["mode"], r["steps"]) == (scenario, 0, mode, steps) and r["variant"] in ("", "today"):
            return r["time_to_area_s"][f"{level:g}"][team]
    return None


def main(argv=None) -> int:
    from planner import load_scenario
    from planner.studies.comparison import TARGET_AREAS
    from planner.studies.oracle import earliest_time

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="lookahead_bunched")
    parser.add_argument("--levels", type=float, nargs="+", default=list(TARGET_AREAS))
    parser.add_argument("--block", type=int, default=10)
    parser.add_argument("--out", type=Path, default=HERE / "results_oracle.json")
    args = parser.parse_args(argv)
    scenario = load_scenario(SCENARIOS / f"{args.scenario}.toml")
    runs = json.loads((HERE / "results_lookahead.json").read_text()).get("runs", [])
    rows, t_start = [], time.perf_counter()
    print("| team | A_1sigma (m^2) | myopic (s) | horizon (s) | open-loop optimum (s) | horizon's gain | optimum's gain |")
    print("|---|---|---|---|---|---|---|")
    for i in range(len(scenario.teams)):
        for level in args.levels:
            tm, th = measured(runs, args.scenario, "myopic", i, level), measured(runs, args.scenario, "horizon", i, level)
            high = int(tm) if tm is not None else 2000
            t0 = time.perf_counter()
            t_opt, seen = earliest_time(scenario, i, level, low=high // 2, high=high, block=args.block)
            gain = lambda t: None if t is None or tm is None else round(100.0 * (tm - t) / tm, 2)  # noqa: E731
            rows.append({"team": i + 1, "level_m2": level, "myopic_s": tm, "horizon_s": th, "optimum_s": t_opt,
                         "horizon_gain_pct": gain(th), "optimum_gain_pct": gain(t_opt),
                         "flights": {str(k): v for k, v in sorted(seen.items())}, "elapsed_s": round(time.perf_counter() - t0, 1)})
            fmt = lambda g: "-" if g is None else f"{g:.1f} %"  # noqa: E731
            print(f"| {i + 1} | {level:g} | {tm} | {th} | {t_opt if t_opt is not None else f'> {high}'} | {fmt(gain(th))} | "
                  f"{fmt(gain(t_opt))} |", flush=True)
    atomic_write_json(args.out, {"format": "uavplan-oracle-lookahead", "format_version": 1, "scenario": args.scenario,
                                 "block": args.block, "machine": {**machine_info(), "command": " ".join(["python", *sys.argv])},
                                 "rows": rows, "elapsed_s": round(time.perf_counter() - t_start, 1)})
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
