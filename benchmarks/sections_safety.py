"""Benchmark section 7 (issue 11): the cost of the safety layer.

(a) ``MyopicPlanner.plan`` with the safety layer on (2 teams of 3, two no-fly zones, one
hard threat circle, 100 m separation) against today's ``plan()`` without it
(``check_plan_inputs`` + the uncertified step ``_plan``, which is what ``plan()`` was),
interleaved call by call at states of a seeded run, near the zones and far from them.
Target: at most 2x.

(b) The closed loop, 3000 myopic steps of Fig. 1a with the layer on (the default 100 m
separation) against the same run in paper mode (``min_separation = 0``: the layer only
checks the keep-out) in the same process. Target: within 1.5x.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from _common import interleaved, row, scenario, stats

US = 1e-6


def _benchmark_scenario():
    """fig1e with two no-fly zones near the routes and a hard threat circle."""
    from planner import Threat
    from planner.scenario import NoFlyZone

    base = scenario("fig1e_mixed.toml")
    zones = (
        NoFlyZone([(24e3, 11e3), (28e3, 11e3), (28e3, 14e3), (24e3, 14e3)], name="box"),
        NoFlyZone([(14e3, -4e3), (19e3, -4e3), (19e3, -2e3), (16e3, -2e3), (16e3, 2e3), (19e3, 2e3), (19e3, 4e3), (14e3, 4e3)], name="C"),
    )
    threats = base.threats[:2] + (Threat(base.threats[2].center, base.threats[2].kappa, hard_radius=1500.0),)
    return dataclasses.replace(base, no_fly_zones=zones, threats=threats)


def section_safety(cfg) -> dict:
    from planner import MyopicPlanner, simulate
    from planner.scenario.layout import check_plan_inputs

    quick = cfg.quick
    scn = _benchmark_scenario()
    planner = MyopicPlanner(scn)
    run = simulate(scn, steps=900, mode="myopic", seed=0)
    layer = planner.safety
    picks = [0, 100, 200, 300, 400, 500, 600, 700, 800]
    states = []
    for k in picks:
        P, H, S = run.positions[k].copy(), run.headings[k].copy(), run.estimates[k].copy()
        near = layer._near(P, S, np.ones(P.shape[0], bool), layer._tiers(P.shape[0], None)[0])
        states.append((f"k={k}", P, H, S, tuple(run.sensors[k]), bool(near.static.any() or near.pairs)))
    rounds = 5 if quick else 20
    per_round = {"plan (safety on)": 40 if quick else 100, "today's plan()": 40 if quick else 100}
    samples = {name: [] for name in per_round}
    per_state = []
    for label, P, H, S, sensors, near in states:
        calls = {
            "plan (safety on)": lambda: planner.plan(P, H, S, sensors),
            "today's plan()": lambda: planner._plan(*check_plan_inputs(planner.layout, P, H, S, sensors, None)),
        }
        got = interleaved(calls, per_round, rounds, warmup=10)
        for name, v in got.items():
            samples[name].extend(v.tolist())
        med = {name: float(np.median(v)) for name, v in got.items()}
        per_state.append({"state": label, "near_something": near, **med, "ratio": med["plan (safety on)"] / med["today's plan()"]})
    st = {name: stats(v) for name, v in samples.items()}
    ratio = st["plan (safety on)"]["median"] / st["today's plan()"]["median"]
    near_ratios = [s["ratio"] for s in per_state if s["near_something"]]

    steps = 600 if quick else 3000
    paper = scenario("fig1a_sc_sc.toml")
    loops = {}
    for label, scn_ in (("paper mode (min_separation = 0)", dataclasses.replace(paper, min_separation=0.0)), ("safety layer on (100 m)", paper)):
        t0 = time.perf_counter()
        result = simulate(scn_, steps=steps, mode="myopic", seed=0)
        loops[label] = (time.perf_counter() - t0, int(result.unsafe.sum()))
    loop_ratio = loops["safety layer on (100 m)"][0] / loops["paper mode (min_separation = 0)"][0]
    S_ = "7"
    rows = [
        row(S_, "plan() with the safety layer, median", st["plan (safety on)"]["median"], "us"),
        row(S_, "today's plan() (no layer), median", st["today's plan()"]["median"], "us"),
        row(S_, "plan() with the layer / today's plan()", ratio, "x", 2.0, "<=",
            note=f"near a zone, threat or pair: {min(near_ratios):.2f}-{max(near_ratios):.2f}x" if near_ratios else ""),
        row(S_, f"closed loop fig1a {steps} steps, paper mode", loops["paper mode (min_separation = 0)"][0], "s"),
        row(S_, f"closed loop fig1a {steps} steps, safety layer on", loops["safety layer on (100 m)"][0], "s",
            note=f"{loops['safety layer on (100 m)'][1]} unsafe UAV-steps"),
        row(S_, "closed loop with the layer / paper mode", loop_ratio, "x", 1.5, "<="),
    ]
    details = {
        "scenario": "fig1e_mixed + no-fly zones 'box' and 'C' + a 1.5 km hard circle on the third threat; min_separation 100 m",
        "states": per_state,
        "stats": st,
        "closed_loop": {k: {"wall_s": v[0], "unsafe": v[1]} for k, v in loops.items()},
    }
    return {"name": "Safety layer: planning call and closed loop", "rows": rows, "details": details, "profiles": {}}
