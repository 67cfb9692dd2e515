"""Record the seeded closed-loop results that ``tests/test_golden.py`` replays.

Run once, on the code whose behaviour is to be preserved (``python tests/data/golden/record.py``);
every file it writes holds the run's scenario as TOML, its arguments and every result array,
so the test needs nothing but this folder. The myopic runs and the Monte Carlo summary were
recorded before the closed loop was split into stages (issue 10), with the soft factors alone
(no safety layer); the test replays them in paper mode (``min_separation = 0``, no zones).
The horizon runs were re-recorded when the horizon planner changed by design (issue 12: the
stage-wise NLP solved by fatrop, node 1's escape circles, the keep-out rows relaxed to what
the loiter circles keep; again for fatrop's rows weighted by the previous multipliers; again
for the proximal term of fatrop's warm solves and its constraint tolerance 1e-4; again for
each team planned by its own NLP while the teams are far apart, ``split_teams``; and
``fig2_dynamic_horizon`` alone for a dynamic team's terminal measurements of eq. (21)'s
allocation at the final node, ``terminal_allocation="final"``, which leaves fixed teams as
they were; and ``fig2_dynamic_horizon`` alone again when the step's allocation stopped
taking the gathered information in instantaneous mode, as the myopic mode's never did; and
all of them when the final node's default count went from three spans, 240, to 4.5, 360):
``python tests/data/golden/record.py --horizon`` re-records them alone, ``--only NAME`` one run.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
sys.path.insert(0, str(ROOT))

from planner import load_scenario, montecarlo, simulate  # noqa: E402
from planner.scenario import dump_scenario_toml, scenario_from_dict  # noqa: E402

try:
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib

SCENARIOS = ROOT / "examples" / "scenarios"
TIMING = ("planning_time", "solver_time", "allocation_time")
# No wall-time limit on the IPOPT rescue, so that machine load can never make a horizon step
# fall back (fatrop has none: its iteration limit bounds it).
IPOPT = {"max_wall_time": 1e6}


def _events_variant():
    """Fig. 1e with one event of every type."""
    from planner.events import GpsNoise, MeasurementOutlier, SensorDropout, UavLost

    base = load_scenario(SCENARIOS / "fig1e_mixed.toml")
    events = (
        SensorDropout(uav=3, start=20, stop=60),
        MeasurementOutlier(step=40, uav=1, sigmas=100.0),
        GpsNoise(sigma=15.0, start=70, stop=130),
        GpsNoise(sigma=30.0, start=150, stop=170, uav=5),
        UavLost(step=180, uav=2),
        UavLost(step=220, uav=4),
    )
    return base.replace(events=events, name="fig1e_events")


def _near_circles():
    """Fig. 1a started 1.5 km outside each hard circle, so the keep-out rule acts at once."""
    base = load_scenario(SCENARIOS / "fig1a_sc_sc.toml")
    teams = []
    for team in base.teams:
        guess = np.asarray(team.initial_guess)
        centroid = team.uav_positions.mean(axis=0)
        u = (centroid - guess) / np.linalg.norm(centroid - guess)
        offsets = team.uav_positions - centroid
        start = guess + u * (team.hard_radius + 1500.0) + 0.3 * offsets
        teams.append(team.replace(uav_positions=start, uav_headings=None))
    return base.replace(teams=tuple(teams), name="fig1a_near_circles")


def runs():
    """(name, scenario, simulate keyword arguments)."""
    out = []
    for stem in ("fig1a_sc_sc", "fig1d_tdoa_aoa", "fig1e_mixed", "fig2_dynamic"):
        scenario = load_scenario(SCENARIOS / f"{stem}.toml")
        out.append((f"{stem}_myopic", scenario, dict(mode="myopic", steps=1300, seed=11)))
        out.append((f"{stem}_horizon", scenario, dict(mode="horizon", steps=150, seed=12)))
    events = _events_variant()
    out.append(("fig1e_events_myopic", events, dict(mode="myopic", steps=300, seed=5)))
    out.append(("fig1e_events_huber_myopic", events, dict(mode="myopic", steps=300, seed=6, loss="huber")))
    out.append(("fig1e_events_horizon", events, dict(mode="horizon", steps=240, seed=5)))
    near = _near_circles()
    out.append(("fig1a_near_circles_myopic", near, dict(mode="myopic", steps=600, seed=3)))
    out.append(("fig1a_near_circles_horizon", near, dict(mode="horizon", steps=40, seed=3)))
    cumulative = load_scenario(SCENARIOS / "fig1e_mixed.toml").replace(information="cumulative")
    out.append(("fig1e_cumulative_myopic", cumulative, dict(mode="myopic", steps=400, seed=8)))
    fd = load_scenario(SCENARIOS / "fig1d_tdoa_aoa.toml")
    out.append(("fig1d_finite_difference_myopic", fd, dict(mode="myopic", steps=300, seed=9, gradient="finite-difference")))
    return out


def run(scenario, kwargs):
    """Replay one recorded run (what the test calls), in paper mode.

    The myopic runs were recorded before the safety layer existed: every scenario is replayed
    with ``min_separation = 0`` (the paper's soft factor alone), and the horizon planner with
    the hard 100 m node separation it always had.
    """
    import dataclasses

    kwargs = dict(kwargs)
    if "min_separation" in {f.name for f in dataclasses.fields(scenario)}:
        scenario = dataclasses.replace(scenario, min_separation=0.0)
    if kwargs.get("mode") == "horizon":
        from planner import RecedingHorizonPlanner

        options = {"min_separation": 100.0} if hasattr(scenario, "min_separation") else {}
        kwargs["planner"] = RecedingHorizonPlanner(scenario, horizon=20, ipopt_options=IPOPT, **options)
    return simulate(scenario, **kwargs)


def arrays_of(result) -> dict[str, np.ndarray]:
    names = [f.name for f in dataclasses.fields(result) if f.name not in ("metadata", "scenario") and f.name not in TIMING]
    return {name: np.asarray(getattr(result, name)) for name in names}


def metadata_of(result) -> dict:
    meta = {k: v for k, v in result.metadata.items() if k not in ("wall_time",)}
    return json.loads(json.dumps(meta, default=str))


def load(path: Path):
    """(scenario, kwargs, arrays, metadata) of a recorded file."""
    with np.load(path, allow_pickle=False) as data:
        scenario = scenario_from_dict(tomllib.loads(str(data["__scenario_toml"])))
        kwargs = json.loads(str(data["__kwargs"]))
        meta = json.loads(str(data["__metadata"]))
        arrays = {k: data[k] for k in data.files if not k.startswith("__")}
    return scenario, kwargs, arrays, meta


def main(horizon_only: bool = False, only: str | None = None) -> None:
    planned = runs()
    if only is not None and only not in [name for name, _, _ in planned]:
        raise SystemExit(f"--only {only}: no such run; the runs are {', '.join(name for name, _, _ in planned)}")
    for name, scenario, kwargs in planned:
        if (horizon_only and kwargs["mode"] != "horizon") or (only is not None and name != only):
            continue
        result = run(scenario, kwargs)
        arrays = arrays_of(result)
        np.savez_compressed(
            HERE / f"{name}.npz",
            __scenario_toml=np.array(dump_scenario_toml(scenario)),
            __kwargs=np.array(json.dumps(kwargs)),
            __metadata=np.array(json.dumps(metadata_of(result))),
            **arrays,
        )
        print(f"{name}: {result.steps} steps, {result.metadata['wall_time']:.1f} s, fallbacks {int(result.fallback.sum())}")
    if horizon_only or only is not None:
        return
    scenario = load_scenario(SCENARIOS / "fig1e_mixed.toml")
    summary = montecarlo(scenario, runs=4, mode="myopic", steps=200, seed=21, workers=1, keep_runs=False, figure=False)
    doc = summary.to_dict()
    for volatile in ("wall_time_s", "versions", "backend"):
        doc.pop(volatile, None)
    (HERE / "montecarlo_fig1e.json").write_text(json.dumps({"scenario_toml": dump_scenario_toml(scenario), "summary": doc}, indent=1) + "\n")
    print("montecarlo: done")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(horizon_only="--horizon" in args, only=args[args.index("--only") + 1] if "--only" in args[:-1] else None)
