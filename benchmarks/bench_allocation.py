"""Sensor allocation for large teams (issue 14): quality against exhaustive search, speed, memory.

A report, never a test: exits 0 whether the targets are met or not. Prints a table
(section, quantity, measured, target, met) and writes ``benchmarks/results_allocation.json``
(atomically) with the machine, the load average and the raw distributions.

Sections:

``quality``
    ``allocate(method="greedy")`` against ``method="exhaustive"`` (every permissible
    combination through the compiled CasADi model) on seeded random geometries, K = 4..8,
    with the paper's noise and with sigma_S = 5e-8 s (Fig. 2). Half the geometries scatter
    the UAVs at random bearings 3-40 km from the emitter, half cluster them in a 6 km square
    10-40 km out (a team flying in); every third carries a prior (cumulative mode: information
    gathered so far, strong along one axis). Both dets come from ``models.hybrid_fim``.
    Targets: det ratio >= 0.98 on >= 95 % of the geometries, >= 0.90 on all.
``beyond``
    The same for K = 10 and 12, against a brute-force enumeration of all 3^K assignments on
    the closed forms (numpy, in chunks; the closed forms equal ``models.hybrid_fim``, see
    ``tests/test_allocation_scaling.py``). No target.
``speed``
    ``allocate`` median over random geometries, after the first call of a structure (whose
    time is reported apart): K = 3 (auto = exhaustive, Table I) interleaved with the
    ``allocate`` of before this change (a verbatim copy below: the same compiled CasADi
    function), target within 10 % of it; K = 12 and K = 20 (auto = greedy), target <= 20 ms.
``loop``
    ``simulate`` of one dynamic team of 16 UAVs (4 x 4 grid, 600 m apart, 40 km out, the
    paper's noise with sigma_S = 5e-8), 60 steps, from a cold start (every function of the
    new structures built during the run): wall time (target well under a minute: <= 30 s)
    and the per-step allocation time (``SimulationResult.allocation_time``).
``memory``
    ``tracemalloc`` peak of one ``allocate`` call of 20 UAVs (target <= 10 MB: 3^20
    combinations would be gigabytes), and the resident set size before and after a
    closed loop of a 20-UAV dynamic team (no target; most of it is the compiled functions the
    estimator and the planner keep per sensor combination met).

Usage::

    .venv/bin/python benchmarks/bench_allocation.py [--quick] [--out PATH] [--only quality speed ...]
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import sys
import time
import tracemalloc
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
if str(HERE.parent) not in sys.path:  # run from a checkout without installing
    sys.path.insert(1, str(HERE.parent))

import numpy as np  # noqa: E402

from _common import atomic_write_json, interleaved, load_average, machine_info, row, stats  # noqa: E402

DEFAULT_OUT = HERE / "results_allocation.json"
FORMAT = "uavplan-benchmarks-allocation"
SIGMA_AOA = 2 * math.pi * 1e-5 / 180


def noises():
    from models import NoiseModel

    return {
        "paper": NoiseModel(sigma_aoa=SIGMA_AOA, sigma_tdoa=0.0015, sigma_sc=1e-7),
        "sigma_S=5e-8": NoiseModel(sigma_aoa=SIGMA_AOA, sigma_tdoa=0.0015, sigma_sc=5e-8),
    }


def geometry(rng, K: int, n: int):
    """Geometry ``n`` of a seeded family: (uav_positions (K, 2), emitter (2,), family name); odd n scattered, even clustered."""
    emitter = rng.normal(size=2) * 1000
    if n % 2:
        bearing = rng.uniform(-np.pi, np.pi, K)
        distance = rng.uniform(3, 40, K) * 1000
        P = emitter + distance[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=1)
    else:
        bearing = rng.uniform(-np.pi, np.pi)
        centre = emitter + rng.uniform(10, 40) * 1000 * np.array([np.cos(bearing), np.sin(bearing)])
        P = centre + rng.uniform(-3000, 3000, (K, 2))
    return P, emitter, ("scattered" if n % 2 else "clustered")


def prior_for(P, emitter, noise, rng):
    from models import hybrid_fim

    scale = np.trace(hybrid_fim(P, ("AOA",) * P.shape[0], emitter, noise))
    return np.diag([1.0, 1e-3]) * scale * rng.uniform(0.1, 10)


def distribution(ratios) -> dict:
    r = np.asarray(ratios, dtype=float)
    return {
        "n": int(r.size),
        "min": float(r.min()),
        "p1": float(np.percentile(r, 1)),
        "p5": float(np.percentile(r, 5)),
        "median": float(np.median(r)),
        "share_ge_0.98": float(np.mean(r >= 0.98)),
        "share_exact": float(np.mean(r >= 1 - 1e-9)),
        "histogram": {f">= {lo}": int(np.sum(r >= lo)) for lo in (1 - 1e-9, 0.999, 0.99, 0.98, 0.95, 0.90)},
    }


# --------------------------------------------------------------------------------------------
# sections


def section_quality(args) -> dict:
    from models import hybrid_fim
    from planner import allocate

    rows, details = [], {}
    n_geo = 40 if args.quick else 200
    for name, noise in noises().items():
        for K in range(4, 9):
            rng = np.random.default_rng(1000 * K + len(name))
            ratios, by_family, times = [], {"scattered": [], "clustered": [], "prior": []}, []
            for n in range(n_geo):
                P, s, family = geometry(rng, K, n)
                prior = prior_for(P, s, noise, rng) if n % 3 == 0 else None
                best = allocate(P, s, noise, method="exhaustive", fim_prior=prior)
                t0 = time.perf_counter()
                found = allocate(P, s, noise, method="greedy", fim_prior=prior)
                times.append(time.perf_counter() - t0)
                zero = np.zeros((2, 2)) if prior is None else prior
                ratio = np.linalg.det(zero + hybrid_fim(P, found, s, noise)) / np.linalg.det(zero + hybrid_fim(P, best, s, noise))
                ratios.append(float(ratio))
                by_family[family].append(float(ratio))
                if prior is not None:
                    by_family["prior"].append(float(ratio))
            d = distribution(ratios)
            d["by_family"] = {k: distribution(v) for k, v in by_family.items() if v}
            d["greedy_time"] = stats(times)
            details[f"{name} K={K}"] = d
            note = f"{d['n']} geometries; min {d['min']:.4f}, p5 {d['p5']:.4f}, exact on {100 * d['share_exact']:.0f} %"
            rows.append(row("quality", f"K={K} {name}: share with det ratio >= 0.98", d["share_ge_0.98"], "", 0.95, ">=", note))
            rows.append(row("quality", f"K={K} {name}: min det ratio", d["min"], "", 0.90, ">="))
    return {"name": "quality", "rows": rows, "details": details}


def _brute_force_det(P, s, noise, prior) -> float:
    """The largest det over every permissible assignment, on the closed forms (numpy, in chunks)."""
    from planner.allocation.greedy import _Information, _det, _information, _permissible_counts

    info = _Information(P, s, noise.as_vector())
    K = info.K
    pr = np.array([prior[0, 0], prior[0, 1], prior[1, 1]])
    tail_n = min(K, 9)
    tail = np.array(list(itertools.product(range(3), repeat=tail_n)))
    best = -np.inf
    for head in itertools.product(range(3), repeat=K - tail_n):
        codes = np.concatenate([np.broadcast_to(np.array(head, dtype=int), (tail.shape[0], K - tail_n)), tail], axis=1)
        onehot = (codes[None, :, :] == np.arange(3)[:, None, None]).astype(float)
        sums = np.einsum("kcj,kjd->kcd", onehot, info.terms)
        dets = _det(pr + _information(sums).sum(axis=0))
        ok = _permissible_counts(np.rint(sums[..., 0]).astype(int).T)
        best = max(best, float(np.where(ok, dets, -np.inf).max()))
    return best


def section_beyond(args) -> dict:
    from planner import allocate
    from planner.allocation import closed_form_fim

    rows, details = [], {}
    for name, noise in noises().items():
        for K, n_geo in ((10, 6 if args.quick else 30), (12, 2 if args.quick else 10)):
            rng = np.random.default_rng(77 * K + len(name))
            ratios = []
            for n in range(n_geo):
                P, s, _ = geometry(rng, K, n)
                prior = prior_for(P, s, noise, rng) if n % 3 == 0 else np.zeros((2, 2))
                found = allocate(P, s, noise, method="greedy", fim_prior=prior)
                ratios.append(float(np.linalg.det(prior + closed_form_fim(P, found, s, noise)) / _brute_force_det(P, s, noise, prior)))
            d = distribution(ratios)
            details[f"{name} K={K}"] = d
            rows.append(row("beyond", f"K={K} {name}: min det ratio (vs 3^{K} enumeration)", d["min"], "",
                            note=f"{d['n']} geometries; exact on {100 * d['share_exact']:.0f} %, >= 0.98 on {100 * d['share_ge_0.98']:.0f} %"))
    return {"name": "beyond", "rows": rows, "details": details}


def allocate_before(uav_positions, emitter, noise, combinations=None, *, fim_prior=None):
    """``allocate`` as it was before issue 14 (commit 4a06329): the K = 3 baseline (its input checks, the same then, now shared)."""
    from models._checks import as_sensors
    from models.noise import NoiseModel
    from planner.allocation import allocation_dets, permissible_combinations, _team_points

    if not isinstance(noise, NoiseModel):
        raise TypeError(f"noise must be a NoiseModel, got {type(noise).__name__}")
    P, s, K = _team_points(uav_positions, emitter)
    if combinations is None:
        combos = permissible_combinations(K)
    elif isinstance(combinations, (str, bytes)) or not hasattr(combinations, "__iter__"):
        raise TypeError(f"combinations must be a sequence of sensor combinations, got {type(combinations).__name__} {combinations!r}")
    else:
        combos = tuple(as_sensors(c, K, name=f"combinations[{n}]") for n, c in enumerate(combinations))
        if not combos:
            raise ValueError("combinations must hold at least one sensor combination, got none")
    dets = allocation_dets(P, s, noise, combos, fim_prior)
    dets = np.where(np.isfinite(dets), dets, -np.inf)
    return combos[int(np.argmax(dets))]


def _cycling(fn, cases):
    """A zero-argument callable that calls ``fn(*case)`` for the next case each time."""
    state = {"i": 0}

    def call():
        case = cases[state["i"] % len(cases)]
        state["i"] += 1
        return fn(*case)

    return call


def section_speed(args) -> dict:
    from planner import allocate

    noise = noises()["sigma_S=5e-8"]
    rows, details = [], {}
    rng = np.random.default_rng(5)
    rounds = 10 if args.quick else 40
    # K = 3: the new allocate against the one before, interleaved (same load).
    cases3 = []
    for n in range(16):
        P, s, _ = geometry(rng, 3, n)
        cases3.append((P, s, noise))
    for case in cases3:
        assert allocate(*case) == allocate_before(*case)
    times = interleaved({"new": _cycling(allocate, cases3), "before": _cycling(allocate_before, cases3)},
                        {"new": 10, "before": 10}, rounds=rounds)
    new, before = stats(times["new"]), stats(times["before"])
    details["K=3"] = {"new": new, "before": before}
    rows.append(row("speed", "allocate K=3 before this change (baseline), median", before["median"], "us"))
    rows.append(row("speed", "allocate K=3 (auto = exhaustive, Table I), median", new["median"], "us", 1.10 * before["median"], "<=",
                    f"{new['median'] / before['median']:.2f}x the baseline; target within 10 %"))
    for K in (12, 20):
        cases = []
        for n in range(16):
            P, s, _ = geometry(rng, K, n)
            cases.append((P, s, noise))
        t0 = time.perf_counter()
        allocate(*cases[0])
        first = time.perf_counter() - t0
        t = interleaved({"greedy": _cycling(allocate, cases)}, {"greedy": 4}, rounds=max(rounds // 2, 5), warmup=2)["greedy"]
        st = stats(t)
        # CPU time of the same calls: less sensitive than wall time to waiting for a busy core.
        cpu = []
        for case in cases * 2:
            c0 = time.process_time()
            allocate(*case)
            cpu.append(time.process_time() - c0)
        cpu = stats(cpu)
        details[f"K={K}"] = {"greedy": st, "greedy_cpu": cpu, "first_call_s": first}
        rows.append(row("speed", f"allocate K={K} (auto = greedy), median", st["median"], "ms", 20e-3, "<=",
                        f"p90 {st['p90'] * 1e3:.1f} ms, max {st['max'] * 1e3:.1f} ms; CPU time median {cpu['median'] * 1e3:.1f} ms; "
                        f"first call {first * 1e3:.1f} ms"))
    return {"name": "speed", "rows": rows, "details": details}


def grid_team(K: int, columns: int = 4):
    from planner import load_scenario

    base = load_scenario(HERE.parent / "examples" / "scenarios" / "dynamic12.toml")
    rows_n = -(-K // columns)
    xs = 36e3 + 600 * (np.arange(columns) - (columns - 1) / 2)
    ys = 18.5e3 + 600 * (np.arange(rows_n) - (rows_n - 1) / 2)
    P = np.array([[x, y] for y in ys for x in xs])[:K]
    team = base.teams[0].replace(uav_positions=P, uav_headings=None)
    return base.replace(teams=(team,), name=f"dynamic{K}")


def section_loop(args) -> dict:
    from planner import simulate

    scenario = grid_team(16)
    t0 = time.perf_counter()
    r = simulate(scenario, steps=60, seed=0)
    wall = time.perf_counter() - t0
    alloc = stats(r.allocation_time)
    distinct = len({tuple(s) for s in r.sensors})
    details = {"wall_s": wall, "allocation_time": alloc, "allocation_total_s": float(r.allocation_time.sum()),
               "planning_time": stats(r.planning_time), "distinct_combinations": distinct}
    rows = [
        row("loop", "16-UAV dynamic team, 60 steps, wall (cold)", wall, "s", 30.0, "<=",
            f"{distinct} distinct combinations; allocation {r.allocation_time.sum():.2f} s of it"),
        row("loop", "16-UAV dynamic team, allocation per step, median", alloc["median"], "ms",
            note=f"p90 {alloc['p90'] * 1e3:.1f} ms, max {alloc['max'] * 1e3:.1f} ms"),
    ]
    return {"name": "loop", "rows": rows, "details": details}


def _rss() -> int:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def section_memory(args) -> dict:
    from models._checks import COMPILED_CACHE_SIZE
    from planner import allocate, simulate

    noise = noises()["sigma_S=5e-8"]
    rng = np.random.default_rng(8)
    P, s, _ = geometry(rng, 20, 0)
    allocate(P, s, noise)
    tracemalloc.start()
    allocate(P, s, noise, fim_prior=np.eye(2) * 1e-6)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    steps = 100 if args.quick else 400
    before = _rss()
    r = simulate(grid_team(20, columns=5), steps=steps, seed=0)
    after = _rss()
    distinct = len({tuple(x) for x in r.sensors})
    details = {"allocate_peak_bytes": peak, "rss_before": before, "rss_after": after, "loop_steps": steps, "distinct_combinations": distinct,
               "allocation_time": stats(r.allocation_time)}
    rows = [
        row("memory", "allocate K=20: tracemalloc peak", peak / 1e6, "MB", 10.0, "<="),
        row("memory", f"20-UAV dynamic loop, {steps} steps: RSS growth", (after - before) / 1e6, "MB",
            note=f"{before / 1e6:.0f} -> {after / 1e6:.0f} MB; {distinct} distinct combinations (the estimator and planner compile per "
                 f"combination, at most {COMPILED_CACHE_SIZE} kept per builder)"),
    ]
    return {"name": "memory", "rows": rows, "details": details}


SECTIONS = {"quality": section_quality, "beyond": section_beyond, "speed": section_speed, "loop": section_loop, "memory": section_memory}


def main(argv=None) -> int:
    from run import table

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: fewer geometries, repeats and steps")
    parser.add_argument("--only", nargs="+", choices=list(SECTIONS), metavar="SECTION", help=f"some of {', '.join(SECTIONS)}")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON output path")
    args = parser.parse_args(argv)
    machine = machine_info()
    print(f"allocation benchmarks on {machine['hostname']}: {machine['cpu_model']}, {machine['usable_cores']} usable cores; "
          f"load {machine['load_average']}" + (" [--quick]" if args.quick else ""), flush=True)
    results, rows = {}, []
    for key in args.only or list(SECTIONS):
        print(f"-- {key} ...", end=" ", flush=True)
        load0, t0 = load_average(), time.perf_counter()
        res = SECTIONS[key](args)
        res.update(elapsed_s=time.perf_counter() - t0, load_average_before=load0, load_average_after=load_average())
        results[key] = res
        rows += res["rows"]
        print(f"{res['elapsed_s']:.1f} s, load {load0[0]:.2f} -> {res['load_average_after'][0]:.2f}" if load0 else "", flush=True)
    print()
    print(table(rows))
    document = {"format": FORMAT, "format_version": 1, "machine": machine, "quick": bool(args.quick), "sections": results, "table": rows,
                "missed_targets": [f"{r['section']}: {r['quantity']}" for r in rows if r["met"] is False]}
    atomic_write_json(args.out, document)
    print(f"\nwrote {args.out} ({len(rows)} rows, {len(document['missed_targets'])} target(s) missed)")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("MPLBACKEND", "Agg")
    sys.exit(main())
