"""What the commands share: exit-2 errors, argument types, scenario loading, progress, reports, outputs."""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
from pathlib import Path

__all__ = ["PROG", "DEMO_STEPS", "UsageError", "demo_scenario_path"]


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
_nonnegative_float = _number_parser(float, "a finite number >= 0", lambda v: math.isfinite(v) and v >= 0)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _load_scenario(path: str):
    """Load a scenario file; every problem with it becomes a :class:`UsageError`."""
    from ..scenario import ScenarioError, load_scenario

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
    here = Path(__file__).resolve().parent.parent
    checkout = here.parent / "examples" / "scenarios" / DEMO_SCENARIO
    if checkout.is_file():
        return checkout
    return here / "data" / DEMO_SCENARIO


def _default_out(scenario_path: str, suffix: str = "") -> Path:
    return Path("out") / (Path(scenario_path).stem + suffix)


RUN_FILES = ("result.npz", "result.json", "trajectories.png", "metrics.png", "safety.png", "allocation.png", "trajectories.gif")
"""What ``uavplan run`` (and ``demo``) may write into its directory."""


def _check_out(directory: Path, files=(), option: str = "--out") -> Path:
    """``directory`` checked before any work: a bad output location is a :class:`UsageError`."""
    from .._atomic import check_output_directory

    try:
        return check_output_directory(directory, files)
    except ValueError as exc:
        raise UsageError(f"{option}: {exc}") from None


def _on_terminal(quiet: bool) -> bool:
    """Progress bars show only on a terminal (not in a pipe, a file or a CI log) and not with ``--quiet``."""
    return not quiet and hasattr(sys.stderr, "isatty") and sys.stderr.isatty()


@contextlib.contextmanager
def _progress(total: int, description: str, quiet: bool, unit: str = "step"):
    """A tqdm bar on stderr (off with ``--quiet`` or when stderr is not a terminal); yields a callback."""
    if not _on_terminal(quiet):
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(total=total, desc=description, unit=unit, file=sys.stderr, dynamic_ncols=True, leave=False)

    def callback(done: int, total: int) -> None:
        if total != bar.total:
            bar.total = total
        bar.update(done - bar.n)

    try:
        yield callback
    finally:
        bar.close()


@contextlib.contextmanager
def _phases(total: int, description: str, quiet: bool):
    """A bar over ``total`` named phases (figures, files); yields ``begin(name)``, called as each starts."""
    if not _on_terminal(quiet):
        yield lambda name: None
        return
    from tqdm import tqdm

    bar = tqdm(total=total, desc=description, unit="file", file=sys.stderr, dynamic_ncols=True, leave=False)
    started = False

    def begin(name: str) -> None:
        nonlocal started
        if started:
            bar.update(1)
        started = True
        bar.set_postfix_str(name)  # refreshes: the name shows while the phase runs

    try:
        yield begin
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
    """What a person reads for each team: its name, else "team 1", "team 2", ... (one-based)."""
    return [t.name or f"team {i + 1}" for i, t in enumerate(scenario.teams)]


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
    from ..plotting import save_figure

    return save_figure(_figure_of(drawn), path)


def _animate(result, path: Path, frames: int, quiet: bool) -> Path:
    """The GIF, with a bar over its frames and the encoding that follows them."""
    from .. import plotting

    with _progress(frames + 1, path.name, quiet, unit="frame") as callback:
        return plotting.animate_trajectories(result, path, frames=frames, progress=callback)


def _remove_earlier_outputs(out: Path, writes) -> list[Path]:
    """Delete what an earlier run left in ``out`` that this one will not replace, and say which.

    A run directory describes one run: the figures this run does not draw (a GIF without
    ``--animate``, the allocation of a scenario without dynamic teams) and every export of
    the earlier result would otherwise sit beside the new result as if they were its own.
    Other files are left alone.
    """
    from ..results.export import EXPORT_FILES

    if not out.is_dir():
        return []
    stale = [out / name for name in RUN_FILES if name not in writes and (out / name).is_file()]
    for pattern in EXPORT_FILES.values():
        stale += [p for p in sorted(out.glob(pattern)) if p.is_file()]
    for path in stale:
        path.unlink()
    if stale:
        log.warning("removed from %s what an earlier run left there: %s", out, ", ".join(p.name for p in stale))
    return stale


def _write_run_outputs(result, out: Path, *, animate: bool, frames: int, quiet: bool = False, figures: bool = True) -> list[Path]:
    """The result files and (unless ``figures`` is False) its figures; whatever an earlier run left there and this one does not write is removed."""
    from .. import plotting

    dynamic = result.scenario is not None and any(team.is_dynamic for team in result.scenario.teams)
    plots = []
    if figures:
        plots = [("trajectories.png", plotting.plot_trajectories), ("metrics.png", plotting.plot_metrics)]
        if result.scenario is not None:
            plots.append(("safety.png", plotting.plot_safety))
        if dynamic:
            plots.append(("allocation.png", plotting.plot_allocation))
    animate = animate and figures
    writes = {"result.npz", "result.json", "trajectories.gif"} if animate else {"result.npz", "result.json"}
    writes |= {name for name, _ in plots}
    _remove_earlier_outputs(out, writes)
    written = [out / "result.npz", out / "result.json"]
    with _phases(1 + len(plots) + animate, f"writing {out}", quiet) as begin:
        begin("result.npz, result.json")
        result.save(out)
        for name, plot in plots:
            begin(name)
            written.append(_save(plot(result), out / name))
        if animate:
            begin("trajectories.gif")
            # animate_trajectories writes atomically itself: a temporary of a temporary would be
            # named ..trajectories.gif.X.tmp.gif.Y.tmp.gif and outlive a killed run.
            written.append(_animate(result, out / "trajectories.gif", frames, quiet))
    return written


def _report_result(result, label: str) -> list[str]:
    from ..results import result_summary

    s = result_summary(result)
    names = _team_names(result.scenario) if result.scenario is not None else [f"team {i + 1}" for i in range(len(s["final_rmse_m"]))]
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


def _horizon_options(args) -> dict:
    """The horizon planner's options the command line asks for (``--solver``, ``--jit`` / ``--no-jit``, ``--circle-horizon``, ``--terminal``,
    ``--cold-start``, ``--proximal``, ``--joint``, ``--guide``, ``--terminal-allocation``)."""
    circle = getattr(args, "circle_horizon", None)
    if circle is not None and circle > args.horizon:
        raise UsageError(f"--circle-horizon ({circle}) must not exceed --horizon ({args.horizon})")
    solver, cold, proximal = getattr(args, "solver", "fatrop"), getattr(args, "cold_start", "ipopt"), getattr(args, "proximal", None)
    if solver == "ipopt" and (cold != "ipopt" or proximal):
        raise UsageError("--cold-start fatrop and --proximal apply to --solver fatrop")
    options = dict(solver=solver, jit=getattr(args, "jit", "auto"), circle_horizon=circle, terminal=getattr(args, "terminal", "fixed"))
    # Only where asked for, so that a campaign's options (its identity on resume) read as before.
    if cold != "ipopt":
        options["cold_start"] = cold
    if proximal is not None:
        options["proximal"] = proximal
    if getattr(args, "joint", False):
        options["split_teams"] = False
    if getattr(args, "guide", False):
        if getattr(args, "joint", False):
            raise UsageError("--guide plans the teams it does not guide each with its own NLP: it cannot go with --joint")
        options["guide"] = True
    allocation = getattr(args, "terminal_allocation", "final")
    if allocation != "final":
        options["terminal_allocation"] = allocation
    timeout = getattr(args, "solve_timeout", None)
    if timeout is not None:
        options["solve_timeout"] = timeout
    criterion = getattr(args, "criterion", "sum")
    if criterion != "sum":
        options["criterion"] = criterion
    return options


def _horizon_planner(scenario, args):
    """The horizon planner the command line asks for (``--horizon`` and :func:`_horizon_options`)."""
    from ..steering import RecedingHorizonPlanner
    from ..steering.guide import GuideUnsupported

    options = _horizon_options(args)
    try:
        return RecedingHorizonPlanner(scenario, horizon=args.horizon, gradient=args.gradient, **options)
    except GuideUnsupported as exc:  # the scenario has what the guide does not plan for
        raise UsageError(f"--guide: {exc}") from exc


def _simulate(scenario, args, mode: str, description: str):
    from ..closed_loop import simulate

    planner = _horizon_planner(scenario, args) if mode == "horizon" else None
    with _progress(args.steps + 1, description, args.quiet) as callback:
        return simulate(
            scenario,
            steps=args.steps,
            mode=mode,
            seed=args.seed,
            gradient=args.gradient,
            horizon=args.horizon,
            planner=planner,
            progress=_step_callback(callback),
        )

