"""The receding-horizon planner against its targets (issue 12): a report, not a test.

For Fig. 1a (and Fig. 1e), closed loops of ``--steps`` steps (3000; ``--quick`` 600) with
each configuration of ``--configs``:

* ``myopic``: :class:`~planner.MyopicPlanner` (the baseline of the wall-time ratio);
* ``fatrop``: ``RecedingHorizonPlanner(horizon=20, jit=False)``, callbacks in CasADi's virtual machine;
* ``fatrop+jit``: the same with compiled callbacks (``jit=True``: compiled before the run where the cache lacks them);
* ``default``: ``RecedingHorizonPlanner(horizon=20)``, ``jit="auto"``: the compiled callbacks where the cache
  has them, else the virtual machine while they compile in the background (with ``--jit-cache fresh``:
  what a user's first run on a machine gets);
* ``fatrop+jit+joint``: ``fatrop+jit`` with one NLP for both teams at every step
  (``split_teams=False``; by default each team has its own while the teams are far apart);
* ``fatrop+jit+circle10`` / ``fatrop+jit+circle6``: plus ``circle_horizon=10`` / ``6``
  (adaptive effort: fewer nodes while every UAV is within ``circle_distance`` of its circle);
* ``fatrop+jit+cold-fatrop``: ``fatrop+jit`` with its cold starts by fatrop too
  (``cold_start="fatrop"``; the default solves them by IPOPT);
* ``fatrop+jit+prox0`` / ``fatrop+jit+prox3e-3``: ``fatrop+jit`` with ``proximal=0`` (no
  proximal term in the warm solves; the default is 1e-3) / ``proximal=3e-3``;
* ``fatrop+jit+cvt1e-6``: ``fatrop+jit`` solved to ``constr_viol_tol = 1e-6`` (the setting
  before fatrop's default 1e-4 was taken);
* ``ipopt``: ``solver="ipopt"`` on the lifted NLP.

Every NLP a configuration can use (both node counts, the IPOPT rescue's lifted NLP, the JIT
library) is built before its timed run and reported apart (build, JIT compile). The runs go
round-robin (``--rounds``; the order rotates each round) with a myopic run between every two
horizon runs, so that each horizon run's wall is compared with the myopic walls measured just
before and after it (the machine may be shared: every run records the load average and how
many cores the rest of the machine kept busy meanwhile).

Per configuration and phase of the run (``approach``: no team within ``circle_distance`` of
its keep-out circle; ``mixed``: some; ``circle``: every UAV of every team, the condition of
``circle_horizon``), over the *warm* calls (warm-started, not the first, no NLP built in the
call; how many were left out is said): median and p90 of the planning call, median solver
time and time outside the solver, iterations (median, max); over all steps: fallbacks to the
myopic step and rescues by IPOPT. Quality of the plans: per team, the time (s) at which
``area_1sigma`` first reaches 1e-3 and 1e-4 m^2 (and from when it stays below).

JIT: ``--jit-cache fresh`` compiles into an empty temporary cache (so the first build's
compile time is measured), then a second process builds the same planner on that cache and
reports whether it compiled again. The default uses ``$UAVPLAN_JIT_CACHE`` (or
``~/.cache/uavplan/jit``): a structure compiled earlier is then a cache hit.

Usage::

    .venv/bin/python benchmarks/bench_horizon.py                       # fig1a, 3000 steps, all configs
    .venv/bin/python benchmarks/bench_horizon.py --quick               # 600 steps (approach phase only)
    .venv/bin/python benchmarks/bench_horizon.py --scenarios fig1a fig1e --rounds 2 --jit-cache fresh
    .venv/bin/python benchmarks/bench_horizon.py --configs myopic fatrop+jit fatrop+jit+circle10 --seeds 0 1 2

Prints Markdown tables and writes ``benchmarks/results_horizon.json`` (atomically) with the
machine, the command and the load averages. ``--seeds`` adds untimed-order quality runs of the
circle configurations and their full-horizon reference with more seeds.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
if str(HERE.parent) not in sys.path:
    sys.path.insert(1, str(HERE.parent))
os.environ.setdefault("MPLBACKEND", "Agg")

from _common import atomic_write_json, call_parts, lifted_problem, load_average, machine_info, scenario, stats, team_sensors  # noqa: E402

DEFAULT_OUT = HERE / "results_horizon.json"
SCENARIOS = {"fig1a": "fig1a_sc_sc.toml", "fig1e": "fig1e_mixed.toml"}
CONFIGS = {
    "myopic": None,
    "fatrop": {"solver": "fatrop", "jit": False},
    "default": {},
    "fatrop+jit": {"solver": "fatrop", "jit": True},
    "fatrop+jit+joint": {"solver": "fatrop", "jit": True, "split_teams": False},  # one NLP for both teams always (before split_teams)
    "fatrop+jit+circle10": {"solver": "fatrop", "jit": True, "circle_horizon": 10},
    "fatrop+jit+circle6": {"solver": "fatrop", "jit": True, "circle_horizon": 6},
    "fatrop+jit+cold-fatrop": {"solver": "fatrop", "jit": True, "cold_start": "fatrop"},
    "fatrop+jit+prox0": {"solver": "fatrop", "jit": True, "proximal": 0.0},
    "fatrop+jit+prox3e-3": {"solver": "fatrop", "jit": True, "proximal": 3e-3},
    "fatrop+jit+cvt1e-6": {"solver": "fatrop", "jit": True, "solver_options": {"constr_viol_tol": 1e-6}},
    # Looser stopping rules (measured and not taken, README): fatrop's tol 3e-3 instead of 1e-4, with
    # and without max_iter 10, for every fatrop solve.
    "fatrop+jit+tol3e-3": {"solver": "fatrop", "jit": True, "solver_options": {"tol": 3e-3}},
    "fatrop+jit+tol3e-3+mi10": {"solver": "fatrop", "jit": True, "solver_options": {"tol": 3e-3, "max_iter": 10}},
    "ipopt": {"solver": "ipopt"},
}
DEFAULT_CONFIGS = ("myopic", "fatrop", "fatrop+jit", "fatrop+jit+circle10", "fatrop+jit+circle6", "ipopt")
HORIZON = 20
PHASES = ("approach", "mixed", "circle")
AREA_LEVELS = (1e-3, 1e-4)
MS = 1e-3
# Targets of issue 12 (warm call on 2 teams x 3 UAVs, H = 20; closed loop against myopic).
TARGET_MEDIAN, TARGET_P90, TARGET_RATIO, TARGET_FALLBACK = 5 * MS, 10 * MS, 10.0, 0.01


# --------------------------------------------------------------------------- machine load


def _cpu_busy_s() -> float | None:
    """CPU seconds the whole machine has spent busy (all cores, /proc/stat), or None."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


class Load:
    """Load average before / after a run and the cores the rest of the machine kept busy meanwhile."""

    def __enter__(self):
        self.before = load_average()
        self.busy0, self.own0, self.t0 = _cpu_busy_s(), _own_cpu_s(), time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.t0
        self.after = load_average()
        busy1, own1 = _cpu_busy_s(), _own_cpu_s()
        self.own_cores = (own1 - self.own0) / self.wall if self.wall > 0 else None
        if self.busy0 is None or busy1 is None or self.wall <= 0:
            self.other_cores = None
        else:
            self.other_cores = max(0.0, (busy1 - self.busy0 - (own1 - self.own0)) / self.wall)
        return False

    def record(self) -> dict:
        return {"load_before": self.before, "load_after": self.after, "other_cores_busy": self.other_cores, "own_cores": self.own_cores}


# --------------------------------------------------------------------------- planners


def make_planner(scn, config: str):
    from planner import MyopicPlanner, RecedingHorizonPlanner

    kwargs = CONFIGS[config]
    if kwargs is None:
        return MyopicPlanner(scn)
    return RecedingHorizonPlanner(scn, horizon=HORIZON, **kwargs)


def _cache_files(path: Path) -> set[str]:
    return {p.name for p in path.glob("*.so")} if path.is_dir() else set()


def prebuild(hp, scn) -> dict:
    """Build every NLP (and solver, JIT library, rescue NLP) that ``hp`` can use, timed; the run then builds nothing."""
    from planner.steering.horizon_constraints import all_constraints
    from planner.steering.jit import jit_cache_dir

    ts = hp.structure_sensors(team_sensors(scn))
    out = {"structures": []}
    cache = jit_cache_dir()
    configs = [("full", hp._full)] + ([("circle", hp._reduced)] if hp._reduced is not None else [])
    for label, config in configs:
        hp._use(config)
        constraints = all_constraints(hp) if hp.constraint_set == "all" else None
        entry = {"nodes": int(config[1]), "span": int(config[3]), "label": label}
        t0 = time.perf_counter()
        problem = hp.problem(ts, constraints)
        entry["problem_s"] = time.perf_counter() - t0
        entry["build_s"] = float(problem.build_time)
        entry["n_x"], entry["n_g"] = int(problem.n_x), int(problem.n_g)
        if hp.solver == "fatrop":
            before = _cache_files(cache)
            t0 = time.perf_counter()
            problem.solver("fatrop", hp._form.options)
            entry["solver_s"] = time.perf_counter() - t0
            entry["jit_used"] = problem.jit_used("fatrop")
            entry["jit_compiled"] = bool(_cache_files(cache) - before)
        t0 = time.perf_counter()
        lifted = lifted_problem(hp, ts)
        if lifted is not None:
            entry["rescue_problem_s"] = time.perf_counter() - t0
            entry["rescue_build_s"] = float(lifted.build_time)
        out["structures"].append(entry)
    hp.reset()
    for i, child in enumerate(hp.team_planners()):  # split_teams: each team's NLPs too
        for entry in prebuild(child, child.scenario)["structures"]:
            out["structures"].append({**entry, "label": f"team {i + 1} {entry['label']}"})
    return out


def _build_counts():
    from planner.steering.horizon_nlp import _build
    from planner.steering.stagewise_nlp import build_stagewise

    return build_stagewise.cache_info().misses + _build.cache_info().misses


def record_calls(hp) -> list:
    """Make ``hp._plan`` note, per call, whether it was warm-started, built an NLP or a solver, and its nodes."""
    calls = []
    method = type(hp)._plan
    solvers = {}

    def _plan(P, H, S, ts, priors):
        misses = _build_counts()
        plan = method(hp, P, H, S, ts, priors)
        built = _build_counts() > misses
        if hp.solver == "fatrop":
            for planner, parts_ts in call_parts(hp, ts):
                problem = planner._form.problem(parts_ts, planner._constraints)
                n = len(problem.solvers)
                built = built or n > solvers.get(id(problem), n)
                solvers[id(problem)] = n
        calls.append({"warm": bool(plan.warm_started), "built": bool(built), "nodes": int(plan.nodes), "solver": plan.solver,
                      "jit": bool(plan.jit)})
        return plan

    hp._plan = _plan
    return calls


def _probe_jit(scenario_key: str, config: str) -> None:
    """(second process) Build ``config``'s planner on the cache in force; print what it cost and whether it compiled."""
    from planner.steering.jit import jit_cache_dir

    scn = scenario(SCENARIOS[scenario_key])
    before = _cache_files(jit_cache_dir())
    t0 = time.perf_counter()
    hp = make_planner(scn, config)
    info = prebuild(hp, scn)
    total = time.perf_counter() - t0
    print(json.dumps({"total_s": total, "compiled": bool(_cache_files(jit_cache_dir()) - before), "structures": info["structures"]}))


# --------------------------------------------------------------------------- one run


def phases_of(res, scn, circle_distance: float = 3000.0, margin: float | None = None) -> np.ndarray:
    """Per step k (planning from ``positions[k]``): "approach", "mixed" or "circle" (see the module docstring)."""
    from planner.scenario.layout import layout_of

    lay = layout_of(scn)
    margin = lay.step_length if margin is None else margin
    radii = (lay.hard_radii + margin)[lay.team_of_uav]
    P = res.positions[:-1]
    S = res.estimates[:-1][:, lay.team_of_uav]
    near = np.linalg.norm(P - S, axis=-1) - radii <= circle_distance  # (steps, U)
    team_near = np.stack([near[:, sl].all(axis=1) for sl in lay.slices], axis=1)
    labels = np.where(team_near.all(axis=1), "circle", np.where(team_near.any(axis=1), "mixed", "approach"))
    return labels


def area_times(res, dt: float) -> dict:
    """Per team and level: the first time (s) area_1sigma <= level, and the time from which it stays below."""
    out = {}
    a = np.asarray(res.area_1sigma)
    for level in AREA_LEVELS:
        first, stays = [], []
        for i in range(a.shape[1]):
            below = a[:, i] <= level
            first.append(float(np.argmax(below) * dt) if below.any() else None)
            if below[-1]:
                last_above = np.flatnonzero(~below)
                stays.append(float((last_above[-1] + 1) * dt) if last_above.size else 0.0)
            else:
                stays.append(None)
        out[f"{level:g}"] = {"first": first, "stays": stays}
    out["final_area_m2"] = [float(v) for v in a[-1]]
    return out


def run_once(scn, config: str, steps: int, seed: int, prebuilt=None) -> dict:
    from planner import simulate

    planner = make_planner(scn, config)
    build = prebuild(planner, scn) if CONFIGS[config] is not None else None
    calls = record_calls(planner) if CONFIGS[config] is not None else None
    with Load() as load:
        res = simulate(scn, steps=steps, planner=planner, seed=seed)
    out = {"config": config, "seed": seed, "steps": steps, "wall_s": load.wall, **load.record(),
           "planning_s": float(res.planning_time.sum()), "area": area_times(res, scn.dt)}
    if calls is None:
        out["planning_call"] = stats(res.planning_time)
        return out
    out["build"] = build
    out.update(horizon_stats(res, scn, planner, calls))
    return out


def horizon_stats(res, scn, hp, calls) -> dict:
    n = len(calls)
    plan_t, solver_t, iters = res.planning_time[:n], res.solver_time[:n], res.solver_iterations[:n]
    status = np.asarray(res.solver_status[:n]).astype(str)
    fallback = np.asarray(res.fallback[:n], dtype=bool)
    warm_flag = np.array([c["warm"] for c in calls])
    built = np.array([c["built"] for c in calls])
    first = np.zeros(n, dtype=bool)
    first[:1] = True
    warm = warm_flag & ~built & ~first
    rescue = np.char.find(status, "; ipopt: ") >= 0
    rescued_ok = rescue & ~fallback
    labels = phases_of(res, scn, hp.circle_distance, hp.myopic.keep_out_margin)[:n]
    nodes = np.array([c["nodes"] for c in calls])
    by_phase = {}
    for ph in PHASES:
        sel = labels == ph
        w = sel & warm
        by_phase[ph] = {
            "steps": int(sel.sum()),
            "first_step": int(np.argmax(sel)) if sel.any() else None,
            "warm_calls": int(w.sum()),
            "excluded": {"first": int((sel & first).sum()), "built": int((sel & built & ~first).sum()),
                         "cold": int((sel & ~warm_flag & ~built & ~first).sum())},
            "planning": stats(plan_t[w]),
            "solver": stats(solver_t[w]),
            "outside_solver": stats(plan_t[w] - solver_t[w]),
            "iterations": {"median": float(np.median(iters[w])) if w.any() else None, "max": int(iters[w].max()) if w.any() else None,
                           "max_all_calls": int(iters[sel].max()) if sel.any() else None, "mean": float(iters[w].mean()) if w.any() else None},
            "fallbacks": int(fallback[sel].sum()),
            "rescues": int(rescue[sel].sum()),
            "nodes": {str(k): int(v) for k, v in zip(*np.unique(nodes[sel], return_counts=True))} if sel.any() else {},
        }
    statuses = {s: int(c) for s, c in zip(*np.unique(status, return_counts=True))}
    # The cost along the run, per 100 steps (median planning call, median iterations).
    width = 100
    profile = [{"steps": [a, min(n, a + width)], "planning_median_s": float(np.median(plan_t[a:a + width])),
                "iterations_median": float(np.median(iters[a:a + width])), "fallbacks": int(fallback[a:a + width].sum())}
               for a in range(0, n, width)]
    return {
        "calls": n,
        "warm_calls": int(warm.sum()),
        "excluded": {"first": int(first.sum()), "built": int((built & ~first).sum()), "cold": int((~warm_flag & ~built & ~first).sum())},
        "all_warm": {"planning": stats(plan_t[warm]), "solver": stats(solver_t[warm]), "outside_solver": stats(plan_t[warm] - solver_t[warm])},
        "phases": by_phase,
        "fallbacks": int(fallback.sum()),
        "fallback_share": float(fallback.mean()) if n else None,
        "rescues": int(rescue.sum()),
        "rescued_ok": int(rescued_ok.sum()),
        "iterations_total": int(iters.sum()),
        "solver_s": float(solver_t.sum()),
        "statuses": statuses,
        "jit": bool(res.metadata.get("jit")),
        "solver": res.metadata.get("solver"),
        "profile_per_100_steps": profile,
    }


# --------------------------------------------------------------------------- a scenario


def bench_scenario(key: str, configs, steps: int, rounds: int, seed: int, probe: bool) -> dict:
    from planner import simulate

    scn = scenario(SCENARIOS[key])
    simulate(scn, steps=20, seed=123)  # compile the myopic kernels
    horizon_configs = [c for c in configs if CONFIGS[c] is not None]
    builds = {}
    for config in horizon_configs:  # first builds (JIT compiles here when the cache is cold)
        from planner.steering.jit import jit_cache_dir

        before = _cache_files(jit_cache_dir())
        t0 = time.perf_counter()
        with Load() as load:
            info = prebuild(make_planner(scn, config), scn)
        info.update(total_s=time.perf_counter() - t0, compiled=bool(_cache_files(jit_cache_dir()) - before), **load.record())
        builds[config] = info
        print(f"   {key} {config}: first build {info['total_s']:.1f} s" + (" (JIT compiled)" if info["compiled"] else ""), flush=True)
    if probe:
        for config in horizon_configs:
            if CONFIGS[config].get("jit"):
                out = subprocess.run([sys.executable, __file__, "--probe-jit", key, config], capture_output=True, text=True, env=os.environ.copy())
                try:
                    builds[config]["second_process"] = json.loads(out.stdout.strip().splitlines()[-1])
                except (IndexError, json.JSONDecodeError):
                    builds[config]["second_process"] = {"error": (out.stderr or out.stdout)[-500:]}
    runs = []
    myopic_walls = []
    for r in range(rounds):
        order = horizon_configs[r % max(1, len(horizon_configs)):] + horizon_configs[: r % max(1, len(horizon_configs))]
        # Myopic runs (always: they are the baseline of the ratio) before the first and after every horizon run.
        entry = run_once(scn, "myopic", steps, seed)
        entry["round"] = r
        runs.append(entry)
        myopic_walls.append(entry["wall_s"])
        print(f"   {key} round {r} myopic: {entry['wall_s']:.1f} s (load {entry['load_before'][0]:.2f})", flush=True)
        for config in order:
            entry = run_once(scn, config, steps, seed)
            entry["round"] = r
            runs.append(entry)
            print(f"   {key} round {r} {config}: {entry['wall_s']:.1f} s (load {entry['load_before'][0]:.2f}, "
                  f"fallbacks {entry['fallbacks']}, rescues {entry['rescues']})", flush=True)
            mine = run_once(scn, "myopic", steps, seed)
            mine["round"] = r
            runs.append(mine)
            myopic_walls.append(mine["wall_s"])
            entry["myopic_adjacent_s"] = [myopic_walls[-2], myopic_walls[-1]]
            entry["ratio_to_adjacent_myopic"] = entry["wall_s"] / float(np.mean(entry["myopic_adjacent_s"]))
    for entry in runs:
        if CONFIGS[entry["config"]] is not None:
            entry["ratio_to_median_myopic"] = entry["wall_s"] / float(np.median(myopic_walls))
    return {"scenario": SCENARIOS[key], "steps": steps, "seed": seed, "rounds": rounds, "builds": builds, "runs": runs,
            "myopic_wall_s": stats(myopic_walls)}


def quality_seeds(key: str, configs, steps: int, seeds) -> list:
    """Extra runs for the quality comparison (time to 1e-3 / 1e-4 m^2), not timed against anything."""
    scn = scenario(SCENARIOS[key])
    out = []
    for seed in seeds:
        for config in configs:
            entry = run_once(scn, config, steps, seed)
            out.append({k: entry.get(k) for k in ("config", "seed", "steps", "wall_s", "load_before", "area", "fallbacks", "rescues")})
            print(f"   {key} quality seed {seed} {config}: {entry['wall_s']:.1f} s", flush=True)
    return out


# --------------------------------------------------------------------------- tables


def _ms(v) -> str:
    return "n/a" if v is None else f"{v / MS:.2f}"


def _s(v) -> str:
    return "-" if v is None else f"{v:.0f}"


def tables(doc: dict) -> str:
    lines = []
    for key, sc in doc["scenarios"].items():
        lines += [f"### {key} ({sc['scenario']}, {sc['steps']} steps, seed {sc['seed']}, {sc['rounds']} round(s))", ""]
        lines += ["First build of each configuration (before its timed runs; JIT: compile or cache hit):", "",
                  "| config | structure | nodes | NLP build s | solver/JIT s | JIT | rescue NLP s | load before |", "|---|---|---|---|---|---|---|---|"]
        for config, b in sc["builds"].items():
            for st in b["structures"]:
                jit = "compiled" if st.get("jit_compiled") else ("cache hit" if st.get("jit_used") else "VM")
                lines.append(f"| {config} | {st['label']} | {st['nodes']} | {st['build_s']:.2f} | {st.get('solver_s', 0):.2f} | {jit} | "
                             f"{st.get('rescue_build_s', 0):.2f} | {b['load_before'][0]:.2f} |")
            sp = b.get("second_process")
            if sp:
                lines.append(f"| {config} | second process | | | {sp.get('total_s', float('nan')):.2f} (total) | "
                             f"{'compiled again' if sp.get('compiled') else 'cache hit'} | | |")
        lines += ["", "Closed loop (wall of `simulate`, NLPs built beforehand); ratio = wall / mean of the myopic runs just before and after:", "",
                  "| round | config | wall s | myopic adjacent s | ratio | fallbacks | % | rescues (ok) | iterations total | load before/after | other cores busy |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for e in sc["runs"]:
            if e["config"] == "myopic":
                continue
            lines.append(f"| {e['round']} | {e['config']} | {e['wall_s']:.1f} | {' / '.join(f'{v:.2f}' for v in e['myopic_adjacent_s'])} | "
                         f"{e['ratio_to_adjacent_myopic']:.1f}x | {e['fallbacks']} | {100 * e['fallback_share']:.2f} | "
                         f"{e['rescues']} ({e['rescued_ok']}) | {e['iterations_total']} | {e['load_before'][0]:.2f}/{e['load_after'][0]:.2f} | "
                         f"{_f(e['other_cores_busy'])} |")
        m = sc["myopic_wall_s"]
        lines += ["", f"Myopic wall over {m['n']} runs: median {m['median']:.2f} s, min {m['min']:.2f}, max {m['max']:.2f}.", ""]
        lines += ["Warm calls by phase (ms; warm = warm-started, not the first call, no NLP built in the call):", "",
                  "| round | config | phase | steps | warm | excluded first/built/cold | median | p90 | max | solver median | outside median | it median | it max | fallbacks | rescues | nodes |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for e in sc["runs"]:
            if e["config"] == "myopic":
                continue
            for ph in PHASES:
                p = e["phases"][ph]
                if not p["steps"]:
                    continue
                ex = p["excluded"]
                lines.append(f"| {e['round']} | {e['config']} | {ph} | {p['steps']} | {p['warm_calls']} | {ex['first']}/{ex['built']}/{ex['cold']} | "
                             f"{_ms(p['planning']['median'])} | {_ms(p['planning']['p90'])} | {_ms(p['planning']['max'])} | "
                             f"{_ms(p['solver']['median'])} | {_ms(p['outside_solver']['median'])} | {p['iterations']['median']} | "
                             f"{p['iterations']['max']} | {p['fallbacks']} | {p['rescues']} | "
                             f"{', '.join(f'{k}: {v}' for k, v in p['nodes'].items())} |")
        lines += ["", "Quality: time (s) at which each team's area_1sigma first reaches the level (from when it stays below, in brackets):", "",
                  "| round | config | " + " | ".join(f"team {i + 1} <= {lv:g}" for lv in AREA_LEVELS for i in range(_teams(sc))) + " | final area m^2 |",
                  "|---|---|" + "---|" * (len(AREA_LEVELS) * _teams(sc) + 1)]
        seen_myopic = False
        for e in sc["runs"]:
            if e["config"] == "myopic":
                if seen_myopic:
                    continue
                seen_myopic = True
            lines.append(_quality_row(e, str(e.get("round", "")), _teams(sc)))
        if sc.get("quality_seeds"):
            lines += ["", "Quality over more seeds:", "",
                      "| seed | config | " + " | ".join(f"team {i + 1} <= {lv:g}" for lv in AREA_LEVELS for i in range(_teams(sc))) + " | final area m^2 |",
                      "|---|---|" + "---|" * (len(AREA_LEVELS) * _teams(sc) + 1)]
            for e in sc["quality_seeds"]:
                lines.append(_quality_row(e, str(e["seed"]), _teams(sc)))
        lines.append("")
    return "\n".join(lines)


def _tilde(path) -> str:
    """``path`` with the home directory written ``~`` (the JSON names no user's directory)."""
    home = str(Path.home())
    text = str(path)
    return "~" + text[len(home):] if text.startswith(home + os.sep) else text


def _f(v) -> str:
    return "?" if v is None else f"{v:.2f}"


def _teams(sc) -> int:
    return len(sc["runs"][0]["area"]["final_area_m2"])


def _quality_row(e, first_col: str, n_teams: int) -> str:
    cells = []
    for lv in AREA_LEVELS:
        a = e["area"][f"{lv:g}"]
        for i in range(n_teams):
            cells.append(f"{_s(a['first'][i])} ({_s(a['stays'][i])})")
    return f"| {first_col} | {e['config']} | " + " | ".join(cells) + " | " + ", ".join(f"{v:.2g}" for v in e["area"]["final_area_m2"]) + " |"


def targets(doc: dict) -> list[str]:
    """The issue's targets against the fig1a runs (every round), as lines."""
    sc = doc["scenarios"].get("fig1a")
    if sc is None:
        return []
    out = []
    for e in sc["runs"]:
        if e["config"] == "myopic":
            continue
        parts = []
        for ph in ("approach", "mixed", "circle"):
            p = e["phases"][ph]["planning"]
            if p["n"]:
                parts.append(f"{ph} median {p['median'] / MS:.2f} ms ({'met' if p['median'] <= TARGET_MEDIAN else 'missed'}), "
                             f"p90 {p['p90'] / MS:.2f} ms ({'met' if p['p90'] <= TARGET_P90 else 'missed'})")
        ratio = e["ratio_to_adjacent_myopic"]
        parts.append(f"wall {ratio:.1f}x myopic ({'met' if ratio <= TARGET_RATIO else 'missed'})")
        parts.append(f"fallbacks {100 * e['fallback_share']:.2f} % ({'met' if e['fallback_share'] <= TARGET_FALLBACK else 'missed'})")
        out.append(f"- round {e['round']}, {e['config']}: " + "; ".join(parts))
    return out


# --------------------------------------------------------------------------- main


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description="receding-horizon planner benchmark (issue 12)")
    parser.add_argument("--scenarios", nargs="+", default=["fig1a"], choices=sorted(SCENARIOS))
    parser.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--steps", type=int, default=None, help="closed-loop steps (default 3000; --quick 600)")
    parser.add_argument("--quick", action="store_true", help="600 steps (the approach phase only), one round")
    parser.add_argument("--rounds", type=int, default=1, help="round-robin repeats of every configuration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, nargs="*", default=[],
                        help="extra seeds for the quality comparison of the circle configs, fatrop+jit and myopic")
    parser.add_argument("--jit-cache", default=None,
                        help="'fresh' (an empty temporary cache: the first build compiles) or a directory (default $UAVPLAN_JIT_CACHE or ~/.cache/uavplan/jit)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--probe-jit", nargs=2, metavar=("SCENARIO", "CONFIG"), help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.probe_jit:
        _probe_jit(*args.probe_jit)
        return 0
    steps = args.steps if args.steps is not None else (600 if args.quick else 3000)
    fresh = None
    if args.jit_cache == "fresh":
        fresh = tempfile.mkdtemp(prefix="uavplan-jit-")
        os.environ["UAVPLAN_JIT_CACHE"] = fresh
    elif args.jit_cache:
        os.environ["UAVPLAN_JIT_CACHE"] = str(Path(args.jit_cache).expanduser().resolve())
    from planner.steering.jit import jit_cache_dir

    machine = machine_info()
    print(f"bench_horizon on {machine['hostname']}: {machine['cpu_model']}, {machine['usable_cores']} usable cores; load {machine['load_average']}; "
          f"JIT cache {_tilde(jit_cache_dir())}{' (fresh)' if fresh else ''}", flush=True)
    doc = {"format": "uavplan-bench-horizon", "format_version": 1, "machine": machine, "steps": steps, "quick": bool(args.quick),
           "configs": {c: CONFIGS[c] for c in args.configs}, "horizon": HORIZON, "jit_cache": _tilde(jit_cache_dir()), "jit_cache_fresh": bool(fresh),
           "targets": {"warm_median_s": TARGET_MEDIAN, "warm_p90_s": TARGET_P90, "wall_ratio": TARGET_RATIO, "fallback_share": TARGET_FALLBACK},
           "phases": "approach: no team has every UAV within circle_distance (3 km) of its keep-out circle (hard radius + margin, "
                     "around the team's estimate); mixed: some teams; circle: every team (the circle_horizon condition)",
           "scenarios": {}}
    t_all = time.perf_counter()
    try:
        for key in args.scenarios:
            print(f"-- {key}", flush=True)
            sc = bench_scenario(key, args.configs, steps, max(1, args.rounds), args.seed, probe=fresh is not None)
            if args.seeds:
                chosen = [c for c in ("myopic", "fatrop+jit", "fatrop+jit+circle10", "fatrop+jit+circle6") if c in args.configs]
                sc["quality_seeds"] = quality_seeds(key, chosen, steps, args.seeds)
            doc["scenarios"][key] = sc
    finally:
        if fresh:
            shutil.rmtree(fresh, ignore_errors=True)
    doc["elapsed_s"] = time.perf_counter() - t_all
    doc["load_average_end"] = load_average()
    text = tables(doc)
    lines = targets(doc)
    print()
    print(text)
    if lines:
        print("Targets (fig1a; warm median <= 5 ms and p90 <= 10 ms per phase, wall <= 10x myopic, fallbacks <= 1 %):")
        print("\n".join(lines))
    doc["markdown"] = text
    doc["target_lines"] = lines
    atomic_write_json(args.out, doc)
    print(f"\nwrote {args.out} ({doc['elapsed_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
