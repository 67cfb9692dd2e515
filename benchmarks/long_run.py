"""A long myopic run of the paper's two-team scenario: wall time, peak memory, no NaN (issue 7).

Runs ``simulate`` for ``--steps`` steps (default 100,000) of
``examples/scenarios/fig1e_mixed.toml`` (team 1 SC, SC, AOA; team 2 TDOA, TDOA, AOA; three
threats), samples the resident set size (``VmRSS``) every 10 % of the run, and reports the
peak (``VmHWM``), the memory growth per step against what a step keeps (its row of the
result arrays and one measurement record per team in each team's estimator), the wall time,
and whether every position, heading and estimate is finite. A report, never a test
(``tests/test_robustness.py`` runs a 6,000-step version with a memory bound).

Usage::

    .venv/bin/python benchmarks/long_run.py [--steps 100000] [--scenario PATH] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner import load_scenario, simulate  # noqa: E402


def _status(key: str) -> int:
    """A ``/proc/self/status`` memory field in bytes (0 where /proc is missing)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--scenario", default=str(ROOT / "examples" / "scenarios" / "fig1e_mixed.toml"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the report as JSON to this file")
    args = parser.parse_args(argv)

    scenario = load_scenario(args.scenario)
    simulate(scenario, steps=20, seed=args.seed)  # compile every CasADi function first
    rss_before = _status("VmRSS")
    samples: list[tuple[int, int, float]] = []
    every = max(args.steps // 10, 1)
    t0 = time.perf_counter()

    def progress(k: int, total: int) -> None:
        if k % every == 0 or k == total:
            samples.append((k, _status("VmRSS"), time.perf_counter() - t0))

    result = simulate(scenario, steps=args.steps, seed=args.seed, progress=progress)
    wall = time.perf_counter() - t0
    peak = _status("VmHWM") or resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    arrays = sum(getattr(result, name).nbytes for name in result.array_fields())
    finite = {name: bool(np.all(np.isfinite(getattr(result, name)))) for name in ("positions", "headings", "estimates", "squared_error")}
    first = next(s for s in samples if s[0] >= args.steps // 10)
    growth = (samples[-1][1] - first[1]) / max(samples[-1][0] - first[0], 1)
    report = {
        "scenario": args.scenario,
        "steps": args.steps,
        "teams": scenario.n_teams,
        "uavs": scenario.n_uavs,
        "wall_time_s": wall,
        "time_per_step_ms": 1e3 * wall / args.steps,
        "rss_before_run_mb": rss_before / 2**20,
        "rss_end_mb": samples[-1][1] / 2**20,
        "peak_rss_mb": peak / 2**20,
        "result_arrays_mb": arrays / 2**20,
        "growth_per_step_bytes": growth,
        "result_row_bytes": arrays / (args.steps + 1),
        "finite": finite,
        "estimator_success_last_1000": float(result.estimator_success[-1000:].mean()),
        "final_rmse_m": [float(v) for v in np.sqrt(result.squared_error[-1])],
        "final_crlb_sigma_m": [float(v) for v in np.sqrt(result.crlb_trace[-1])],
        "rss_samples": [{"k": k, "rss_mb": r / 2**20, "t_s": t} for k, r, t in samples],
    }
    print(f"{args.steps} myopic steps of {Path(args.scenario).name} ({scenario.n_teams} teams, {scenario.n_uavs} UAVs)")
    print(f"  wall time        {wall:8.1f} s   ({report['time_per_step_ms']:.2f} ms/step)")
    print(f"  peak RSS         {report['peak_rss_mb']:8.1f} MB  (before the run {report['rss_before_run_mb']:.1f} MB)")
    print(f"  result arrays    {report['result_arrays_mb']:8.1f} MB  ({report['result_row_bytes']:.0f} B/step)")
    print(f"  memory growth    {growth:8.0f} B/step (result row + estimator records)")
    print(f"  all finite       {all(finite.values())}  {finite}")
    print(f"  final RMSE       {', '.join(f'{v:.3g} m' for v in report['final_rmse_m'])}"
          f"  (CRLB sigma {', '.join(f'{v:.3g} m' for v in report['final_crlb_sigma_m'])})")
    for k, r, t in samples:
        print(f"    k = {k:7d}  RSS {r / 2**20:7.1f} MB  t = {t:7.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return 0 if all(finite.values()) and math.isfinite(wall) else 1


if __name__ == "__main__":
    raise SystemExit(main())
