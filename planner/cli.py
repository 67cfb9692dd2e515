"""The ``uavplan`` command: run, compare, montecarlo, export, demo, validate.

Installed as the console script ``uavplan`` and runnable as ``python -m planner``. Every
subcommand has ``--help`` with examples. Exit codes: 0 success; 2 bad usage or a bad
scenario file (one line on stderr naming the file, the key, what is expected and what was
given; no traceback); 1 anything else (the error is logged; the traceback only with
``--debug`` or ``--verbose``). Every file is written atomically.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
import traceback
from pathlib import Path
from typing import Sequence

from .comparison import DEFAULT_TARGET_AREA

__all__ = ["main", "build_parser", "demo_scenario_path", "DEMO_STEPS", "UsageError"]

PROG = "uavplan"
DEMO_SCENARIO = "fig1a_sc_sc.toml"
DEMO_STEPS = 2000
"""Steps of ``uavplan demo``: the paper's Fig. 1a mission (2000 s at T = 1 s), a few seconds."""
RUN_STEPS = 2000
COMPARE_STEPS = 500
MONTECARLO_STEPS = 500
MONTECARLO_RUNS = 16

log = logging.getLogger("uavplan")


class UsageError(Exception):
    """Bad usage or a bad input file: exit code 2 with one message line."""


# --------------------------------------------------------------------------------------------
# small helpers


def _number_parser(convert, expected: str, accept):
    """An argparse type: ``convert(text)``, refused unless ``accept(value)``, saying what was expected."""

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not accept(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    return parse


_positive_int = _number_parser(int, "a whole number >= 1", lambda v: v >= 1)
_nonnegative_int = _number_parser(int, "a whole number >= 0", lambda v: v >= 0)
_positive_float = _number_parser(float, "a finite number > 0", lambda v: math.isfinite(v) and v > 0)
_finite_float = _number_parser(float, "a finite number", math.isfinite)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _load_scenario(path: str):
    """Load a scenario file; every problem with it becomes a :class:`UsageError`."""
    from .scenario import ScenarioError, load_scenario

    try:
        return load_scenario(path)
    except ScenarioError as exc:
        raise UsageError(_one_line(str(exc))) from exc
    except IsADirectoryError:
        raise UsageError(f"{path}: is a directory, expected a scenario file (.toml)") from None
    except FileNotFoundError:
        raise UsageError(f"{path}: no such scenario file") from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot read the scenario file: {exc.strerror or exc}") from None
    except (ValueError, TypeError) as exc:
        raise UsageError(_one_line(f"{path}: {exc}")) from exc


def demo_scenario_path() -> Path:
    """The Fig. 1a scenario: ``examples/scenarios`` of a source checkout, else the packaged copy."""
    here = Path(__file__).resolve().parent
    checkout = here.parent / "examples" / "scenarios" / DEMO_SCENARIO
    if checkout.is_file():
        return checkout
    return here / "data" / DEMO_SCENARIO


def _default_out(scenario_path: str, suffix: str = "") -> Path:
    return Path("out") / (Path(scenario_path).stem + suffix)


@contextlib.contextmanager
def _progress(total: int, description: str, quiet: bool, unit: str = "step"):
    """A tqdm bar on stderr (off with ``--quiet`` or when stderr is not a terminal); yields a callback."""
    disable = quiet or not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
    if disable:
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(total=total, desc=description, unit=unit, file=sys.stderr, dynamic_ncols=True, leave=False)

    def callback(done: int, _total: int) -> None:
        bar.update(done - bar.n)

    try:
        yield callback
    finally:
        bar.close()


def _step_callback(callback):
    # simulate() reports progress(k, steps) after index k of 0..steps.
    return None if callback is None else (lambda k, steps: callback(k + 1, steps + 1))


def _fmt(value, unit: str = "", digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-" if value is None else str(value)
    text = f"{value:.{digits}g}"
    return f"{text} {unit}".rstrip()


def _print(args, *lines: str) -> None:
    if not getattr(args, "quiet", False):
        for line in lines:
            print(line)


def _team_names(scenario) -> list[str]:
    return [t.name or f"team {i}" for i, t in enumerate(scenario.teams)]


# --------------------------------------------------------------------------------------------
# figures


def _figure_of(drawn):
    """The Figure behind whatever a plotting function returned."""
    import numpy as np
    from matplotlib.figure import Figure

    if isinstance(drawn, Figure):
        return drawn
    if isinstance(drawn, (tuple, list)) and drawn and isinstance(drawn[0], Figure):
        return drawn[0]
    if isinstance(drawn, np.ndarray):
        return drawn.ravel()[0].figure
    if isinstance(drawn, (tuple, list)):
        return _figure_of(drawn[0])
    return drawn.figure


def _save(drawn, path: Path) -> Path:
    from ._atomic import atomic_path
    from .plotting import save_figure

    with atomic_path(path) as tmp:
        save_figure(_figure_of(drawn), tmp)
    return path


def _write_run_outputs(result, out: Path, *, animate: bool, frames: int) -> list[Path]:
    from ._atomic import atomic_path
    from . import plotting

    result.save(out)
    written = [out / "result.npz", out / "result.json"]
    written.append(_save(plotting.plot_trajectories(result), out / "trajectories.png"))
    written.append(_save(plotting.plot_metrics(result), out / "metrics.png"))
    if result.scenario is not None and any(team.is_dynamic for team in result.scenario.teams):
        written.append(_save(plotting.plot_allocation(result), out / "allocation.png"))
    if animate:
        gif = out / "trajectories.gif"
        with atomic_path(gif) as tmp:
            plotting.animate_trajectories(result, tmp, frames=frames)
        written.append(gif)
    return written


def _report_result(result, label: str) -> list[str]:
    from .results_io import result_summary

    s = result_summary(result)
    names = _team_names(result.scenario) if result.scenario is not None else [f"team {i}" for i in range(len(s["final_rmse_m"]))]
    lines = [f"{label}: {s['steps']} steps in {_fmt(result.metadata.get('wall_time'), 's', 3)}"]
    for i, name in enumerate(names):
        lines.append(
            f"  {name}: final error {_fmt(s['final_rmse_m'][i], 'm')}, "
            f"A_1sigma {_fmt(s['final_area_1sigma_m2'][i], 'm^2')}, "
            f"CRLB trace {_fmt(s['final_crlb_trace_m2'][i], 'm^2')}"
        )
    if s["min_distance_to_threats_m"]:
        lines.append(f"  closest approach to a threat: {_fmt(min(d for d in s['min_distance_to_threats_m'] if d is not None), 'm')}")
    if s["min_distance_between_uavs_m"] is not None:
        lines.append(f"  closest approach between UAVs: {_fmt(s['min_distance_between_uavs_m'], 'm')}")
    if result.metadata.get("mode") == "horizon":
        lines.append(f"  horizon steps that fell back to the myopic step: {s['fallback_steps']}")
    return lines


def _simulate(scenario, args, mode: str, description: str):
    from .simulation import simulate

    with _progress(args.steps + 1, description, args.quiet) as callback:
        return simulate(
            scenario,
            steps=args.steps,
            mode=mode,
            seed=args.seed,
            gradient=args.gradient,
            horizon=args.horizon,
            progress=_step_callback(callback),
        )


# --------------------------------------------------------------------------------------------
# subcommands


def cmd_run(args) -> int:
    scenario = _load_scenario(args.scenario)
    out = Path(args.out) if args.out else _default_out(args.scenario)
    result = _simulate(scenario, args, args.mode, f"{Path(args.scenario).stem} ({args.mode})")
    written = _write_run_outputs(result, out, animate=args.animate, frames=args.frames)
    _print(args, *_report_result(result, f"{Path(args.scenario).name}, {args.mode}, seed {args.seed}"))
    _print(args, f"wrote {out}/: " + ", ".join(p.name for p in written))
    return 0


def cmd_demo(args) -> int:
    path = demo_scenario_path()
    scenario = _load_scenario(str(path))
    out = Path(args.out)
    result = _simulate(scenario, args, "myopic", "demo (paper Fig. 1a)")
    written = _write_run_outputs(result, out, animate=args.animate, frames=args.frames)
    _print(args, *_report_result(result, "paper Fig. 1a (two SC teams), myopic, seed 0"))
    _print(args, f"wrote {out}/: " + ", ".join(p.name for p in written))
    return 0


def cmd_compare(args) -> int:
    from .comparison import compare_results, format_table
    from .results_io import result_summary

    scenario = _load_scenario(args.scenario)
    out = Path(args.out) if args.out else _default_out(args.scenario, "-compare")
    results = {}
    for mode in ("myopic", "horizon"):
        results[mode] = _simulate(scenario, args, mode, f"{Path(args.scenario).stem} ({mode})")
        results[mode].save(out / mode)
    from . import plotting

    figure = _save(plotting.plot_comparison(results), out / "comparison.png")
    rows = compare_results(results, args.target_area)
    summaries = {mode: result_summary(r) for mode, r in results.items()}
    print(f"{Path(args.scenario).name}: {args.steps} steps, seed {args.seed}, horizon H = {args.horizon}")
    table = format_table(rows, _team_names(scenario), args.target_area)
    width = len(table.splitlines()[0]) - 24
    print(table)
    print(f"{'fallback steps':{width}}" + "".join(f"{s['fallback_steps']:>12}" for s in summaries.values()))
    print(f"{'wall time [s]':{width}}" + "".join(f"{_fmt(r.metadata.get('wall_time'), digits=3):>12}" for r in results.values()))
    _print(args, f"wrote {figure}, {out / 'myopic'}/result.*, {out / 'horizon'}/result.*")
    return 0


def cmd_montecarlo(args) -> int:
    from .montecarlo import montecarlo

    scenario = _load_scenario(args.scenario)
    out = Path(args.out) if args.out else _default_out(args.scenario, f"-montecarlo-{args.mode}")
    kwargs = dict(
        runs=args.runs,
        mode=args.mode,
        steps=args.steps,
        seed=args.seed,
        out_dir=out,
        horizon=args.horizon,
        gradient=args.gradient,
        target_area=args.target_area,
        keep_runs=False,
    )
    with contextlib.ExitStack() as stack:
        if args.scheduler:
            try:
                from dask.distributed import Client
            except ImportError:
                raise UsageError("--scheduler needs dask.distributed: pip install 'dask[distributed]'") from None
            if args.workers is not None:
                log.warning("--workers is ignored with --scheduler: the cluster decides")
            try:
                client = Client(args.scheduler, timeout=args.connect_timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise RuntimeError(f"cannot connect to the Dask scheduler at {args.scheduler}: {_one_line(exc)}") from exc
            stack.enter_context(client)
            kwargs["executor"] = client.get_executor()
        else:
            kwargs["workers"] = args.workers
        description = f"{Path(args.scenario).stem} ({args.mode}, {args.steps} steps)"
        callback = stack.enter_context(_progress(args.runs, description, args.quiet, unit="run"))
        summary = montecarlo(scenario, progress=callback, **kwargs)
    backend = f"Dask at {args.scheduler}" if args.scheduler else summary.backend
    resumed = f", {summary.resumed} resumed from {out}" if summary.resumed else ""
    lines = [
        f"{summary.n_runs} runs of {Path(args.scenario).name} ({args.mode}, {args.steps} steps, seed {args.seed}) "
        f"on {backend}: {summary.wall_time:.3g} s{resumed}"
    ]
    final = summary.to_dict()["final"]
    for i, name in enumerate(_team_names(scenario)):
        team = final[f"team{i}"]
        e, a = team["final_rmse_m"], team["final_area_1sigma_m2"]
        lines.append(
            f"  {name}: final error median {_fmt(e['median'], 'm')} (5-95 %: {_fmt(e['p5'])}-{_fmt(e['p95'])}), "
            f"A_1sigma median {_fmt(a['median'], 'm^2')}; {team['runs_reaching_target']}/{summary.n_runs} runs "
            f"reached A_1sigma <= {_fmt(args.target_area, 'm^2')}"
        )
    lines.append(f"wrote {out}/: runs/, runs.csv, summary.json, montecarlo.png")
    _print(args, *lines)
    return 0


def cmd_export(args) -> int:
    from .export import export, parse_origin

    try:
        origin = parse_origin(args.origin)
    except ValueError as exc:
        raise UsageError(f"--origin: {exc}") from None
    result_dir = Path(args.result_dir)
    for name in ("result.npz", "result.json"):
        if not (result_dir / name).is_file():
            raise UsageError(f"{result_dir}: not a result directory (no {name}); write one with 'uavplan run'")
    try:
        written = export(result_dir, origin, fmt=args.format, out_dir=args.out, every=args.every, altitude=args.altitude)
    except (ValueError, TypeError) as exc:
        # A result.json whose scenario no longer validates, or a corrupt file: bad input.
        raise UsageError(_one_line(str(exc))) from exc
    _print(args, f"wrote {len(written)} file(s): " + ", ".join(str(p) for p in written))
    return 0


def cmd_validate(args) -> int:
    bad = 0
    for path in args.scenario:
        try:
            scenario = _load_scenario(path)
        except UsageError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            bad += 1
            continue
        teams = "; ".join(
            f"{name}: {t.n_uavs} UAVs, {'dynamic' if t.is_dynamic else ','.join(t.sensors)}"
            for name, t in zip(_team_names(scenario), scenario.teams)
        )
        label = f" ({scenario.name})" if scenario.name else ""
        print(
            f"ok: {path}{label}: {scenario.n_teams} team(s) [{teams}], {len(scenario.threats)} threat(s), "
            f"{scenario.speed:g} m/s, dt {scenario.dt:g} s, {scenario.turn_rate_deg:g} deg/s, {scenario.information} information"
        )
    return 2 if bad else 0


# --------------------------------------------------------------------------------------------
# the parser

_EPILOG = f"""\
examples:
  {PROG} demo                                     the paper's Fig. 1a into out/
  {PROG} validate examples/scenarios/fig2_dynamic.toml
  {PROG} run examples/scenarios/fig1a_sc_sc.toml --steps 1000 --out out/fig1a --animate
  {PROG} compare examples/scenarios/fig1d_tdoa_aoa.toml --steps 300
  {PROG} montecarlo examples/scenarios/fig1a_sc_sc.toml --runs 64 --steps 500 --out out/mc
  {PROG} export out/fig1a --origin 47.3977,8.5456,408 --format qgc-wpl

exit codes: 0 success, 2 bad usage or bad scenario file, 1 any other error.
'{PROG} COMMAND --help' shows the options and examples of each command.
"""

_RUN_EPILOG = f"""\
writes into DIR: result.npz (every array of the result) and result.json (scenario,
parameters, versions, seed, summary figures), trajectories.png, metrics.png,
allocation.png (when a team allocates its sensors dynamically), trajectories.gif (--animate).

examples:
  {PROG} run examples/scenarios/fig1a_sc_sc.toml
  {PROG} run examples/scenarios/fig2_dynamic.toml --mode horizon --horizon 10 --steps 300 --out out/fig2h
  {PROG} run examples/scenarios/fig1e_mixed.toml --seed 7 --animate --frames 80 --quiet
"""

_COMPARE_EPILOG = f"""\
runs the myopic and the horizon planner with the same seed, prints a table, writes
comparison.png and both results (DIR/myopic/, DIR/horizon/).

examples:
  {PROG} compare examples/scenarios/fig1a_sc_sc.toml
  {PROG} compare examples/scenarios/fig1d_tdoa_aoa.toml --steps 200 --horizon 10 --out out/cmp
"""

_MONTECARLO_EPILOG = f"""\
run i uses child i of numpy.random.SeedSequence(SEED): the numbers do not depend on the
workers or the backend. Every finished run is saved at once in DIR/runs/; running the same
command again resumes an interrupted campaign (and refuses a directory holding a different
one). Writes DIR/runs.csv (one row per run), DIR/summary.json (mean, median, 5th and 95th
percentile of the error and of A_1sigma over time, per team) and DIR/montecarlo.png.

examples:
  {PROG} montecarlo examples/scenarios/fig1a_sc_sc.toml --runs 32 --workers 4 --out out/mc
  {PROG} montecarlo examples/scenarios/fig2_dynamic.toml --runs 200 --scheduler tcp://10.0.0.5:8786
  {PROG} montecarlo examples/scenarios/fig1a_sc_sc.toml --runs 8 --mode horizon --steps 200 --horizon 10
"""

_EXPORT_EPILOG = f"""\
converts the local east-north paths to WGS 84 with pymap3d, ORIGIN being the geodetic
position of the local frame's origin (ALT ellipsoidal, m, default 0).
  qgc-wpl: one QGroundControl 'QGC WPL 110' mission per UAV (uav_00.waypoints, ...):
           item 0 = home (the origin), then NAV_WAYPOINT items at --altitude above home.
  geojson: mission.geojson, a FeatureCollection with a LineString per UAV and points for
           the emitters, the final estimates and the threats.

examples:
  {PROG} export out/fig1a --origin 47.3977,8.5456,408
  {PROG} export out/fig1a --origin 47.3977,8.5456 --format geojson --every 5 --out out/maps
"""

_DEMO_EPILOG = f"""\
runs the paper's Fig. 1a scenario (two teams of three scan-based UAVs, three threats) with
the myopic planner for {DEMO_STEPS} steps and writes result.npz, result.json,
trajectories.png and metrics.png into DIR ('make demo' runs '{PROG} demo --out out').

examples:
  {PROG} demo
  {PROG} demo --out /tmp/demo --animate
"""

_VALIDATE_EPILOG = f"""\
prints 'ok' and a short summary for each valid file; otherwise one line per bad file
naming the file, the line, the key, what is expected and what was given (exit code 2).

examples:
  {PROG} validate examples/scenarios/*.toml
"""


def _common(parser: argparse.ArgumentParser, *, quiet: bool = True) -> None:
    group = parser.add_argument_group("output")
    if quiet:
        group.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no report on stdout")
    group.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="log progress details (and tracebacks of errors)")
    group.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="debug logging and tracebacks of errors")


def _simulation_options(parser: argparse.ArgumentParser, steps: int, *, mode: bool = True) -> None:
    if mode:
        parser.add_argument("--mode", choices=("myopic", "horizon"), default="myopic", help="planner (default: myopic)")
    parser.add_argument("--steps", type=_nonnegative_int, default=steps, metavar="N", help=f"planning steps (default: {steps})")
    parser.add_argument("--seed", type=_nonnegative_int, default=0, metavar="S", help="seed of the measurement noise (default: 0)")
    parser.add_argument("--horizon", type=_positive_int, default=20, metavar="H", help="horizon length of the horizon planner (default: 20)")
    parser.add_argument(
        "--gradient",
        choices=("exact", "finite-difference"),
        default="exact",
        help="steering gradient of the myopic planner and the horizon fallback (default: exact)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``uavplan`` (for documentation tools and tests)."""
    from importlib import metadata

    try:
        version = metadata.version("uavplan")
    except metadata.PackageNotFoundError:
        version = "unknown"
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Centralized path planning of UAV teams that geolocate radio emitters with AOA, TDOA and "
        "scan-based sensors: closed-loop runs, planner comparisons, Monte Carlo campaigns, mission export.",
        epilog=_EPILOG,
        formatter_class=formatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {version}")
    parser.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="log progress details")
    parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="debug logging and tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    sub.required = True

    p = sub.add_parser("run", help="run one closed-loop simulation and write its result and figures",
                       description="Run the closed loop (measure, estimate, plan, move, allocate) on a scenario file.",
                       epilog=_RUN_EPILOG, formatter_class=formatter)
    p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file (docs/scenario-format.md)")
    _simulation_options(p, RUN_STEPS)
    p.add_argument("--out", metavar="DIR", help="output directory (default: out/<scenario name>)")
    p.add_argument("--animate", action="store_true", help="also write trajectories.gif")
    p.add_argument("--frames", type=_positive_int, default=60, metavar="N", help="frames of the animation (default: 60)")
    _common(p)
    p.set_defaults(handler=cmd_run)

    p = sub.add_parser("compare", help="myopic against horizon planner on the same seed",
                       description="Run the myopic and the receding-horizon planner on one scenario with the same seed.",
                       epilog=_COMPARE_EPILOG, formatter_class=formatter)
    p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file")
    _simulation_options(p, COMPARE_STEPS, mode=False)
    p.add_argument("--target-area", type=_positive_float, default=DEFAULT_TARGET_AREA, metavar="M2",
                   help=f"A_1sigma level (m^2) whose first crossing the table reports (default: {DEFAULT_TARGET_AREA:g})")
    p.add_argument("--out", metavar="DIR", help="output directory (default: out/<scenario name>-compare)")
    _common(p)
    p.set_defaults(handler=cmd_compare)

    p = sub.add_parser("montecarlo", help="many seeded runs on local processes or a Dask cluster",
                       description="A Monte Carlo campaign of seeded closed-loop runs, resumable.",
                       epilog=_MONTECARLO_EPILOG, formatter_class=formatter)
    p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file")
    p.add_argument("--runs", type=_positive_int, default=MONTECARLO_RUNS, metavar="R", help=f"number of runs (default: {MONTECARLO_RUNS})")
    _simulation_options(p, MONTECARLO_STEPS)
    p.add_argument("--workers", type=_positive_int, default=None, metavar="W",
                   help="local worker processes (default: one per CPU; 1 runs in this process)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on the Dask cluster of this scheduler (e.g. tcp://host:8786)")
    p.add_argument("--connect-timeout", type=_positive_float, default=10.0, metavar="SECONDS",
                   help="time allowed to reach the Dask scheduler (default: 10)")
    p.add_argument("--target-area", type=_positive_float, default=10.0, metavar="M2",
                   help="A_1sigma level (m^2) whose first crossing runs.csv reports (default: 10)")
    p.add_argument("--out", metavar="DIR", help="campaign directory (default: out/<scenario name>-montecarlo-<mode>)")
    _common(p)
    p.set_defaults(handler=cmd_montecarlo)

    p = sub.add_parser("export", help="waypoints as QGroundControl missions or GeoJSON",
                       description="Export the paths of a saved result as geodetic waypoints.",
                       epilog=_EXPORT_EPILOG, formatter_class=formatter)
    p.add_argument("result_dir", metavar="RESULT_DIR", help="directory written by 'uavplan run' (result.npz, result.json)")
    p.add_argument("--origin", required=True, metavar="LAT,LON[,ALT]", help="geodetic origin of the local frame (deg, deg, m)")
    p.add_argument("--format", choices=("qgc-wpl", "geojson"), default="qgc-wpl", help="output format (default: qgc-wpl)")
    p.add_argument("--every", type=_positive_int, default=10, metavar="N",
                   help="keep every N-th step as a waypoint, and the last (default: 10)")
    p.add_argument("--altitude", type=_finite_float, default=100.0, metavar="M", help="flight altitude above home, m (default: 100)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: RESULT_DIR)")
    _common(p)
    p.set_defaults(handler=cmd_export)

    p = sub.add_parser("demo", help="the paper's Fig. 1a scenario with defaults everywhere",
                       description="Run the paper's Fig. 1a scenario and write its figures.",
                       epilog=_DEMO_EPILOG, formatter_class=formatter)
    p.add_argument("--out", metavar="DIR", default="out", help="output directory (default: out)")
    p.add_argument("--steps", type=_nonnegative_int, default=DEMO_STEPS, metavar="N", help=f"planning steps (default: {DEMO_STEPS})")
    p.add_argument("--animate", action="store_true", help="also write trajectories.gif")
    p.add_argument("--frames", type=_positive_int, default=60, metavar="N", help="frames of the animation (default: 60)")
    _common(p)
    p.set_defaults(handler=cmd_demo, seed=0, horizon=20, gradient="exact")

    p = sub.add_parser("validate", help="check scenario files and say what is wrong",
                       description="Check scenario files.", epilog=_VALIDATE_EPILOG, formatter_class=formatter)
    p.add_argument("scenario", metavar="SCENARIO.toml", nargs="+", help="scenario file(s)")
    _common(p, quiet=False)
    p.set_defaults(handler=cmd_validate)
    return parser


# --------------------------------------------------------------------------------------------
# entry point


def _configure_logging(verbose: bool, debug: bool) -> None:
    level = logging.DEBUG if debug else logging.INFO if verbose else logging.WARNING
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{PROG}: %(levelname)s: %(message)s"))
    root = logging.getLogger()
    for old in [h for h in root.handlers if getattr(h, "_uavplan", False)]:
        root.removeHandler(old)
    handler._uavplan = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(level)
    if not debug:
        # Library chatter (IPOPT fallbacks are counted in the report) stays below warnings.
        for name in ("distributed", "matplotlib", "PIL"):
            logging.getLogger(name).setLevel(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``uavplan`` command; returns the exit code."""
    if "matplotlib.pyplot" not in sys.modules:
        import matplotlib

        matplotlib.use("Agg")  # the command only writes files
    parser = build_parser()
    args = parser.parse_args(argv)  # exits 2 on bad usage
    verbose, debug = getattr(args, "verbose", False), getattr(args, "debug", False)
    _configure_logging(verbose, debug)
    try:
        return int(args.handler(args) or 0)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the command's last line of defence
        from .montecarlo import CampaignMismatchError

        if isinstance(exc, CampaignMismatchError):
            print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
            return 2
        if verbose or debug:
            traceback.print_exc(file=sys.stderr)
        log.error("%s: %s%s", type(exc).__name__, _one_line(exc), "" if (verbose or debug) else " (--debug shows the traceback)")
        return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
