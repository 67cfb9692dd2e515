"""The argument parser of ``uavplan``: every subcommand, its options and its examples."""

from __future__ import annotations

import argparse
import re
import sys

from ..studies.comparison import DEFAULT_TARGET_AREA
from .commands import cmd_compare, cmd_compile, cmd_demo, cmd_export, cmd_montecarlo, cmd_run, cmd_validate
from .common import (
    COMPARE_STEPS,
    DEMO_STEPS,
    MONTECARLO_RUNS,
    MONTECARLO_STEPS,
    PROG,
    RUN_STEPS,
    _finite_float,
    _nonnegative_float,
    _nonnegative_int,
    _positive_float,
    _positive_int,
)


_EPILOG = f"""\
examples:
  {PROG} demo                                     the paper's Fig. 1a into out/
  {PROG} validate examples/scenarios/fig2_dynamic.toml
  {PROG} run examples/scenarios/fig1a_sc_sc.toml --steps 1000 --out out/fig1a --animate
  {PROG} compare examples/scenarios/fig1d_tdoa_aoa.toml --steps 300
  {PROG} montecarlo examples/scenarios/fig1a_sc_sc.toml --runs 64 --steps 500 --out out/mc
  {PROG} export out/fig1a --origin 47.3977,8.5456,408 --format qgc-wpl
  {PROG} compile examples/scenarios/fig1a_sc_sc.toml   the horizon NLPs' callbacks, before a mission

exit codes: 0 success, 2 bad usage or bad scenario file, 1 any other error.
'{PROG} COMMAND --help' shows the options and examples of each command.
"""

_RUN_EPILOG = f"""\
writes into DIR: result.npz (every array of the result) and result.json (scenario,
parameters, versions, seed, summary figures), trajectories.png, metrics.png, safety.png,
allocation.png (when a team allocates its sensors dynamically), trajectories.gif (--animate);
with --no-figures the two result files alone (uavplan export and the library read them).

examples:
  {PROG} run examples/scenarios/fig1a_sc_sc.toml
  {PROG} run examples/scenarios/fig2_dynamic.toml --mode horizon --horizon 10 --steps 300 --out out/fig2h
  {PROG} run examples/scenarios/fig1e_mixed.toml --seed 7 --animate --frames 80 --quiet
  {PROG} run examples/scenarios/fig1d_tdoa_aoa.toml --steps 5000 --no-figures --out out/long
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
percentile of the error, of A_1sigma and of the CRLB trace over time, per team, and the
Monte Carlo MSE over the mean CRLB trace with its 95 % chi-square band) and
DIR/montecarlo.png.

examples:
  {PROG} montecarlo examples/scenarios/fig1a_sc_sc.toml --runs 32 --workers 4 --out out/mc
  {PROG} montecarlo examples/scenarios/fig2_dynamic.toml --runs 200 --scheduler tcp://10.0.0.5:8786
  {PROG} montecarlo examples/scenarios/fig1a_sc_sc.toml --runs 8 --mode horizon --steps 200 --horizon 10
"""

_EXPORT_EPILOG = f"""\
converts the local east-north paths to WGS 84 with pymap3d, ORIGIN being the geodetic
position of the local frame's origin (ALT ellipsoidal, m, default 0, from -1000 to 10000);
southern latitudes and western longitudes are negative (--origin -34.9,138.6).
  qgc-wpl: one QGroundControl 'QGC WPL 110' mission per UAV (uav_01.waypoints, ...):
           item 0 = home (the origin), then NAV_WAYPOINT items at --altitude above home.
  qgc-plan: one QGroundControl .plan file per UAV (uav_01.plan, ...): the waypoints and a
           geofence with the operating area (inclusion polygon), the no-fly zones
           (exclusion polygons) and the hard threat circles (exclusion circles).
  geojson: mission.geojson, a FeatureCollection with a LineString per UAV and points for
           the emitters, the final estimates and the threats.

examples:
  {PROG} export out/fig1a --origin 47.3977,8.5456,408
  {PROG} export out/fig1a --origin 47.3977,8.5456 --format geojson --every 5 --out out/maps
  {PROG} export out/fig1a --origin -34.9285,138.6007,50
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


_COMPILE_EPILOG = f"""\
compiles, and waits for, the C callbacks of every horizon NLP the planner starts this
scenario with (each team's and the joint one; with --circle-horizon the shorter ones too)
into ~/.cache/uavplan/jit (or $UAVPLAN_JIT_CACHE), one to two minutes each on a miss.
Without it the horizon planner compiles them in the background on first use and runs
slower until they are built; the numbers are the same either way.

examples:
  {PROG} compile examples/scenarios/fig1a_sc_sc.toml
  {PROG} compile examples/scenarios/zones_concave.toml --horizon 12
"""


COORDINATE_OPTIONS = ("--origin",)
"""Options whose value is a coordinate list that may start with a minus (``--origin -34.9,138.6``)."""

_NEGATIVE_VALUE = re.compile(r"^-(?:\d|\.\d|inf|nan)", re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` that reads ``--origin -34.9,138.6`` as ``--origin=-34.9,138.6``.

    argparse takes a value that starts with ``-`` and is not a plain number for an option
    and stops with "expected one argument"; southern latitudes and western longitudes all
    start so. Before parsing, a coordinate option (:data:`COORDINATE_OPTIONS`, or a prefix
    argparse would accept for it) followed by such a value is joined with it.
    """

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(_join_coordinates(args, _coordinate_spellings(self)), namespace)


def _coordinate_spellings(parser: argparse.ArgumentParser) -> set[str]:
    """Every spelling of a coordinate option in ``parser`` and its subcommands, abbreviations included."""
    spellings: set[str] = set()
    parsers = [parser]
    while parsers:
        current = parsers.pop()
        options = [o for o in current._option_string_actions if o.startswith("--")]
        for option in COORDINATE_OPTIONS:
            if option in options:
                spellings.add(option)
                if current.allow_abbrev:
                    for n in range(3, len(option)):
                        prefix = option[:n]
                        if [o for o in options if o.startswith(prefix)] == [option]:
                            spellings.add(prefix)
        for action in current._actions:
            if isinstance(action, argparse._SubParsersAction):
                parsers.extend(action.choices.values())
    return spellings


def _join_coordinates(args: list[str], spellings: set[str]) -> list[str]:
    out, i = [], 0
    while i < len(args):
        token = args[i]
        if token in spellings and i + 1 < len(args) and _NEGATIVE_VALUE.match(args[i + 1]):
            out.append(f"{token}={args[i + 1]}")
            i += 2
            continue
        if token == "--":  # everything after is positional
            out.extend(args[i:])
            break
        out.append(token)
        i += 1
    return out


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
    parser.add_argument("--solver", choices=("fatrop", "ipopt"), default="fatrop",
                        help="solver of the horizon NLP: fatrop on the stage-wise form, or IPOPT on the lifted form (default: fatrop)")
    jit = parser.add_mutually_exclusive_group()
    jit.add_argument("--jit", action="store_const", const=True, dest="jit", default="auto",
                     help="compile the horizon NLP's callbacks with the C compiler before using them (fatrop; once per NLP structure, "
                          "cached on disk; the first compilation takes minutes). Default: compiled callbacks where the cache has "
                          "them, else the virtual machine while they compile in the background (the same numbers, only faster)")
    jit.add_argument("--no-jit", action="store_const", const=False, dest="jit",
                     help="CasADi's virtual machine only: start no compilation")
    parser.add_argument("--circle-horizon", type=_positive_int, default=None, metavar="N",
                        help="plan N nodes instead of H while every UAV circles near its keep-out circle (default: always H)")
    parser.add_argument("--cold-start", choices=("ipopt", "fatrop"), default="ipopt",
                        help="solver of the horizon's cold starts with --solver fatrop: IPOPT on the lifted NLP, "
                             "or fatrop (default: ipopt)")
    parser.add_argument("--proximal", type=_nonnegative_float, default=None, metavar="W",
                        help="weight of the proximal term on the turns in fatrop's solves, per rad^2; 0 turns it off "
                             "(default: 1e-3)")
    parser.add_argument("--joint", action="store_true",
                        help="plan every team with one horizon NLP at every step (default: each team with its own while "
                             "the teams are too far apart for their separation rows to matter)")
    parser.add_argument("--guide", action="store_true",
                        help="horizon: fly each fixed-sensor team by the mission guide, a coarse plan of its whole approach, "
                             "until it is within 5 km of its keep-out circle (scenarios without no-fly zones, operating area "
                             "or hard threat circles)")
    parser.add_argument("--terminal-allocation", choices=("final", "nodes", "current"), default="final",
                        help="the sensors of a dynamic team's planned measurements in the horizon NLP: the terminal ones of eq. (21)'s "
                             "allocation at the last plan's final node (final), those and every node's at the last plan's nodes "
                             "(nodes), or the step's allocation everywhere (current) (default: final)")
    parser.add_argument("--solve-timeout", type=_positive_float, default=None, metavar="S",
                        help="horizon (fatrop): give up a fatrop solve after S seconds (each runs in a child process; "
                             "default: no limit)")
    parser.add_argument("--criterion", choices=("sum", "steps"), default="sum",
                        help="the horizon NLP's information term: log det of all the information the plan gathers (sum), or the "
                             "mean of each planned step's own log det (steps; instantaneous scenarios only) (default: sum)")
    parser.add_argument("--terminal", choices=("fixed", "time_left"), default="fixed",
                        help="what the horizon's final node counts for the rest of the mission: 4.5 spans of measurements, "
                             "or the steps the run has left after the span (default: fixed)")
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
    parser = _Parser(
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
    _add_run(sub, formatter)
    _add_compare(sub, formatter)
    _add_montecarlo(sub, formatter)
    _add_export(sub, formatter)
    _add_demo(sub, formatter)
    _add_validate(sub, formatter)
    _add_compile(sub, formatter)
    return parser


def _add_run(sub, formatter) -> None:
    p = sub.add_parser("run", help="run one closed-loop simulation and write its result and figures",
                       description="Run the closed loop (measure, estimate, plan, move, allocate) on a scenario file.",
                       epilog=_RUN_EPILOG, formatter_class=formatter)
    p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file (docs/scenario-format.md)")
    _simulation_options(p, RUN_STEPS)
    p.add_argument("--out", metavar="DIR", help="output directory (default: out/<scenario name>)")
    p.add_argument("--animate", action="store_true", help="also write trajectories.gif")
    p.add_argument("--frames", type=_positive_int, default=60, metavar="N", help="frames of the animation (default: 60)")
    p.add_argument("--no-figures", action="store_true",
                   help="write result.npz and result.json only (figures an earlier run left in DIR are removed)")
    _common(p)
    p.set_defaults(handler=cmd_run)


def _add_compare(sub, formatter) -> None:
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


def _add_montecarlo(sub, formatter) -> None:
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
    p.add_argument("--target-area", type=_positive_float, default=DEFAULT_TARGET_AREA, metavar="M2",
                   help=f"A_1sigma level (m^2) whose first crossing runs.csv reports, as in compare (default: {DEFAULT_TARGET_AREA:g})")
    p.add_argument("--out", metavar="DIR", help="campaign directory (default: out/<scenario name>-montecarlo-<mode>)")
    _common(p)
    p.set_defaults(handler=cmd_montecarlo)


def _add_export(sub, formatter) -> None:
    p = sub.add_parser("export", help="waypoints as QGroundControl missions or GeoJSON",
                       description="Export the paths of a saved result as geodetic waypoints.",
                       epilog=_EXPORT_EPILOG, formatter_class=formatter)
    p.add_argument("result_dir", metavar="RESULT_DIR", help="directory written by 'uavplan run' (result.npz, result.json)")
    p.add_argument("--origin", required=True, metavar="LAT,LON[,ALT]",
                   help="geodetic origin of the local frame (deg, deg, m); south and west are negative: --origin -34.9,138.6")
    p.add_argument("--format", choices=("qgc-wpl", "qgc-plan", "geojson"), default="qgc-wpl", help="output format (default: qgc-wpl)")
    p.add_argument("--every", type=_positive_int, default=10, metavar="N",
                   help="keep every N-th step as a waypoint, and the last (default: 10)")
    p.add_argument("--altitude", type=_finite_float, default=100.0, metavar="M",
                   help="flight altitude above home, m, from -10000 to 30000 (default: 100)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: RESULT_DIR)")
    _common(p)
    p.set_defaults(handler=cmd_export)


def _add_demo(sub, formatter) -> None:
    p = sub.add_parser("demo", help="the paper's Fig. 1a scenario with defaults everywhere",
                       description="Run the paper's Fig. 1a scenario and write its figures.",
                       epilog=_DEMO_EPILOG, formatter_class=formatter)
    p.add_argument("--out", metavar="DIR", default="out", help="output directory (default: out)")
    p.add_argument("--steps", type=_nonnegative_int, default=DEMO_STEPS, metavar="N", help=f"planning steps (default: {DEMO_STEPS})")
    p.add_argument("--animate", action="store_true", help="also write trajectories.gif")
    p.add_argument("--frames", type=_positive_int, default=60, metavar="N", help="frames of the animation (default: 60)")
    _common(p)
    p.set_defaults(handler=cmd_demo, seed=0, horizon=20, gradient="exact")


def _add_validate(sub, formatter) -> None:
    p = sub.add_parser("validate", help="check scenario files and say what is wrong",
                       description="Check scenario files.", epilog=_VALIDATE_EPILOG, formatter_class=formatter)
    p.add_argument("scenario", metavar="SCENARIO.toml", nargs="+", help="scenario file(s)")
    _common(p, quiet=False)
    p.set_defaults(handler=cmd_validate)


def _add_compile(sub, formatter) -> None:
    p = sub.add_parser("compile", help="compile the horizon planner's NLP callbacks for a scenario, before a mission",
                       description="Compile the horizon NLPs' callbacks of a scenario into the cache.",
                       epilog=_COMPILE_EPILOG, formatter_class=formatter)
    p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file")
    p.add_argument("--horizon", type=_positive_int, default=20, metavar="H", help="horizon length of the horizon planner (default: 20)")
    p.add_argument("--circle-horizon", type=_positive_int, default=None, metavar="N",
                   help="also the NLPs of N nodes the planner uses while every UAV circles (default: none)")
    p.add_argument("--joint", action="store_true", help="the planner plans every team with one NLP: only that one")
    _common(p)
    p.set_defaults(handler=cmd_compile, gradient="exact", jit="auto")
