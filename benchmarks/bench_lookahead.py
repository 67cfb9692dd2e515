"""Where look-ahead matters (issue 12, item 4): myopic against horizon on every shipped scenario.

A report, never a test: exits 0 whether the quality target is met or not. For every
scenario of ``examples/scenarios/`` (or ``--scenarios``), every seed of ``--seeds`` and both
modes (the horizon in each of ``--variants``, the objective options compared), one
closed-loop run of ``--steps`` steps; per team the time for ``A_1sigma`` to fall to 1e-3 and
to 1e-4 m^2 (:data:`planner.studies.comparison.TARGET_AREAS`), the horizon's gain over the
myopic step ((t_myopic - t_horizon) / t_myopic), the final ``A_1sigma``, and per run the
fallback steps, the wall time and the load average.

The quality target: on every shipped scenario the horizon reaches both levels no later than
the myopic step, on every team; on bunched starts (``lookahead_bunched``) at least 10 %
sooner. The last table says where it holds.

Writes ``benchmarks/results_lookahead.json`` (atomically; runs of other scenarios, seeds or
variants already in the file are kept, the same ones replaced) and prints markdown tables.
``--save DIR`` also writes each run's ``result.npz`` / ``result.json`` to
``DIR/<scenario>/seed<S>/<mode or variant>/`` to look at the trajectories.

Usage::

    .venv/bin/python benchmarks/bench_lookahead.py [--steps 2000] [--seeds 0 1] [--scenarios lookahead_bunched ...]
        [--variants today time_left prox0 cvt1e-6] [--workers 2] [--save out/lookahead] [--table-only]

Variants (:data:`VARIANTS`): ``today`` the default planner, ``time_left`` its terminal
weighted by the time left (``time_left-wd`` the same with every fatrop solve under a 2 s
watchdog, ``solve_timeout=2``: one of its warm solves on ``lookahead_bunched`` never returns), ``prox0`` without the proximal term of the warm solves,
``cvt1e-6`` solved to fatrop's ``constr_viol_tol = 1e-6``, ``terminal80`` / ``terminal0`` / ``terminal360`` / ``terminal480`` / ``terminal960`` the final node
counting 80 / no / 360 / 480 / 960 measurements instead of 240, ``joint`` one NLP for every team (``split_teams=False``), ``ipopt-adaptive`` IPOPT's cold starts and
rescues with ``mu_strategy = "adaptive"``, ``alloc-current`` a dynamic team's terminal measurements of the step's
allocation (``terminal_allocation="current"``, the planner before 2026-12-20) instead of eq. (21)'s at the final node,
``alloc-nodes`` every node's measurements of eq. (21)'s allocation at the previous plan's nodes too (``"nodes"``),
``steps`` the information term the mean of each planned step's own log det (``criterion="steps"``),
``cold-fatrop`` cold starts by fatrop under the watchdog (``cold_start="fatrop"``, ``solve_timeout=2``),
``ipopt-2s`` IPOPT's cold starts and rescues limited to 2 s instead of 0.5 s, ``guide`` far-out teams flown by the mission
guide (``guide=True``; a scenario it refuses is recorded as refused, with the reason). Horizon runs take 2-50 ms a step
on two shared cores (fatrop, H = 20, no JIT): all shipped scenarios, one seed, 2000 steps,
about 10 minutes with two workers (dynamic12, 12 UAVs, is most of it).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
if str(HERE.parent) not in sys.path:  # run from a checkout without installing
    sys.path.insert(1, str(HERE.parent))

import numpy as np  # noqa: E402

from _common import SCENARIOS, atomic_write_json, jsonable, machine_info  # noqa: E402
from planner.studies.comparison import format_gain  # noqa: E402

DEFAULT_OUT = HERE / "results_lookahead.json"
FORMAT = "uavplan-benchmarks-lookahead"
DEFAULT_STEPS = 2000
BUNCHED = ("lookahead_bunched",)
"""Scenarios whose starts are bunched: the target asks the horizon to be at least 10 % sooner there."""
BUNCHED_GAIN = 0.10

VARIANTS = {
    "today": {},
    "time_left": {"terminal": "time_left"},
    "time_left-wd": {"terminal": "time_left", "solve_timeout": 2.0},
    "prox0": {"proximal": 0.0},
    "cvt1e-6": {"solver_options": {"constr_viol_tol": 1e-6}},
    "terminal80": {"terminal_steps": 80},
    "terminal0": {"terminal_steps": 0},
    "terminal360": {"terminal_steps": 360},
    "terminal480": {"terminal_steps": 480},
    "terminal960": {"terminal_steps": 960},
    "joint": {"split_teams": False},
    "ipopt-adaptive": {"ipopt_options": {"mu_strategy": "adaptive"}},
    "alloc-current": {"terminal_allocation": "current"},
    "alloc-nodes": {"terminal_allocation": "nodes"},
    "steps": {"criterion": "steps"},
    "cold-fatrop": {"cold_start": "fatrop", "solve_timeout": 2.0},
    "ipopt-2s": {"ipopt_options": {"max_wall_time": 2.0}},
    "guide": {"guide": True},
}
"""Horizon planner settings compared (``RecedingHorizonPlanner`` keyword arguments); ``today`` is the default planner."""


def load_average() -> float:
    """The 1-minute load average (the machine is shared: wall times move with it)."""
    return os.getloadavg()[0]


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIOS.glob("*.toml"))


def run_one(job: dict) -> dict:
    """One closed-loop run: ``job`` = scenario, seed, mode, variant, steps, horizon, save."""
    from planner import RecedingHorizonPlanner, load_scenario, simulate
    from planner.studies.comparison import TARGET_AREAS, time_to_target

    scenario = load_scenario(SCENARIOS / f"{job['scenario']}.toml")
    planner = None
    if job["mode"] == "horizon":
        try:
            planner = RecedingHorizonPlanner(scenario, horizon=job["horizon"], **VARIANTS[job["variant"]])
        except ValueError as e:  # a variant this scenario does not allow (the guide and no-fly zones)
            return {**{k: job[k] for k in ("scenario", "seed", "mode", "variant", "steps", "horizon")}, "refused": str(e),
                    "recorded": job.get("recorded")}
    load_before = load_average()
    t0 = time.perf_counter()
    result = simulate(scenario, steps=job["steps"], mode=job["mode"], seed=job["seed"], planner=planner)
    wall = time.perf_counter() - t0
    if job.get("save"):
        result.save(Path(job["save"]) / job["scenario"] / f"seed{job['seed']}" / (job["variant"] if job["mode"] == "horizon" else "myopic"))
    area = np.asarray(result.area_1sigma)
    statuses = {}
    for s in np.asarray(result.solver_status).tolist():
        if s:
            statuses[s] = statuses.get(s, 0) + 1
    return jsonable({
        **{k: job[k] for k in ("scenario", "seed", "mode", "variant", "steps", "horizon")},
        "time_to_area_s": {f"{a:g}": time_to_target(result, a).tolist() for a in TARGET_AREAS},
        "final_area_1sigma_m2": area[-1].tolist(),
        "fallback_steps": int(np.count_nonzero(result.fallback)),
        "unsafe_steps": int(np.count_nonzero(np.asarray(result.unsafe).any(axis=1))) if np.asarray(result.unsafe).size else 0,
        "solver_status": statuses,
        "median_planning_ms": float(np.median(result.planning_time) * 1e3) if len(result.planning_time) else None,
        "wall_s": wall,
        "load_before": load_before,
        "load_after": load_average(),
        "recorded": job.get("recorded"),
    })


def key_of(run: dict) -> tuple:
    return (run["scenario"], run["seed"], run["mode"], run["variant"] if run["mode"] == "horizon" else "", run["steps"], run["horizon"])


def jobs_of(args) -> list[dict]:
    jobs = []
    # When and on which code every run was made: a row kept from an older campaign says so in the tables.
    info = machine_info()
    recorded = f"{info['date'][:16]} {(info['git_commit'] or 'unknown')[:7]}{'+changes' if info['git_tracked_changes'] else ''}"
    for name in args.scenarios:
        for seed in args.seeds:
            base = dict(scenario=name, seed=seed, steps=args.steps, horizon=args.horizon, save=args.save, recorded=recorded)
            jobs.append({**base, "mode": "myopic", "variant": ""})
            jobs.extend({**base, "mode": "horizon", "variant": v} for v in args.variants)
    # Longest first (horizon runs), so that two workers finish together.
    return sorted(jobs, key=lambda j: (j["mode"] != "horizon", j["scenario"] == "dynamic12"), reverse=False)


def _seconds(t) -> str:
    return "never" if t is None or not math.isfinite(t) else f"{t:.0f}"


def _gain(m, h) -> float:
    if m is None or h is None:
        return math.nan if (m is None and h is None) else (-math.inf if h is None else math.inf)
    return (m - h) / m


def _pct(g: float) -> str:
    return format_gain(g, "myopic", "horizon")


def tables(runs: list[dict], steps: int, horizon: int, variants) -> str:
    """Markdown: per scenario, team and seed the times to both levels in both modes, the gains, final areas."""
    by = {key_of(r): r for r in runs}
    names = sorted({r["scenario"] for r in runs if r["steps"] == steps and r["horizon"] == horizon})
    out = []
    verdict = []
    for variant in variants:
        out.append(f"\n### horizon `{variant}` against myopic ({steps} steps, H = {horizon})\n")
        out.append("| scenario | team | seed | myopic: to 1e-3 / 1e-4 (s) | horizon: to 1e-3 / 1e-4 (s) | gain 1e-3 / 1e-4 | final A_1sigma myopic / horizon (m^2) | fallbacks | wall myopic / horizon (s), load | horizon run recorded |")
        out.append("|---|---|---|---|---|---|---|---|---|---|")
        for name in names:
            seeds = sorted({r["seed"] for r in runs if r["scenario"] == name and r["steps"] == steps})
            for seed in seeds:
                m = by.get((name, seed, "myopic", "", steps, horizon))
                h = by.get((name, seed, "horizon", variant, steps, horizon))
                if m is None or h is None:
                    continue
                if "refused" in h:
                    out.append(f"| {name} | all | {seed} | refused: {h['refused']} | | | | | | {h.get('recorded') or ''} |")
                    continue
                for i in range(len(m["final_area_1sigma_m2"])):
                    tm = [m["time_to_area_s"][a][i] for a in ("0.001", "0.0001")]
                    th = [h["time_to_area_s"][a][i] for a in ("0.001", "0.0001")]
                    gains = [_gain(a, b) for a, b in zip(tm, th)]
                    need = BUNCHED_GAIN if name in BUNCHED else 0.0
                    # Met: both levels reached no later (bunched: >= 10 % sooner); None: a level
                    # neither mode reached in the run (too short to tell).
                    ok = None if any(math.isnan(g) for g in gains) else all(g >= need - 1e-12 for g in gains)
                    verdict.append((variant, name, i, seed, ok, gains))
                    fm, fh = m["final_area_1sigma_m2"][i], h["final_area_1sigma_m2"][i]
                    out.append(
                        f"| {name} | {i + 1} | {seed} | {' / '.join(map(_seconds, tm))} | {' / '.join(map(_seconds, th))} | "
                        f"{' / '.join(map(_pct, gains))} | {fm:.3g} / {fh:.3g} | {h['fallback_steps']} | "
                        f"{m['wall_s']:.0f} / {h['wall_s']:.0f}, {h['load_before']:.1f}-{h['load_after']:.1f} | "
                        f"{h.get('recorded') or 'not recorded'} |"
                    )
    out.append("\n### quality target: horizon no later than myopic on both levels, every team; bunched starts >= 10 % sooner\n")
    out.append("| variant | met on | missed (scenario, team, seed: gains 1e-3 / 1e-4) |")
    out.append("|---|---|---|")
    for variant in variants:
        mine = [v for v in verdict if v[0] == variant]
        missed = [f"{n} {i + 1} s{s}: {' / '.join(map(_pct, g))}" for _, n, i, s, ok, g in mine if ok is False]
        open_ = sum(v[4] is None for v in mine)
        note = f" ({open_} where a level was not reached by either mode)" if open_ else ""
        out.append(f"| {variant} | {sum(v[4] is True for v in mine)} of {len(mine)} team-runs{note} | {'; '.join(missed) or 'none'} |")
    return "\n".join(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--scenarios", nargs="+", default=None, help="scenario names (default: every file of examples/scenarios)")
    parser.add_argument("--variants", nargs="+", default=["today"], choices=sorted(VARIANTS))
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--save", default=None, metavar="DIR", help="also save every run's result to DIR")
    parser.add_argument("--out", default=str(DEFAULT_OUT))
    parser.add_argument("--table-only", action="store_true", help="print the tables of the JSON file, run nothing")
    args = parser.parse_args(argv)
    known = scenario_names()
    args.scenarios = args.scenarios or known
    unknown = sorted(set(args.scenarios) - set(known))
    if unknown:
        parser.error(f"unknown scenario(s) {unknown}; shipped: {known}")
    out = Path(args.out)
    document = {"format": FORMAT, "runs": []}
    if out.exists():
        import json

        document = json.loads(out.read_text())
    if not args.table_only:
        jobs = jobs_of(args)
        print(f"{len(jobs)} runs, {args.workers} worker(s), load {load_average():.2f}", flush=True)
        t0 = time.perf_counter()
        command = "benchmarks/bench_lookahead.py " + " ".join(sys.argv[1:] if argv is None else argv)

        def record(r):
            # Merged and written after every run: a long campaign can be read (and stopped) midway.
            if "refused" in r:
                print(f"  {r['scenario']} seed {r['seed']} {r['variant']}: refused ({r['refused']})", flush=True)
            else:
                print(f"  {r['scenario']} seed {r['seed']} {r['mode']} {r['variant']}: {r['wall_s']:.0f} s, load {r['load_after']:.1f}",
                      flush=True)
            document["runs"] = [q for q in document.get("runs", []) if key_of(q) != key_of(r)] + [r]
            document.update(format=FORMAT, machine=machine_info(), variants={k: repr(v) for k, v in VARIANTS.items()})
            atomic_write_json(out, document)

        if args.workers > 1:
            import multiprocessing

            with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                for future in as_completed([pool.submit(run_one, job) for job in jobs]):
                    record(future.result())
        else:
            for job in jobs:
                record(run_one(job))
        document.setdefault("history", []).append({"command": command, "elapsed_s": time.perf_counter() - t0,
                                                   "date": time.strftime("%Y-%m-%dT%H:%M"), "load_end": load_average()})
        atomic_write_json(out, document)
    print(tables(document["runs"], args.steps, args.horizon, args.variants))
    return 0


if __name__ == "__main__":
    sys.exit(main())
