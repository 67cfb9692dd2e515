"""Paper Fig. 1: how close the final geometries come to the optimal ones, and what moves them.

The paper says (Section VI) that the UAVs on the hard circle settle into the optimal angular
separations: 120 degrees for three SC or three TDOA UAVs, 60 or 120 degrees for three AOA
UAVs, perpendicular bearing lines for the mixed teams (the SC pair on opposite sides with the
AOA UAV at 90 degrees; the TDOA pair on opposite sides with the AOA UAV beside one of them;
``docs/paper-notes.md``). This measures, over the last 1000 steps of runs of the shipped Fig. 1 scenarios
(myopic), two things:

- ``sorted``: the mean over time of the sorted instantaneous gaps
  (:func:`planner.plotting.angular_separations`), the measure the tests used to take;
- ``mean``: the gaps between the UAVs' mean bearings
  (:func:`planner.plotting.mean_angular_separations`), the geometry the team holds;

and the swing of each UAV's bearing about its mean (circular standard deviation), with the
largest range over the hard radius (how far out the loops go).

Controlled experiments, each changing one thing. Every on-circle variant restarts from the
same state: the run of the shipped scenario at step 2500 (every team on its circle), with
the UAVs' positions and headings and each team's estimate as its initial guess, then 2500
more steps (noise seed + 1):

- ``restart``: nothing changed (the control);
- ``turn 60``: turn rate 60 instead of 5 deg/s: the keep-out loops shrink from a turn radius
  of 344 m to 29 m (factor a, the keep-out rule's loops);
- ``beta 0``: no range force (factor b);
- ``no threats`` and ``no collisions``: the soft factors of eq. (19) removed (factor c; the
  collision factor by a clearance of 1e-9 m);
- ``all off``: beta 0, no soft factors, 60 deg/s;

and continuous runs of 4000, 8000 and 16000 steps (factor d, the finite run; measured over
their last quarter).

Run ``python examples/paper_geometry.py --out out/paper_geometry`` (136 500 steps in all,
about 10 minutes on 2 shared cores); it prints the tables of the README and writes
``geometry.json`` and ``swing.png`` (one team's bearings about their means, at 5 and at
60 deg/s: each UAV slides along the circle past its station and loops back, out of phase
with the others).
"""

# %%
from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from planner import load_scenario, simulate
from planner.plotting import angular_separations, mean_angular_separations, mean_bearings, save_figure

SCENARIOS = Path(__file__).resolve().parent / "scenarios"
NAMES = ("fig1a_sc_sc", "fig1d_tdoa_aoa", "fig1e_mixed")
RESTART_AT = 2500  # every team of the three scenarios is on its hard circle by 2010 s
RESTART_STEPS = 2500
WINDOW = 1000  # the last steps of a restarted run that are measured
LENGTHS = (4000, 8000, 16000)
VARIANTS = ("restart", "turn 60", "beta 0", "no threats", "no collisions", "all off")


def paper_mode(name: str):
    """A shipped scenario as the paper flies it: the soft factors alone (``min_separation = 0``, no safety layer)."""
    return load_scenario(SCENARIOS / f"{name}.toml").replace(min_separation=0.0)


# The optimal sorted gaps of docs/paper-notes.md, per sensor combination (in team order).
TARGETS = {
    ("SC", "SC", "SC"): ((120.0, 120.0, 120.0),),
    ("TDOA", "TDOA", "TDOA"): ((120.0, 120.0, 120.0),),
    ("AOA", "AOA", "AOA"): ((60.0, 60.0, 240.0), (120.0, 120.0, 120.0)),
    ("SC", "SC", "AOA"): ((90.0, 90.0, 180.0),),
    ("TDOA", "TDOA", "AOA"): ((0.0, 180.0, 180.0),),
}


# %% What is measured
def deviation(gaps, sensors) -> float:
    """Largest |gap - optimum| (deg) against the nearest optimal geometry of ``sensors``."""
    return float(min(np.max(np.abs(np.asarray(gaps) - np.asarray(t))) for t in TARGETS[tuple(sensors)]))


def measure(result, first: int) -> list[dict]:
    """Per team, over indices ``first..steps``: both gap measures, deviations, swing, ranges."""
    window = slice(first, None)
    rows = []
    for i, team in enumerate(result.scenario.teams):
        sorted_gaps = np.mean([angular_separations(result, i, k) for k in range(first, result.steps + 1)], axis=0)
        mean_gaps = mean_angular_separations(result, i, window)
        _, spread = mean_bearings(result, i, window)
        uavs = result.team_of_uav == i
        r = np.linalg.norm(result.positions[first:, uavs] - result.emitters[i], axis=-1) / team.hard_radius
        rows.append(
            {
                "team": i + 1, "sensors": list(team.sensors),
                "sorted": sorted_gaps.tolist(), "mean": mean_gaps.tolist(),
                "sorted_dev": deviation(sorted_gaps, team.sensors), "mean_dev": deviation(mean_gaps, team.sensors),
                "swing": float(spread.mean()), "range_max": float(r.max()), "range_mean": float(r.mean()),
            }
        )
    return rows


# %% The experiments
def restarted(result, k: int, **changes):
    """The scenario of ``result`` restarted at index ``k``, with ``changes`` applied.

    The UAVs start where and as they flew at ``k``; each team's initial guess is its
    estimate at ``k``. ``changes``: ``turn_rate_deg``, ``clearance``, ``threats`` (scenario
    fields) and ``beta`` (every team).
    """
    beta = changes.pop("beta", None)
    teams = []
    for i, team in enumerate(result.scenario.teams):
        uavs = result.team_of_uav == i
        team_changes = dict(uav_positions=result.positions[k, uavs], uav_headings=result.headings[k, uavs], initial_guess=result.estimates[k, i])
        if beta is not None:
            team_changes["beta"] = beta
        teams.append(team.replace(**team_changes))
    return result.scenario.replace(teams=tuple(teams), **changes)


VARIANT_CHANGES = {
    "restart": {},
    "turn 60": {"turn_rate_deg": 60.0},
    "beta 0": {"beta": 0.0},
    "no threats": {"threats": ()},
    "no collisions": {"clearance": 1e-9},
    "all off": {"turn_rate_deg": 60.0, "beta": 0.0, "threats": (), "clearance": 1e-9},
}


def _continuous(job):
    name, steps, seed = job
    result = simulate(paper_mode(name), steps=steps, seed=seed)
    return job, measure(result, 3 * steps // 4), result if steps == LENGTHS[0] else None


def _variants(job):
    name, seed, restart_at, restart_steps, window = job
    base = simulate(paper_mode(name), steps=restart_at, seed=seed)
    out, runs = {}, {}
    for variant in VARIANTS:
        scenario = restarted(base, -1, **dict(VARIANT_CHANGES[variant]))
        result = simulate(scenario, steps=restart_steps, seed=seed + 1)
        out[variant] = measure(result, restart_steps - window)
        runs[variant] = result
    return job, out, {v: runs[v] for v in ("restart", "turn 60")}


def experiments(names=NAMES, seed: int = 0, lengths=LENGTHS, restart_at=RESTART_AT, restart_steps=RESTART_STEPS, window=WINDOW, workers: int = 2):
    """Every run of the study, on ``workers`` processes.

    Returns
    -------
    table : dict
        ``table[name]["continuous"][steps]`` and ``table[name]["variants"][variant]``: the
        rows of :func:`measure` (one per team).
    runs : dict
        ``runs[name]``: the 4000-step run and the ``restart`` / ``turn 60`` runs (for the figure).
    """
    table = {name: {"continuous": {}, "variants": {}} for name in names}
    runs = {name: {} for name in names}
    jobs_c = [(name, steps, seed) for name in names for steps in sorted(lengths, reverse=True)]
    jobs_v = [(name, seed, restart_at, restart_steps, window) for name in names]
    jobs = [(_continuous, j) for j in jobs_c] + [(_variants, j) for j in jobs_v]
    if workers == 1:
        done = (fn(j) for fn, j in jobs)
    else:
        pool = ProcessPoolExecutor(max_workers=workers)
        done = (f.result() for f in [pool.submit(fn, j) for fn, j in jobs])
    try:
        for job, rows, extra in done:
            if len(job) == 3:
                table[job[0]]["continuous"][job[1]] = rows
                if extra is not None:
                    runs[job[0]]["continuous"] = extra
                print(f"  {job[0]}: {job[1]} steps done", flush=True)
            else:
                table[job[0]]["variants"] = rows
                runs[job[0]].update(extra)
                print(f"  {job[0]}: restarted variants done", flush=True)
    finally:
        if workers != 1:
            pool.shutdown(cancel_futures=True)
    return table, runs


# %% Tables
def _gaps(g) -> str:
    return "/".join(f"{x:.0f}" for x in g)


def markdown(table: dict, lengths=LENGTHS) -> str:
    """Two Markdown tables: the geometry of the 4000-step runs, and the deviations per experiment."""
    first = min(lengths)
    lines = [
        "| scenario, team (sensors) | optimal (docs/paper-notes.md) | sorted gaps, mean over time | gaps of the mean bearings | swing of each bearing | largest range / d |",
        "|---|---|---|---|---|---|",
    ]
    for name, t in table.items():
        for row in t["continuous"][first]:
            targets = " or ".join(_gaps(x) for x in TARGETS[tuple(row["sensors"])])
            lines.append(
                f"| {name}, {row['team']} ({', '.join(row['sensors'])}) | {targets} | {_gaps(row['sorted'])} | "
                f"{_gaps(row['mean'])} | {row['swing']:.1f} deg | {row['range_max']:.3f} |"
            )
    lines += ["", "Largest deviation from the optimal gaps, deg: sorted gaps (the old measure) / gaps of the mean bearings.", ""]
    head = "| scenario, team | " + " | ".join(f"{n} steps" for n in sorted(lengths)) + " | " + " | ".join(VARIANTS) + " |"
    lines += [head, "|" + "---|" * (1 + len(lengths) + len(VARIANTS))]
    for name, t in table.items():
        for j, row in enumerate(t["continuous"][first]):
            cells = [f"{t['continuous'][n][j]['sorted_dev']:.1f} / {t['continuous'][n][j]['mean_dev']:.1f}" for n in sorted(lengths)]
            cells += [f"{t['variants'][v][j]['sorted_dev']:.1f} / {t['variants'][v][j]['mean_dev']:.1f}" for v in VARIANTS]
            lines.append(f"| {name}, {row['team']} | " + " | ".join(cells) + " |")
    lines += ["", "Swing of each bearing about its mean, deg (restarted variants):", ""]
    lines += ["| scenario, team | " + " | ".join(VARIANTS) + " |", "|" + "---|" * (1 + len(VARIANTS))]
    for name, t in table.items():
        for j, row in enumerate(t["variants"]["restart"]):
            lines.append(f"| {name}, {row['team']} | " + " | ".join(f"{t['variants'][v][j]['swing']:.1f}" for v in VARIANTS) + " |")
    return "\n".join(lines)


# %% Figure: one team's bearings with 5 and 60 deg/s turns
def swing_figure(runs: dict, name: str = "fig1a_sc_sc", team: int = 0, last: int = 600):
    fig, axes = plt.subplots(2, 1, figsize=(9.0, 6.5), sharex=True, layout="constrained")
    for ax, variant in zip(axes, ("restart", "turn 60")):
        result = runs[name][variant]
        ks = np.arange(result.steps + 1 - last, result.steps + 1)
        uavs = np.flatnonzero(result.team_of_uav == team)
        d = result.positions[ks][:, uavs] - result.emitters[team]
        b = np.degrees(np.arctan2(d[..., 1], d[..., 0]))
        mean, _ = mean_bearings(result, team, slice(ks[0], None))
        for j in range(uavs.size):
            ax.plot(ks * result.scenario.dt, (b[:, j] - mean[j] + 180.0) % 360.0 - 180.0, lw=1.0, label=f"UAV {j + 1}")
        turn = result.scenario.turn_rate_deg
        ax.set_title(f"{name}, team {team + 1}: bearing about its mean, turn rate {turn:g} deg/s", fontsize="medium")
        ax.set_ylabel("deg")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", loc="upper right")
    axes[-1].set_xlabel("time since the restart (s)")
    return fig


# %%
def main(show: bool = True, out_dir="out/paper_geometry", seed: int = 0, lengths=LENGTHS, restart_at=RESTART_AT,
         restart_steps=RESTART_STEPS, window=WINDOW, workers: int = 2, names=NAMES) -> dict:
    """Run the study, print its tables, write ``geometry.json`` and ``swing.png``.

    Returns
    -------
    dict
        ``table`` (see :func:`experiments`), ``markdown``, ``files``.
    """
    t0 = time.perf_counter()
    table, runs = experiments(names, seed, lengths, restart_at, restart_steps, window, workers)
    text = markdown(table, lengths)
    print(f"\nfinal geometries (myopic, seed {seed}; {time.perf_counter() - t0:.0f} s)\n")
    print(text)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "geometry.json"
    path.write_text(json.dumps({"seed": seed, "restart_at": restart_at, "restart_steps": restart_steps, "window": window, "table": table}, indent=1))
    files = [path, save_figure(swing_figure(runs, names[0], 0, min(600, window)), out / "swing.png", close=not show)]
    for f in files:
        print(f"wrote {f}")
    if show:
        plt.show()
    return {"table": table, "markdown": text, "files": files}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/paper_geometry", help="output directory (default out/paper_geometry)")
    parser.add_argument("--seed", type=int, default=0, help="measurement-noise seed (default 0)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--no-show", action="store_true", help="only write the files, open no window")
    args = parser.parse_args()
    main(show=not args.no_show, out_dir=args.out, seed=args.seed, workers=args.workers)
