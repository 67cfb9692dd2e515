"""A lower bound on the time any planner needs to bring a team's A_1sigma to a level (a report, not a test).

For a team of SC UAVs (``lookahead_bunched`` by default) and each level of
:data:`planner.studies.comparison.TARGET_AREAS`: the first step ``t`` at which the bound below
reaches ``(pi / A)^2``. No planner, of any kind, reaches the level sooner; the myopic and
horizon times of ``benchmarks/results_lookahead.json`` (seed 0, 2000 steps) are printed beside it.

The bound: ``A_1sigma = pi / sqrt(det F)`` with ``F`` the information gathered at the true
emitter. For any orthonormal ``e, f``, ``det F <= F_ee F_ff`` (Hadamard), and ``F_ee`` is at
most the sum over the steps ``k`` and UAVs ``j`` of the largest ``w(r) (e . g_j)^2`` anywhere
UAV ``j`` can be at step ``k``: within ``v k`` of its start and outside the team's hard
circle (turn-rate limits, separation and the SC measurements' common offset are left out,
and every UAV is placed at its own best point: each only raises the bound). ``g_j`` is the
bearing gradient, ``w = 1 / (omega^2 sigma_S^2 r^gamma)``. The bound is the smallest over 36
directions ``e``. It is valid but loose: it says what no planner can beat, not what one can reach.

Usage::

    .venv/bin/python benchmarks/bound_lookahead.py [--scenario lookahead_bunched] [--steps 2000]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
if str(HERE.parent) not in sys.path:  # run from a checkout without installing
    sys.path.insert(1, str(HERE.parent))

import numpy as np  # noqa: E402

from _common import SCENARIOS, lookahead_time  # noqa: E402

BEARINGS = np.linspace(0.0, 2.0 * np.pi, 721)[:-1]
DIRECTIONS = np.linspace(0.0, np.pi, 37)[:-1]


def best_per_step(start, emitter, hard_radius, speed, noise, steps: int, e) -> np.ndarray:
    """(steps,) the largest ``w (e . g)^2`` of one UAV anywhere it can be at steps 1..steps.

    ``f = w (e . g)^2`` falls with range at every bearing, so its largest value over the
    reachable set lies on the disc's edge or on the hard circle within the disc.
    """
    w0 = 1.0 / (noise.scan_rate**2 * noise.sigma_sc**2)
    ring = np.stack([np.cos(BEARINGS), np.sin(BEARINGS)], axis=1)
    circle = emitter + hard_radius * ring
    out = np.zeros(steps)
    for k in range(1, steps + 1):
        reach = speed * k
        pts = np.concatenate([start + reach * ring, circle])
        ok = (np.linalg.norm(pts - start, axis=1) <= reach + 1e-6) & (np.linalg.norm(pts - emitter, axis=1) >= hard_radius - 1e-6)
        d = emitter - pts[ok]
        r = np.linalg.norm(d, axis=1)
        g = np.stack([-d[:, 1], d[:, 0]], axis=1) / r[:, None] ** 2
        out[k - 1] = np.max(w0 * r ** (-noise.gamma) * (g @ e) ** 2)
    return out


def det_bound(team, speed, noise, steps: int) -> np.ndarray:
    """(steps,) the bound on ``det F`` after each step (the module's docstring)."""
    P0 = np.asarray(team.uav_positions, dtype=float)
    s = np.asarray(team.emitter, dtype=float)
    best = np.full(steps, np.inf)
    for theta in DIRECTIONS:
        e = np.array([math.cos(theta), math.sin(theta)])
        f = np.array([-e[1], e[0]])
        along = sum(best_per_step(p, s, team.hard_radius, speed, noise, steps, e) for p in P0)
        across = sum(best_per_step(p, s, team.hard_radius, speed, noise, steps, f) for p in P0)
        best = np.minimum(best, np.cumsum(along) * np.cumsum(across))
    return best


def main(argv=None) -> int:
    from planner import load_scenario
    from planner.studies.comparison import TARGET_AREAS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="lookahead_bunched")
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args(argv)
    scenario = load_scenario(SCENARIOS / f"{args.scenario}.toml")
    if any(team.is_dynamic or set(team.sensors) != {"SC"} for team in scenario.teams):
        parser.error("the bound is written for teams of SC UAVs")
    runs = json.loads((HERE / "results_lookahead.json").read_text()).get("runs", [])

    print("| team | A_1sigma (m^2) | no planner before (s) | myopic (s) | horizon (s) | largest possible gain | horizon's gain |")
    print("|---|---|---|---|---|---|---|")
    for i, team in enumerate(scenario.teams):
        bound = det_bound(team, scenario.speed, scenario.noise, args.steps)
        for level in TARGET_AREAS:
            hit = np.flatnonzero(bound >= (math.pi / level) ** 2)
            t_any = int(hit[0]) + 1 if hit.size else None
            tm, th = (lookahead_time(runs, args.scenario, mode, i, level, args.steps) for mode in ("myopic", "horizon"))
            gain = lambda t: "-" if t is None or tm is None or t_any is None else f"{100 * (tm - t) / tm:.1f} %"  # noqa: E731
            print(f"| {i + 1} | {level:g} | {t_any} | {tm} | {th} | {gain(t_any)} | {gain(th)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
