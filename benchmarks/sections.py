"""The six benchmark sections of issue 6. Each returns ``{"name", "rows", "details", "profiles"}``.

Times are seconds throughout (``rows`` carry a display unit). Every ratio compares numbers
measured in this process, interleaved where they are micro-benchmarks.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing
import os
import resource
import threading
import time

import numpy as np

import numpy_baseline as nb
from _common import call_parts, flat_sensors, interleaved, lifted_problem, load_average, profile, row, scenario, stats, synthetic_scenario, team_sensors

US, MS = 1e-6, 1e-3


def _angle(a, b):
    return float(np.max(np.abs(nb.wrap(np.asarray(a) - np.asarray(b))))) if np.size(a) else 0.0


def _direction(g):
    return np.arctan2(g[:, 1], g[:, 0])


# =========================================================================== 1. myopic call


def _myopic_states(scn, run_steps: int, picks):
    """(label, P, H, S, sensors) at the scenario's start and at steps ``picks`` of a seeded myopic run."""
    from planner import simulate

    states = [("start", np.array(scn.uav_positions), np.array(scn.uav_headings), np.array(scn.initial_guesses), flat_sensors(scn))]
    if picks:
        run = simulate(scn, steps=run_steps, seed=0)
        for k in picks:
            states.append((f"k={k}", run.positions[k].copy(), run.headings[k].copy(), run.estimates[k].copy(), tuple(run.sensors[k])))
    return states


def section_myopic(cfg) -> dict:
    from planner import MyopicPlanner
    from planner.scenario.layout import check_plan_inputs

    quick = cfg.quick
    scn = scenario("fig1e_mixed.toml")
    picks = (100, 200) if quick else (100, 200, 400, 600)
    states = _myopic_states(scn, max(picks), picks)
    exact = MyopicPlanner(scn)
    fd = MyopicPlanner(scn, gradient="finite-difference")
    prob = nb.Problem(scn)
    rounds = 5 if quick else 20
    per_round = {"plan": 60 if quick else 100, "_plan": 60 if quick else 100, "fd_planner": 4 if quick else 10,
                 "numpy_fd": 4 if quick else 10, "numpy_fd_batched": 8 if quick else 20}
    samples = {name: [] for name in per_round}
    per_state = []
    agreement = []
    for label, P, H, S, sensors in states:
        args = check_plan_inputs(exact.layout, P, H, S, sensors, None)
        _, _, _, ts, priors = args
        calls = {
            "plan": lambda: exact.plan(P, H, S, sensors),
            "_plan": lambda: exact._plan(*args),
            "fd_planner": lambda: fd._plan(*args),
            "numpy_fd": lambda: nb.fd_step(prob, P, H, S, ts, priors),
            "numpy_fd_batched": lambda: nb.fd_step_batched(prob, P, H, S, ts, priors),
        }
        got = interleaved(calls, per_round, rounds, warmup=10)
        for name, v in got.items():
            samples[name].extend(v.tolist())
        per_state.append({"state": label, **{name: stats(v)["median"] for name, v in got.items()}})
        # Sanity: the same step from every implementation.
        plan = exact.plan(P, H, S, sensors)
        fast = exact._plan(*args)
        fplan = fd._plan(*args)
        bp, bh, bg = nb.fd_step(prob, P, H, S, ts, priors)
        cp, ch, cg = nb.fd_step_batched(prob, P, H, S, ts, priors)
        agreement.append({
            "state": label,
            "keep_out_active": bool(plan.keep_out_active.any()),
            "singular": bool(plan.singular.any()),
            "plan_vs__plan_max_position_diff_m": float(np.abs(plan.positions - fast.positions).max()),
            "numpy_vs_exact_heading_deg": math.degrees(_angle(bh, plan.headings)),
            "numpy_vs_exact_gradient_direction_deg": math.degrees(_angle(_direction(bg), _direction(plan.gradients))),
            "numpy_vs_exact_max_position_diff_m": float(np.abs(bp - plan.positions).max()),
            "numpy_batched_vs_numpy_heading_deg": math.degrees(_angle(ch, bh)),
            "fd_planner_vs_exact_heading_deg": math.degrees(_angle(fplan.headings, plan.headings)),
        })
    st = {name: stats(v) for name, v in samples.items()}
    med = {name: s["median"] for name, s in st.items()}
    worst_heading = max(a["numpy_vs_exact_heading_deg"] for a in agreement if not a["keep_out_active"])
    worst_dir = max(a["numpy_vs_exact_gradient_direction_deg"] for a in agreement if not a["keep_out_active"])
    worst_fd = max(a["fd_planner_vs_exact_heading_deg"] for a in agreement)
    S_ = "1"
    rows = [
        row(S_, "plan() public, median", med["plan"], "us", 50 * US),
        row(S_, "plan() public, p90 / max", st["plan"]["p90"], "us", note=f"max {st['plan']['max'] / US:.0f} us"),
        row(S_, "_plan() validated args, median", med["_plan"], "us", 50 * US),
        row(S_, "_plan() validated args, p90 / max", st["_plan"]["p90"], "us", note=f"max {st['_plan']['max'] / US:.0f} us"),
        row(S_, "(a) finite-difference planner, median", med["fd_planner"], "us"),
        row(S_, "(b) numpy FD step, median", med["numpy_fd"], "us"),
        row(S_, "(b') numpy FD step, batched, median", med["numpy_fd_batched"], "us"),
        row(S_, "speed-up plan() vs (a)", med["fd_planner"] / med["plan"], "x"),
        row(S_, "speed-up plan() vs (b)", med["numpy_fd"] / med["plan"], "x", 10.0, ">="),
        row(S_, "speed-up _plan() vs (b)", med["numpy_fd"] / med["_plan"], "x", 10.0, ">="),
        row(S_, "speed-up plan() vs (b')", med["numpy_fd_batched"] / med["plan"], "x"),
        row(S_, "sanity: (b) vs exact heading, max", worst_heading, "deg", 0.5,
            note=f"gradient direction max {worst_dir:.2g} deg; (a) vs exact {worst_fd:.2g} deg"),
    ]
    details = {
        "scenario": "fig1e_mixed.toml (2 teams of 3: SC,SC,AOA and TDOA,TDOA,AOA; 3 threats)",
        "states": [s[0] for s in states],
        "samples_per_state": {k: rounds * v for k, v in per_round.items()},
        "stats": st,
        "per_state_median": per_state,
        "agreement": agreement,
        "note": "medians pool all states; calls interleaved round by round; gc off while timing",
    }
    profiles = {}
    if cfg.profile or med["plan"] > 50 * US:
        P, H, S, sensors = states[0][1:]
        profiles["plan() public, 20000 calls at the start state"] = profile(lambda: exact.plan(P, H, S, sensors), n=20000, top=14)
        args = check_plan_inputs(exact.layout, P, H, S, sensors, None)
        kernel = exact._kernel(args[3])
        prior_block = args[4].transpose(1, 0, 2).reshape(2, -1)
        parts = interleaved({
            "check_plan_inputs": lambda: check_plan_inputs(exact.layout, P, H, S, sensors, None),
            "_plan": lambda: exact._plan(*args),
            "kernel": lambda: kernel(P, H, S, prior_block),
            "eval": lambda: kernel._eval(),
        }, dict.fromkeys(("check_plan_inputs", "_plan", "kernel", "eval"), 200), rounds=20, warmup=50)
        m = {k: float(np.median(v)) for k, v in parts.items()}
        t_check, t_fast, t_kernel, t_eval = m["check_plan_inputs"], m["_plan"], m["kernel"], m["eval"]
        details["breakdown_us"] = {
            "check_plan_inputs": t_check / US,
            "_plan total": t_fast / US,
            "kernel call (copy in + eval + copy out)": t_kernel / US,
            "compiled evaluation alone (buffer eval)": t_eval / US,
        }
        profiles["plan() time breakdown (medians, us)"] = "\n".join(f"{k:>42}: {v:7.2f}" for k, v in details["breakdown_us"].items())
    return {"name": "Myopic planning call, 2 teams of 3 (fig1e)", "rows": rows, "details": details, "profiles": profiles}


# =========================================================================== 2. scaling


def section_scaling(cfg) -> dict:
    from planner import MyopicPlanner
    from planner.scenario.layout import check_plan_inputs

    counts = (1, 5, 20) if cfg.quick else (1, 5, 20, 50)
    results = []
    S_ = "2"
    rows = []
    for n in counts:
        scn = synthetic_scenario(n)
        pl = MyopicPlanner(scn)
        P, H, S, sensors = np.array(scn.uav_positions), np.array(scn.uav_headings), np.array(scn.initial_guesses), flat_sensors(scn)
        args = check_plan_inputs(pl.layout, P, H, S, sensors, None)
        ts, priors = args[3], args[4]
        t0 = time.perf_counter()
        first = pl._plan(*args)  # builds and wraps the compiled step for this structure
        build = time.perf_counter() - t0
        prob = nb.Problem(scn)
        expect = 25e-6 * n + 0.6e-6 * n * n  # rough per-call time, to size the repeats
        reps = int(np.clip(0.4 / expect, 20, 2000)) if not cfg.quick else int(np.clip(0.1 / expect, 10, 500))
        rounds = 10 if reps >= 100 else 5
        per = max(2, reps // rounds)
        nb_per = max(2, per // 40)
        calls = {
            "plan": lambda: pl.plan(P, H, S, sensors),
            "_plan": lambda: pl._plan(*args),
            "numpy_fd": lambda: nb.fd_step(prob, P, H, S, ts, priors),
        }
        got = interleaved(calls, {"plan": per, "_plan": per, "numpy_fd": nb_per}, rounds, warmup=3)
        st = {k: stats(v) for k, v in got.items()}
        plan = pl.plan(P, H, S, sensors)
        bp, bh, _ = nb.fd_step(prob, P, H, S, ts, priors)
        results.append({
            "teams": n,
            "uavs": 3 * n,
            "pair_factors": 3 * n * (3 * n - 1) // 2,
            "inter_team_pair_factors": 9 * n * (n - 1) // 2,
            "build_s": build,
            "stats": st,
            "keep_out_active": bool(first.keep_out_active.any()),
            "singular": bool(first.singular.any()),
            "numpy_vs_exact_heading_deg": math.degrees(_angle(bh, plan.headings)),
        })
    t = np.array([r["stats"]["_plan"]["median"] for r in results])
    tp = np.array([r["stats"]["plan"]["median"] for r in results])
    N = np.array(counts, dtype=float)
    coef = np.linalg.lstsq(np.column_stack([np.ones_like(N), N, N * N]), t, rcond=None)[0] if len(N) >= 3 else [np.nan] * 3
    for i, r in enumerate(results):
        n = r["teams"]
        growth = "" if i == 0 else f"x{t[i] / t[i - 1]:.2f} for x{n / results[i - 1]['teams']:.0f} teams"
        target = 5 * MS if n == 50 else None
        rows.append(row(S_, f"{n} teams: plan() median", tp[i], "ms" if tp[i] > 1e-3 else "us", target))
        rows.append(row(S_, f"{n} teams: _plan() median", t[i], "ms" if t[i] > 1e-3 else "us", target,
                        note=f"p90 {r['stats']['_plan']['p90'] / US:.0f} us, max {r['stats']['_plan']['max'] / US:.0f} us; {growth}".rstrip("; ")))
        rows.append(row(S_, f"{n} teams: speed-up _plan() vs (b)", r["stats"]["numpy_fd"]["median"] / t[i], "x"))
        rows.append(row(S_, f"{n} teams: build (first call)", r["build_s"], "s"))
    a, b, c = (float(x) for x in coef)
    nmax = counts[-1]
    rows.append(row(S_, "fit t = a + b N + c N^2: b (per team)", b, "us",
                    note=f"a {a / US:.1f} us, c {c / US:.3f} us/team^2; at N={nmax} the N^2 part is {c * nmax**2 / t[-1]:.0%}"))
    if cfg.quick:
        rows.append(row(S_, "50 teams: _plan() median", None, "ms", note="skipped with --quick (its build takes ~6 s)"))
    details = {
        "scenarios": "synthetic: teams of 3 on a 60 km grid, own emitter each, 3 threats; sensors cycle "
                     "SC,SC,AOA / TDOA,TDOA,AOA / AOA x3 / SC x3 / TDOA x3",
        "results": results,
        "fit_seconds": {"a": a, "b_per_team": b, "c_per_team2": c},
        "note": "build = the first planning call of a new structure (CasADi graph, gradient, Function, buffers)",
    }
    profiles = {}
    worst = results[-1]
    if cfg.profile or (worst["teams"] == 50 and worst["stats"]["_plan"]["median"] > 5 * MS):
        scn = synthetic_scenario(worst["teams"])
        pl = MyopicPlanner(scn)
        P, H, S, sensors = np.array(scn.uav_positions), np.array(scn.uav_headings), np.array(scn.initial_guesses), flat_sensors(scn)
        pl.plan(P, H, S, sensors)
        profiles[f"plan() at {worst['teams']} teams, 200 calls"] = profile(lambda: pl.plan(P, H, S, sensors), n=200, top=10)
    return {"name": "Scaling of the myopic call with the number of teams", "rows": rows, "details": details, "profiles": profiles}


# =========================================================================== 3. estimator


def section_estimator(cfg) -> dict:
    from bench_estimation import PAPER, uav_positions
    from models import NoiseModel, measure
    from planner.estimation import HybridMLE, hybrid_mle

    sensors = ("SC", "SC", "AOA")
    noise = NoiseModel(**PAPER)
    emitter = np.array([1.0e3, -2.0e3])
    guess = emitter + [1500.0, 1200.0]
    checkpoints = (10, 100, 1000, 10000)
    steps = checkpoints[-1]
    # Warm-up: compile every kernel the estimator uses (not timed).
    rng = np.random.default_rng(99)
    warm = HybridMLE(noise, guess)
    for k in range(1, 40):
        warm.add(measure(uav_positions(k, emitter), sensors, emitter, noise, rng))
        warm.update()
    hybrid_mle(warm.measurements, guess, noise, covariance_at=warm.covariance_points)

    rng = np.random.default_rng(0)
    mle = HybridMLE(noise, guess)
    t_add = np.zeros(steps)
    t_upd = np.zeros(steps)
    relin = np.zeros(steps, dtype=int)
    checks = []
    clock = time.perf_counter
    for k in range(1, steps + 1):
        meas = measure(uav_positions(k, emitter), sensors, emitter, noise, rng)
        t0 = clock()
        mle.add(meas)
        t1 = clock()
        est = mle.update()
        t2 = clock()
        t_add[k - 1], t_upd[k - 1] = t1 - t0, t2 - t1
        relin[k - 1] = mle.relinearizations
        if k in checkpoints:
            records, points = mle.measurements, mle.covariance_points
            reps = 1 if (cfg.quick or k >= 10000) else 3
            tb = []
            for _ in range(reps):
                t0 = clock()
                batch = hybrid_mle(records, guess, noise, covariance_at=points)
                tb.append(clock() - t0)
            err = float(np.hypot(*(batch.position - emitter)))
            dev = float(np.hypot(*(est.position - batch.position)))
            lo = k - max(10, k // 10)
            window = slice(lo, k)
            checks.append({
                "k": k,
                "window": [lo + 1, k],
                "update": stats(t_upd[window]),
                "add": stats(t_add[window]),
                "add_plus_update_mean": float(np.mean(t_add[window] + t_upd[window])),
                "batch_s": float(np.median(tb)),
                "batch_error_m": err,
                "deviation_m": dev,
                "deviation_over_error": dev / err if err > 0 else math.inf,
                "relinearizations_so_far": int(mle.relinearizations),
                "success": bool(est.success and batch.success),
            })
    S_ = "3"
    rows = []
    for c in checks:
        k = c["k"]
        tgt = 2 * MS if k == 10000 else None
        rows.append(row(S_, f"k={k}: update median", c["update"]["median"], "ms", tgt,
                        note=f"p90 {c['update']['p90'] / MS:.3f} ms, max {c['update']['max'] / MS:.2f} ms over updates {c['window'][0]}-{k}"))
        rows.append(row(S_, f"k={k}: update mean (amortised)", c["update"]["mean"], "ms", tgt))
        rows.append(row(S_, f"k={k}: speed-up vs batch hybrid_mle", c["batch_s"] / c["update"]["median"], "x",
                        note=f"batch {c['batch_s'] / MS:.2f} ms"))
        rows.append(row(S_, f"k={k}: |s_inc - s_batch| / |s_batch - s|", c["deviation_over_error"], "", 1e-6,
                        note=f"error {c['batch_error_m']:.3g} m, converged {c['success']}"))
    after = t_upd[10:]
    rows.append(row(S_, "all updates after the 10th: max", float(after.max()), "ms",
                    note=f"99th pct {np.percentile(after, 99) / MS:.2f} ms; re-expansions {mle.relinearizations}"))
    details = {
        "setup": "bench_estimation.py closed loop: 3 UAVs (SC,SC,AOA) inbound from 20 km, then circling at 8 km; paper noise; "
                 "one record per step; window = the last max(10, k/10) updates up to k; kernels compiled in a warm-up run",
        "checkpoints": checks,
        "update_times_percentiles_ms": {p: float(np.percentile(after, p) / MS) for p in (50, 90, 99, 99.9)},
        "relinearization_steps": [int(i + 1) for i in np.flatnonzero(np.diff(np.concatenate([[0], relin])))],
    }
    profiles = {}
    last = checks[-1]
    if cfg.profile or last["update"]["median"] > 2 * MS:
        profiles["HybridMLE.update x200 at k=10000"] = profile(lambda: mle.update(), n=200, top=12)
    return {"name": "Incremental hybrid MLE update", "rows": rows, "details": details, "profiles": profiles}


# =========================================================================== 4. closed loop


def section_closed_loop(cfg) -> dict:
    from planner import MyopicPlanner, RecedingHorizonPlanner, simulate

    scn = scenario("fig1a_sc_sc.toml")
    full = 3000
    S_ = "4"
    my_steps = 1000 if cfg.quick else full
    my_reps = 1 if cfg.quick else 3
    hz_steps = 60 if cfg.quick else full
    simulate(scn, steps=20, seed=123)  # warm-up: compile the kernels
    walls, plans = [], []
    for rep in range(my_reps):
        t0 = time.perf_counter()
        res = simulate(scn, steps=my_steps, seed=rep)
        walls.append(time.perf_counter() - t0)
        plans.append(float(res.planning_time.sum()))
    scale = full / my_steps
    wall = stats(walls)
    fd_planner = MyopicPlanner(scn, gradient="finite-difference")
    simulate(scn, steps=5, seed=123, gradient="finite-difference", planner=fd_planner)
    fd_steps = my_steps
    t0 = time.perf_counter()
    fd_res = simulate(scn, steps=fd_steps, seed=0, gradient="finite-difference", planner=fd_planner)
    fd_wall = time.perf_counter() - t0
    fd_scale = full / fd_steps

    hp = RecedingHorizonPlanner(scn, horizon=20, jit=False)
    solver_label = _solver_label(hp)
    t0 = time.perf_counter()
    problem = hp.problem(team_sensors(scn))
    hz_build_call = time.perf_counter() - t0
    solver_creation = _create_solver(hp, problem)
    t0 = time.perf_counter()
    hz = simulate(scn, steps=hz_steps, mode="horizon", seed=0, planner=hp)
    hz_wall = time.perf_counter() - t0
    hz_scale = full / hz_steps
    def proj(n, scale_):
        return f"projected from {n} steps; " if scale_ != 1 else ""

    rows = [
        row(S_, f"myopic {full} steps: total wall, median", wall["median"] * scale, "s", 5.0,
            note=proj(my_steps, scale) + f"p90 {wall['p90'] * scale:.2f} s, max {wall['max'] * scale:.2f} s over {my_reps} run(s)"),
        row(S_, "myopic: planning share of wall", float(np.median(plans)) / wall["median"], "",
            note=f"planning {np.median(plans) * scale:.2f} s of {wall['median'] * scale:.2f} s; the rest is measurement, MLE, bookkeeping"),
        row(S_, f"myopic FD planner {full} steps: total wall", fd_wall * fd_scale, "s",
            note=proj(fd_steps, fd_scale) + f"exact is {fd_wall * fd_scale / (wall['median'] * scale):.2f}x faster in the loop"),
        row(S_, f"horizon H=20 ({solver_label}) {full} steps: total wall", hz_wall * hz_scale, "s", 60.0,
            note=proj(hz_steps, hz_scale) + f"NLP build {problem.build_time:.2f} s and solver creation {solver_creation:.2f} s not included; "
                 f"{hz_wall * hz_scale / (wall['median'] * scale):.0f}x the myopic wall (benchmarks/bench_horizon.py: every solver, by phase)"),
        row(S_, "horizon: planning share of wall", float(hz.planning_time.sum()) / hz_wall, "",
            note=f"{hp.solver} {hz.solver_time.sum() / hz_wall:.0%} of wall; fallbacks {int(hz.fallback.sum())} of {hz_steps}; "
                 f"median call {np.median(hz.planning_time) / MS:.1f} ms"),
    ]
    details = {
        "scenario": "fig1a_sc_sc.toml",
        "myopic": {"steps": my_steps, "runs": my_reps, "wall_s": walls, "planning_s": plans, "projected_to": full},
        "myopic_finite_difference": {"steps": fd_steps, "wall_s": fd_wall, "planning_s": float(fd_res.planning_time.sum())},
        "horizon": {
            "solver": hp.solver, "jit": bool(hz.metadata.get("jit")), "steps": hz_steps, "wall_s": hz_wall, "planning_s": float(hz.planning_time.sum()),
            "solver_s": float(hz.solver_time.sum()), "build_s": problem.build_time, "problem_call_s": hz_build_call,
            "solver_creation_s": solver_creation,
            "fallbacks": int(hz.fallback.sum()), "iterations_median": float(np.median(hz.solver_iterations)) if hz_steps else None,
            "statuses": {s: int(n) for s, n in zip(*np.unique(hz.solver_status, return_counts=True))},
        },
    }
    profiles = {}
    if cfg.profile or wall["median"] * scale > 5.0:
        n = 500
        simulate(scn, steps=5, seed=1)
        profiles[f"simulate(fig1a, {n} steps, myopic), by own time"] = profile(lambda: simulate(scn, steps=n, seed=1), top=18)
        profiles[f"simulate(fig1a, {n} steps, myopic), by cumulative time"] = profile(lambda: simulate(scn, steps=n, seed=1), top=25, sort="cumulative")
    # Where along the run the horizon mode spends its time (phases of the mission).
    phases = []
    width = max(1, hz_steps // 10)
    emitters = np.array([t.emitter for t in scn.teams])
    for a in range(0, hz_steps, width):
        b = min(hz_steps, a + width)
        rng_km = np.linalg.norm(hz.positions[a:b] - emitters[hz.team_of_uav][None], axis=-1).mean() / 1e3
        phases.append({
            "steps": [a, b], "planning_s": float(hz.planning_time[a:b].sum()),
            "median_call_s": float(np.median(hz.planning_time[a:b])), "p90_call_s": float(np.percentile(hz.planning_time[a:b], 90)),
            "median_iterations": float(np.median(hz.solver_iterations[a:b])), "max_iterations": int(hz.solver_iterations[a:b].max()),
            "fallbacks": int(hz.fallback[a:b].sum()), "keep_out_steps": int(hz.keep_out_active[a:b].any(axis=1).sum()),
            "mean_range_km": float(rng_km),
        })
    details["horizon"]["phases"] = phases
    rest = hz_wall - float(hz.planning_time.sum())
    if cfg.profile or hz_wall * hz_scale > 60.0:
        lines = [f"horizon run ({solver_label}) of {hz_steps} steps: wall {hz_wall:.1f} s = planning {hz.planning_time.sum():.1f} s "
                 f"({hp.solver} {hz.solver_time.sum():.1f} s) + measurement/MLE/bookkeeping {rest:.1f} s; "
                 f"iterations total {int(hz.solver_iterations.sum())}, "
                 f"{hz.solver_time.sum() / max(int(hz.solver_iterations.sum()), 1) / MS:.2f} ms {hp.solver} per iteration",
                 f"{'steps':>11} {'plan s':>7} {'median ms':>9} {'p90 ms':>7} {'med it':>6} {'max it':>6} {'fallbk':>6} {'keepout':>7} {'range km':>8}"]
        for ph in phases:
            lines.append(f"{ph['steps'][0]:>5}-{ph['steps'][1]:<5} {ph['planning_s']:7.1f} {ph['median_call_s'] / MS:9.1f} "
                         f"{ph['p90_call_s'] / MS:7.1f} {ph['median_iterations']:6.0f} {ph['max_iterations']:6d} {ph['fallbacks']:6d} "
                         f"{ph['keep_out_steps']:7d} {ph['mean_range_km']:8.1f}")
        profiles["horizon closed loop, by phase of the run"] = "\n".join(lines)
        n = 30
        hp.reset()
        profiles[f"simulate(fig1a, {n} steps, horizon), by cumulative time"] = profile(
            lambda: simulate(scn, steps=n, mode="horizon", seed=1, planner=hp), top=12, sort="cumulative")
    return {"name": "Closed loop, fig1a, 3000 steps", "rows": rows, "details": details, "profiles": profiles}


# =========================================================================== 5. horizon call


def _solver_label(hp) -> str:
    """Which solver a horizon planner runs: "fatrop, JIT", "fatrop, VM" (CasADi's virtual machine) or "ipopt"."""
    if hp.solver == "fatrop":
        return "fatrop, JIT" if hp.jit is True else "fatrop, VM"
    return hp.solver


def _solver_of(hp, problem):
    """The CasADi solver Function the planner calls on ``problem`` (fatrop: created on first use; IPOPT: built with the NLP)."""
    if hp.solver == "fatrop":
        return problem.solver("fatrop", hp._form.options)
    return problem.solver


def _solver_stats(hp, problem) -> dict:
    """The statistics of the planner's last solve on ``problem`` (fatrop solves through a buffered kernel with its own memory)."""
    if hp.solver == "fatrop":
        return problem.solver_stats("fatrop", hp._form.options)
    return problem.solver.stats()


def _create_solver(hp, problem) -> float:
    """Create the solver of ``problem`` now (fatrop creates it on its first solve; JIT compiles there), timed, s."""
    t0 = time.perf_counter()
    _solver_of(hp, problem)
    return time.perf_counter() - t0


def _problem_in_force(hp, ts):
    """The NLP the planner's last call used (the horizon planner may keep several per constraint set)."""
    return hp.problem(ts, hp._constraints)


# fatrop's own timers (stats()["fatrop"]), per solve: search direction (the Riccati recursion), callbacks, the rest.
FATROP_TIMERS = ("compute_sd_time", "eval_hess_time", "eval_jac_time", "eval_grad_time", "eval_obj_time", "eval_cv_time", "initialization_time")
# The NLP callbacks (CasADi's names) of fatrop's evaluation timers.
FATROP_EVALS = {"hess_l": "hess", "jac_g": "jac", "grad_f": "grad", "f": "obj", "g": "cv"}


def _builds(hp) -> int:
    """NLPs ``hp`` and its team planners have built."""
    return hp.builds + sum(t.builds for t in hp.team_planners())


def _call_timers(planner, problem, plan) -> tuple[dict, dict]:
    """``(evals, fatrop timers)`` of ``planner``'s last solve on ``problem``, s."""
    # A plan IPOPT made (the default cold start, a rescue) has no fatrop statistics of its
    # own; before fatrop's first solve, asking for them raises (the planner took that for
    # a failed solve and fell back, so the first call recorded was the second).
    st = _solver_stats(planner, problem) if getattr(plan, "solver", planner.solver) == planner.solver else {}
    timers = {k: float(v) for k, v in st.get("fatrop", {}).items() if k in FATROP_TIMERS or k == "time_total"}
    if timers:  # fatrop's own per-solve timers: CasADi's t_wall_nlp_* of a buffered solver add up over all its calls
        evals = {name: timers.get(f"eval_{key}_time", 0.0) for name, key in FATROP_EVALS.items()}
    else:
        evals = {k[len("t_wall_nlp_"):]: float(v) for k, v in st.items() if k.startswith("t_wall_nlp_")}
    return evals, timers


def _record_calls(hp):
    """Make ``hp._plan`` record every call (inputs, plan, the solver's callback times and fatrop's timers, NLP rebuilds); returns the list.

    An instance attribute shadows the method, so :func:`planner.simulate` still sees a
    ``RecedingHorizonPlanner`` and calls the recorder.
    """
    calls = []
    method = type(hp)._plan

    def _plan(P, H, S, ts, priors):
        builds = _builds(hp)
        plan = method(hp, P, H, S, ts, priors)
        # Where the call planned the teams apart (split_teams), each team planner solved its own NLP:
        # their timers add up, and the sizes are the largest team NLP's.
        evals, timers, build_s, sizes = {}, {}, 0.0, []
        rebuilt = _builds(hp) > builds
        for planner, part_ts in call_parts(hp, ts):
            problem = _problem_in_force(planner, part_ts)
            e, t = _call_timers(planner, problem, plan)
            for total, part in ((evals, e), (timers, t)):
                for k, v in part.items():
                    total[k] = total.get(k, 0.0) + v
            build_s += problem.build_time if rebuilt else 0.0
            sizes.append((problem.n_x, problem.n_g))
        n_x, n_g = max(sizes)
        calls.append({"args": (P.copy(), H.copy(), S.copy(), ts, priors.copy()), "plan": plan, "evals": evals, "fatrop": timers,
                      "rebuilt": rebuilt, "build_s": build_s, "n_x": n_x, "n_g": n_g})
        return plan

    hp._plan = _plan
    return calls


def _is_warm(plan) -> bool:
    return bool(getattr(plan, "warm_started", False)) and not getattr(plan, "fallback", False)


def _horizon_case(name: str, steps: int, cold_samples: int):
    from planner import RecedingHorizonPlanner, simulate

    scn = scenario(name)
    hp = RecedingHorizonPlanner(scn, horizon=20, jit=False)
    ts0 = team_sensors(scn)
    builds0 = hp.builds
    t0 = time.perf_counter()
    problem = hp.problem(ts0)  # the NLP with every constraint (what the first call of the old planner used)
    problem_call = time.perf_counter() - t0
    cached = hp.builds == builds0
    solver_creation = _create_solver(hp, problem)  # fatrop creates its solver at the first solve: not in the cold call
    # The lifted NLP of the cold IPOPT start (built on first use, as the NLP above): not in the cold call either.
    t0 = time.perf_counter()
    lifted_problem(hp, ts0)
    lifted_build = time.perf_counter() - t0
    for i, team in enumerate(hp.team_planners()):  # split_teams: the teams' own NLPs, built beforehand too
        solver_creation += _create_solver(team, team.problem((ts0[i],)))
        t0 = time.perf_counter()
        lifted_problem(team, (ts0[i],))
        lifted_build += time.perf_counter() - t0
    calls = _record_calls(hp)
    simulate(scn, steps=steps, mode="horizon", seed=0, planner=hp)
    plans = [c["plan"] for c in calls]
    warm = [c["plan"] for c in calls if _is_warm(c["plan"]) and not c["rebuilt"]]
    first = calls[0]
    # Cold solves at states along the run (reset, then plan): the first call's cost elsewhere.
    picks = np.linspace(1, len(calls) - 1, cold_samples).astype(int) if len(calls) > 1 else []
    recorded = list(calls)
    cold, cold_rebuilt = [], 0
    for k in picks:
        hp.reset()
        n = len(calls)
        plan = hp._plan(*recorded[k]["args"])
        if calls[n]["rebuilt"]:
            cold_rebuilt += 1
        else:
            cold.append(plan.solve_time)
    del calls[len(recorded):]
    hp.reset()
    rebuilds = [c for c in calls if c["rebuilt"]]
    solve = np.array([p.solve_time for p in warm])
    ipopt = np.array([p.solver_time for p in warm])
    iters = np.array([p.iterations for p in warm])
    evals, timers = {}, {}
    for c in calls:
        if _is_warm(c["plan"]) and not c["rebuilt"]:
            for k, v in c["evals"].items():
                evals[k] = evals.get(k, 0.0) + v
            for k, v in c["fatrop"].items():
                timers[k] = timers.get(k, 0.0) + v
    n_warm = max(len(warm), 1)
    return {
        "scenario": name,
        "solver": hp.solver,
        "solver_label": _solver_label(hp),
        "jit": bool(hp.jit_used),
        "steps": steps,
        "build_s": problem.build_time,
        "solver_creation_s": solver_creation,
        "lifted_build_s": lifted_build,
        "build_cached_before": cached,
        "problem_call_s": problem_call,
        "n_x": problem.n_x,
        "n_g": problem.n_g,
        "first_call_s": first["plan"].solve_time - first["build_s"],
        "first_call_including_build_s": first["plan"].solve_time,
        "first_call_rebuilt": first["rebuilt"],
        "first_call_iterations": first["plan"].iterations,
        "first_call_n_x": first["n_x"],
        "first_call_n_g": first["n_g"],
        "rebuilds_during_run": len(rebuilds),
        "rebuild_s": [c["build_s"] for c in rebuilds],
        "cold_calls_with_rebuild_excluded": cold_rebuilt,
        "cold_s": stats(cold),
        "warm_solve": stats(solve),
        "warm_solver": stats(ipopt),
        "warm_outside_solver_mean_s": float(np.mean(solve - ipopt)) if solve.size else None,
        "warm_iterations": {"median": float(np.median(iters)) if iters.size else None, "max": int(iters.max()) if iters.size else None,
                            "mean": float(iters.mean()) if iters.size else None},
        "warm_solver_function_eval_mean_s": {k: v / n_warm for k, v in evals.items()},
        "warm_fatrop_timers_mean_s": {k: v / n_warm for k, v in timers.items()},
        "warm_steps": len(warm),
        "fallbacks": int(sum(bool(getattr(p, "fallback", False)) for p in plans)),
        "statuses": sorted({str(getattr(p, "status", "")) for p in plans}),
        "blocks": list(hp.blocks),
        "span_steps": int(hp.span),
    }, (scn, hp, calls)


def _capture_fd1(fn):
    """Run ``fn`` with the C-level stdout (fd 1) captured; returns ``(fn(), text)``."""
    import sys
    import tempfile

    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            value = fn()
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
        tmp.seek(0)
        text = tmp.read().decode(errors="replace")
    return value, text


def _ipopt_timing(name: str, steps: int, **planner_kwargs) -> tuple[str, dict]:
    """IPOPT's own timing statistics (print_timing_statistics), averaged over the warm calls of a short run (``solver="ipopt"``)."""
    import re

    from planner import RecedingHorizonPlanner, simulate

    scn = scenario(name)
    hp = RecedingHorizonPlanner(scn, solver="ipopt", ipopt_options={"print_timing_statistics": "yes", "print_level": 3}, **planner_kwargs)
    hp.problem(team_sensors(scn))
    res, text = _capture_fd1(lambda: simulate(scn, steps=steps, mode="horizon", seed=0, planner=hp))
    solves = text.split("Timing Statistics:")[1:]
    warm = solves[1:]  # the first solve is the cold one
    totals: dict[str, float] = {}
    order: list[str] = []
    for block in warm:
        for m in re.finditer(r"^([ ]*)([A-Za-z0-9 ]+?)\.*:\s+[0-9.]+ \(sys:\s+[0-9.]+ wall:\s+([0-9.]+)\)", block, re.M):
            key = m.group(1).replace(" ", ".") + m.group(2).strip()
            if key not in totals:
                order.append(key)
            totals[key] = totals.get(key, 0.0) + float(m.group(3))
    n = max(len(warm), 1)
    keep = [k for k in order if totals[k] / n >= 0.2e-3]
    lines = [f"IPOPT (solver='ipopt', lifted NLP) print_timing_statistics, mean per warm call over {len(warm)} calls of {name} "
             f"(median call {np.median(res.planning_time[1:]) / MS:.1f} ms, IPOPT {np.median(res.solver_time[1:]) / MS:.1f} ms, "
             f"iterations median {np.median(res.solver_iterations[1:]):.0f}; entries >= 0.2 ms; IPOPT's clock has 1 ms resolution):"]
    lines += [f"  {k:<40} {totals[k] / n / MS:6.2f} ms" for k in keep]
    return "\n".join(lines), {k: totals[k] / n for k in order}


def section_horizon(cfg) -> dict:
    steps = 40 if cfg.quick else 200
    S_ = "5"
    rows, cases, profiles = [], [], {}
    for name in ("fig1e_mixed.toml", "fig1a_sc_sc.toml"):
        case, (scn, hp, calls) = _horizon_case(name, steps, 3 if cfg.quick else 8)
        cases.append(case)
        tag = name.split("_")[0]
        label = case["solver_label"]
        w = case["warm_solve"]
        ev = case["warm_solver_function_eval_mean_s"]
        fe = sum(ev.values())
        rebuild_note = (f"; {case['rebuilds_during_run']} NLP rebuild(s) during the run "
                        f"({', '.join(f'{t:.2f}' for t in case['rebuild_s'])} s), those calls excluded" if case["rebuilds_during_run"] else "")
        rows += [
            row(S_, f"{tag}: warm call ({label}), median", w["median"], "ms", 15 * MS,
                note=f"p90 {w['p90'] / MS:.1f} ms, max {w['max'] / MS:.1f} ms over {case['warm_steps']} steps" + rebuild_note),
            row(S_, f"{tag}: warm {case['solver']} time, median", case["warm_solver"]["median"], "ms",
                note=f"of which NLP function evals {fe / MS:.1f} ms (hess_l {ev.get('hess_l', 0) / MS:.1f}); "
                     f"outside {case['solver']} {case['warm_outside_solver_mean_s'] / MS:.1f} ms (means)"),
            row(S_, f"{tag}: warm iterations, median", case["warm_iterations"]["median"], "",
                note=f"max {case['warm_iterations']['max']}, fallbacks {case['fallbacks']}"),
            row(S_, f"{tag}: first (cold) call", case["first_call_s"], "ms", 300 * MS,
                note=f"{case['first_call_iterations']} iterations"
                     + (f"; it also built its NLP ({case['first_call_including_build_s'] - case['first_call_s']:.2f} s, not counted)"
                        if case["first_call_rebuilt"] else "")),
            row(S_, f"{tag}: cold call along the run, max", case["cold_s"]["max"], "ms", 300 * MS,
                note=f"median {(case['cold_s']['median'] or float('nan')) / MS:.0f} ms over {case['cold_s']['n']} states; "
                     f"ratio cold/warm {(case['cold_s']['median'] or float('nan')) / w['median']:.1f}x"),
            row(S_, f"{tag}: NLP build (all constraints)", case["build_s"], "s",
                note=f"{case['n_x']} variables, {case['n_g']} constraints; solver creation {case['solver_creation_s']:.2f} s; "
                     f"the cold start's lifted NLP (IPOPT) {case.get('lifted_build_s', 0.0):.2f} s; "
                     f"the run's first NLP: {case['first_call_n_x']} / {case['first_call_n_g']}; blocks {case['blocks']} (span {case['span_steps']} steps)"
                     + ("; built earlier in this process" if case["build_cached_before"] else "")),
        ]
        plans = [c["plan"] for c in calls if _is_warm(c["plan"]) and not c["rebuilt"]]
        if len(plans) >= 3:
            it = np.array([p.iterations for p in plans], dtype=float)
            ip = np.array([p.solver_time for p in plans])
            A = np.column_stack([np.ones_like(it), it])
            (fixed, per_iter), *_ = np.linalg.lstsq(A, ip, rcond=None) if np.ptp(it) > 0 else ((np.nan, np.nan),)
            case["warm_solver_fit_s"] = {"per_call": float(fixed), "per_iteration": float(per_iter)}
        if (cfg.profile or w["median"] > 15 * MS) and plans:
            fit = case.get("warm_solver_fit_s", {})
            solver = case["solver"]
            lines = [
                f"{tag}: per warm call (means): total {np.mean([p.solve_time for p in plans]) / MS:.1f} ms = {solver} "
                f"{np.mean([p.solver_time for p in plans]) / MS:.1f} ms + outside {solver} {case['warm_outside_solver_mean_s'] / MS:.1f} ms "
                f"(parameters, start point, feasibility checks, keep-out step);",
                f"  {solver}'s NLP callbacks ({'compiled' if case['jit'] else 'CasADi SX virtual machine'}): "
                + ", ".join(f"{k} {v / MS:.2f}" for k, v in sorted(ev.items(), key=lambda kv: -kv[1]) if v > 0) + " ms;",
                f"  {solver} time ~ {fit.get('per_call', float('nan')) / MS:.1f} ms per call + {fit.get('per_iteration', float('nan')) / MS:.2f} ms "
                f"per iteration (least squares over the run's warm calls).",
            ]
            if case["warm_fatrop_timers_mean_s"]:
                ft = case["warm_fatrop_timers_mean_s"]
                lines.append("  fatrop's own timers (means per warm call): "
                             + ", ".join(f"{k[:-len('_time')]} {v / MS:.2f}" for k, v in sorted(ft.items(), key=lambda kv: -kv[1])) + " ms")
            text, timing = _ipopt_timing(name, 16 if cfg.quick else 40)
            case["ipopt_timing_statistics_s"] = timing
            profiles[f"{tag}: where a warm call's time goes"] = "\n".join(lines) + "\n" + text
            # What would move it without touching the code: a smaller NLP through existing options.
            from planner import RecedingHorizonPlanner, simulate

            n_alt = 30 if cfg.quick else 100
            base = float(np.median([p.solve_time for p in plans[: n_alt - 1]]))
            exp_lines = [f"H=20 ({label}) as benchmarked, steps 1-{n_alt - 1}: median call {base / MS:.1f} ms"]
            case["experiments"] = []
            # JIT (a compile of 1-6 minutes on a cold cache) only in a full run.
            for kwargs in ({"horizon": 10},) + (() if cfg.quick else ({"jit": True},)):
                alt = RecedingHorizonPlanner(scn, **kwargs)
                _create_solver(alt, alt.problem(team_sensors(scn)))
                r_alt = simulate(scn, steps=n_alt, mode="horizon", seed=0, planner=alt)
                med = float(np.median(r_alt.planning_time[1:]))
                text_kwargs = ", ".join(f"{k}={v}" for k, v in kwargs.items())
                case["experiments"].append({"planner": text_kwargs, "steps": n_alt, "blocks": list(alt.blocks), "median_call_s": med,
                                            "iterations_median": float(np.median(r_alt.solver_iterations[1:])),
                                            "fallbacks": int(r_alt.fallback.sum()), "jit": bool(r_alt.metadata.get("jit"))})
                exp_lines.append(f"RecedingHorizonPlanner({text_kwargs}), blocks {list(alt.blocks)}: "
                                 f"median call {med / MS:.1f} ms (solver built beforehand), iterations median "
                                 f"{np.median(r_alt.solver_iterations[1:]):.0f}, fallbacks {int(r_alt.fallback.sum())}")
            profiles[f"{tag}: experiment, a smaller NLP or compiled callbacks through existing options"] = "\n".join(exp_lines)
    details = {"cases": cases, "horizon": 20,
               "note": "RecedingHorizonPlanner(horizon=20, jit=False) (fatrop, callbacks in CasADi's virtual machine); "
                       "warm = warm-started calls of a seeded closed-loop run (simulate, horizon mode); cold = reset() then plan at states of that run; "
                       "benchmarks/bench_horizon.py compares every solver, JIT and circle_horizon over 3000 steps"}
    return {"name": "Receding-horizon planning call, H=20 (default planner: fatrop)", "rows": rows, "details": details, "profiles": profiles}


# =========================================================================== 6. Monte Carlo


def _vm_hwm(pid: int) -> int | None:
    """Peak resident set (bytes) of process ``pid`` since its exec (Linux /proc VmHWM)."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        return None
    return None


class _MemorySampler(threading.Thread):
    """Tracks the worker processes of a pool: peak RSS sampled with psutil every ``interval`` s,
    and the kernel's own peak (/proc/<pid>/status VmHWM), read at every sample."""

    def __init__(self, pool, interval=0.05):
        super().__init__(daemon=True)
        self.pool, self.interval = pool, interval
        self.rss_peaks, self.hwm = {}, {}
        self._stop_event = threading.Event()
        try:
            import psutil

            self._psutil = psutil
        except ImportError:
            self._psutil = None

    def sample(self):
        for pid in list(getattr(self.pool, "_processes", None) or {}):
            hwm = _vm_hwm(pid)
            if hwm is not None:
                self.hwm[pid] = max(self.hwm.get(pid, 0), hwm)
            if self._psutil is not None:
                try:
                    rss = self._psutil.Process(pid).memory_info().rss
                except (self._psutil.Error, OSError):
                    continue
                self.rss_peaks[pid] = max(self.rss_peaks.get(pid, 0), rss)

    def run(self):
        while not self._stop_event.is_set():
            self.sample()
            self._stop_event.wait(self.interval)

    def stop(self):
        self._stop_event.set()
        self.join()


def _efficiency(speedup, out) -> float:
    c1, c2 = out[1]["cores_used_by_workers"], out[2]["cores_used_by_workers"]
    return speedup / (c2 / c1) if c1 and c2 else float("nan")


def _cpu_snapshot(pool):
    """CPU seconds (user + system) of each worker of ``pool``, and of the whole machine (psutil; empty without it)."""
    try:
        import psutil
    except ImportError:
        return {}, None
    per = {}
    for pid in list(getattr(pool, "_processes", None) or {}):
        try:
            t = psutil.Process(pid).cpu_times()
        except psutil.Error:
            continue
        per[pid] = t.user + t.system
    total = psutil.cpu_times()
    return per, total.user + total.system + getattr(total, "nice", 0.0) + getattr(total, "irq", 0.0) + getattr(total, "softirq", 0.0)


def section_montecarlo(cfg) -> dict:
    from planner.studies.montecarlo import montecarlo

    scn = scenario("fig1a_sc_sc.toml")
    runs, steps = (4, 100) if cfg.quick else (8, 300)
    reps = 1 if cfg.quick else 2
    S_ = "6"
    ctx = multiprocessing.get_context("spawn")
    out = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        sampler = _MemorySampler(pool)
        sampler.start()
        try:
            # Warm-up: start the workers and build the planner in each (its cache is per process).
            montecarlo(scn, runs=2 * workers, steps=5, seed=1000, executor=pool, keep_runs=False, figure=False)
            warm_up = time.perf_counter() - t0
            cpu0, sys0 = _cpu_snapshot(pool)
            walls = []
            for rep in range(reps):
                t1 = time.perf_counter()
                summary = montecarlo(scn, runs=runs, steps=steps, seed=rep, executor=pool, keep_runs=False, figure=False)
                walls.append(time.perf_counter() - t1)
            cpu1, sys1 = _cpu_snapshot(pool)
            run_walls = [r["wall_time_s"] for r in summary.table]
            sampler.sample()  # the last reading before the workers exit
        finally:
            sampler.stop()
            pool.shutdown(wait=True)
        maxrss_children_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        out[workers] = {
            "walls_s": walls,
            "wall_median_s": float(np.median(walls)),
            "runs_per_minute": runs / float(np.median(walls)) * 60.0,
            "warm_up_s": warm_up,
            "cold_runs_per_minute": runs / (warm_up + walls[0]) * 60.0,
            "run_wall_median_s": float(np.median(run_walls)),
            "peak_rss_per_worker_MB_psutil": sorted(v / 2**20 for v in sampler.rss_peaks.values()) if sampler._psutil else None,
            "peak_rss_per_worker_MB_vmhwm": sorted(v / 2**20 for v in sampler.hwm.values()),
            "ru_maxrss_children_MB_cumulative": maxrss_children_kb / 1024.0,
            "ru_maxrss_self_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "load_average_after": load_average(),
            "cores_used_by_workers": (sum(cpu1.get(p, 0.0) - cpu0.get(p, 0.0) for p in cpu1) / sum(walls)) if cpu1 else None,
            "cores_used_by_the_whole_machine": ((sys1 - sys0) / sum(walls)) if sys1 is not None else None,
        }
    r1, r2 = out[1]["runs_per_minute"], out[2]["runs_per_minute"]
    speedup = r2 / r1
    hwm = out[1]["peak_rss_per_worker_MB_vmhwm"] + out[2]["peak_rss_per_worker_MB_vmhwm"]
    rss = (out[1]["peak_rss_per_worker_MB_psutil"] or []) + (out[2]["peak_rss_per_worker_MB_psutil"] or [])
    rows = [
        row(S_, "1 worker: runs per minute", r1, "", note=f"{runs} runs x {steps} steps myopic fig1a; one run {out[1]['run_wall_median_s']:.2f} s"),
        row(S_, "2 workers: runs per minute", r2, "", note=f"one run {out[2]['run_wall_median_s']:.2f} s inside a worker"),
        row(S_, "speed-up 2 vs 1 workers", speedup, "x", 1.7, ">=",
            note=f"cold (pool start + build included): {out[2]['cold_runs_per_minute'] / out[1]['cold_runs_per_minute']:.2f}x"),
        row(S_, "2 workers: CPU cores they got (CPU s / wall s)", out[2]["cores_used_by_workers"], "",
            note=f"whole machine busy {out[2]['cores_used_by_the_whole_machine'] or float('nan'):.2f} of "
                 f"{os.cpu_count()} cores meanwhile; 1 worker got {out[1]['cores_used_by_workers'] or float('nan'):.2f}"),
        row(S_, "peak memory per worker (kernel VmHWM)", max(hwm) if hwm else None, "MB",
            note="workers: " + ", ".join(f"{m:.0f}" for m in hwm) + " MB (1-worker pool, then 2-worker pool)"),
        row(S_, "peak RSS per worker (psutil, sampled 50 ms)", max(rss) if rss else None, "MB",
            note="psutil installed" if rss else "psutil not installed"),
        row(S_, "getrusage(RUSAGE_CHILDREN).ru_maxrss", out[2]["ru_maxrss_children_MB_cumulative"], "MB",
            note=f"not a worker's own peak: a spawned child starts as a fork of this process (RSS {out[2]['ru_maxrss_self_MB']:.0f} MB) and the "
                 "kernel keeps that high-water mark across exec"),
    ]
    details = {
        "campaign": {"scenario": "fig1a_sc_sc.toml", "runs": runs, "steps": steps, "mode": "myopic", "repeats": reps},
        "method": "ProcessPoolExecutor(spawn) passed to montecarlo(executor=...); a warm-up campaign first starts every "
                  "worker and builds its planner; runs/min from the median wall of the timed campaigns on the warm pool. "
                  "Memory per worker: VmHWM of /proc/<pid>/status (the kernel's peak RSS since exec) read every 50 ms and "
                  "once before shutdown; psutil RSS sampled every 50 ms; getrusage(RUSAGE_CHILDREN).ru_maxrss (largest "
                  "terminated child so far, which on Linux includes the parent's RSS inherited at fork before exec).",
        "usable_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "workers": out,
    }
    profiles = {}
    if cfg.profile or speedup < 1.7:
        single = out[1]["run_wall_median_s"]
        inside = out[2]["run_wall_median_s"]
        profiles["Monte Carlo scaling breakdown"] = "\n".join([
            f"one run alone in 1 worker: {single:.3f} s; one run in each of 2 concurrent workers: {inside:.3f} s "
            f"(x{inside / single:.2f}: the two workers slow each other down by this much)",
            f"ideal 2-worker speed-up given that slowdown: {2 * single / inside:.2f}x; measured {speedup:.2f}x "
            f"(the rest: scheduling tail with {runs} runs on 2 workers, result pickling, parent work)",
            f"CPU the 2 workers got: {out[2]['cores_used_by_workers'] or float('nan'):.2f} cores; the whole machine was busy "
            f"{out[2]['cores_used_by_the_whole_machine'] or float('nan'):.2f} of {os.cpu_count()} cores (other users' processes included)",
            f"speed-up per core actually obtained: {speedup:.2f}x / ({out[2]['cores_used_by_workers'] or float('nan'):.2f} / "
            f"{out[1]['cores_used_by_workers'] or float('nan'):.2f} cores) = parallel efficiency "
            f"{_efficiency(speedup, out):.0%}; on 2 idle cores that would give about {2 * _efficiency(speedup, out):.2f}x",
            f"load average after the 2-worker campaign: {out[2]['load_average_after']}",
        ])
    return {"name": "Monte Carlo throughput", "rows": rows, "details": details, "profiles": profiles}


from sections_safety import section_safety  # noqa: E402

SECTIONS = {
    "1": section_myopic,
    "2": section_scaling,
    "3": section_estimator,
    "4": section_closed_loop,
    "5": section_horizon,
    "6": section_montecarlo,
    "7": section_safety,
}
