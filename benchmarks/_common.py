"""Helpers of the benchmark suite: timing, statistics, result rows, machine info, scenarios."""

from __future__ import annotations

import cProfile
import datetime as _dt
import gc
import io
import json
import math
import os
import platform
import pstats
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"


# --------------------------------------------------------------------------- timing


@contextmanager
def no_gc():
    """Garbage collection off while timing micro-benchmarks (as :mod:`timeit` does)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def interleaved(calls: dict, per_round: dict, rounds: int, warmup: int = 20) -> dict[str, np.ndarray]:
    """Time every call of ``calls`` (name -> zero-argument callable) one by one, interleaved.

    Each call is first run ``warmup`` times untimed; then, ``rounds`` times over, each name is
    called ``per_round[name]`` times in a row, every call timed on its own. Interleaving makes
    the candidates and their baselines see the same machine load (the other core may be busy).
    Returns name -> array of seconds.
    """
    out = {name: [] for name in calls}
    with no_gc():
        for name, fn in calls.items():
            for _ in range(warmup):
                fn()
        clock = time.perf_counter
        for _ in range(rounds):
            for name, fn in calls.items():
                bucket = out[name]
                for _ in range(per_round[name]):
                    t0 = clock()
                    fn()
                    bucket.append(clock() - t0)
    return {name: np.array(v) for name, v in out.items()}


def stats(samples) -> dict:
    """median, p90, max, mean, min and count of a sample of times (seconds)."""
    a = np.asarray(samples, dtype=float)
    if a.size == 0:
        return {"n": 0, "median": None, "p90": None, "max": None, "mean": None, "min": None}
    return {
        "n": int(a.size),
        "median": float(np.median(a)),
        "p90": float(np.percentile(a, 90)),
        "max": float(a.max()),
        "mean": float(a.mean()),
        "min": float(a.min()),
    }


# --------------------------------------------------------------------------- rows


UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}


def fmt(value, unit: str) -> str:
    """A measured number for the table."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    if unit in UNITS:
        v = value / UNITS[unit]
        return f"{v:.3g} {unit}" if abs(v) < 1000 else f"{v:.0f} {unit}"
    if unit == "x":
        return f"{value:.3g}x"
    if unit == "deg":
        return f"{value:.2g} deg"
    if unit in ("", "int"):
        return f"{value:.4g}" if isinstance(value, float) else str(value)
    return f"{value:.3g} {unit}"


def row(section: str, quantity: str, measured, unit: str = "", target=None, op: str = "<=", note: str = "") -> dict:
    """One line of the table. ``target`` in the same base unit as ``measured`` (seconds for times)."""
    if target is None:
        met = None
        target_text = "-"
    else:
        ok = measured is not None and math.isfinite(measured)
        met = bool(ok and (measured <= target if op == "<=" else measured >= target))
        target_text = f"{op} {fmt(target, unit)}"
    return {
        "section": section,
        "quantity": quantity,
        "measured": None if measured is None or not math.isfinite(float(measured)) else float(measured),
        "unit": unit,
        "display": fmt(measured, unit),
        "target": target_text,
        "target_value": None if target is None else float(target),
        "op": op if target is not None else None,
        "met": met,
        "note": note,
    }


def jsonable(obj):
    """``obj`` with numpy types turned into plain Python and non-finite floats into None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def atomic_write_json(path: Path, document: dict) -> None:
    """Write ``document`` to ``path`` through a temporary file in the same directory and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(jsonable(document), indent=1, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


# --------------------------------------------------------------------------- machine


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git(*args) -> str | None:
    # Read-only queries (rev-parse, status) only.
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def machine_info() -> dict:
    import casadi
    import scipy

    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "hostname": platform.node(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": affinity,
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "casadi": casadi.__version__,
        "date": _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds"),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "git_commit": _git("rev-parse", "HEAD"),
        "git_tracked_changes": None if status is None else bool(status),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
    }


def load_average():
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


# --------------------------------------------------------------------------- profiles


def profile(fn, n: int = 1, top: int = 15, sort: str = "tottime") -> str:
    """cProfile of ``n`` calls of ``fn``: the ``top`` functions by ``sort`` as text."""
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(n):
        fn()
    prof.disable()
    buf = io.StringIO()
    st = pstats.Stats(prof, stream=buf)
    st.sort_stats(sort).print_stats(top)
    lines = [ln.rstrip() for ln in buf.getvalue().splitlines()]
    # Drop the preamble up to the column header, shorten paths.
    start = next((i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls")), 0)
    text = "\n".join(ln for ln in lines[start:] if ln.strip())
    for p in sorted({p for p in sys.path if p and "site-packages" in p}, key=len, reverse=True):
        text = text.replace(p + "/", "")
    # The standard library's own path (sys.base_prefix: the interpreter the venv was made from) too.
    return text.replace(str(ROOT) + "/", "").replace(sys.prefix + "/", "").replace(sys.base_prefix + "/", "")


# --------------------------------------------------------------------------- scenarios


def scenario(name: str):
    from planner import load_scenario

    return load_scenario(SCENARIOS / name)


def lookahead_time(runs, scenario: str, mode: str, team: int, level: float, steps: int = 2000):
    """Team ``team``'s time (s) to ``level`` in the seed-0 run of today's objective among ``results_lookahead.json``'s ``runs``; None where absent."""
    for r in runs:
        if (r["scenario"], r["seed"], r["mode"], r["steps"]) == (scenario, 0, mode, steps) and r["variant"] in ("", "today"):
            return r["time_to_area_s"][f"{level:g}"][team]
    return None


def lifted_problem(hp, team_sensors):
    """``hp``'s lifted NLP (IPOPT's, for its cold starts and rescue), built now where it was not; None where the planner has none.

    The planner builds it at its first use; a benchmark builds it beforehand so that the first
    call times the solve, not the build.
    """
    from planner.steering.horizon_constraints import all_constraints

    if hp._lifted is None:
        return None
    return hp._lifted.problem(hp.structure_sensors(team_sensors), hp._constraints or all_constraints(hp))


def call_parts(hp, team_sensors) -> list:
    """``(planner, team_sensors)`` of every NLP solve in ``hp``'s last call: ``hp``'s own, or each team planner's where the call planned the teams apart."""
    if hp.planned_apart:
        return [(child, (team_sensors[i],)) for i, child in enumerate(hp.team_planners())]
    return [(hp, team_sensors)]


SYNTHETIC_COMBOS = [("SC", "SC", "AOA"), ("TDOA", "TDOA", "AOA"), ("AOA",) * 3, ("SC",) * 3, ("TDOA",) * 3]


def synthetic_scenario(n_teams: int, n_threats: int = 3, spacing: float = 60e3):
    """``n_teams`` teams of 3 on a square grid (``spacing`` apart), each with its own emitter.

    Team ``i``'s emitter sits at its grid node, its initial guess 3.2 km off, its UAVs start
    about 40 km east-north-east of it (as in the paper's scenarios), with hybrid sensor
    combinations cycling through SC,SC,AOA / TDOA,TDOA,AOA / AOA x3 / SC x3 / TDOA x3.
    ``n_threats`` threats lie between the first nodes of the grid.
    """
    from planner import Scenario, Team, Threat

    base = scenario("fig1e_mixed.toml")
    side = math.ceil(math.sqrt(n_teams))
    offsets = np.array([[-1e3, 0.5e3], [0.0, -1e3], [1e3, 0.5e3]])
    teams = []
    for i in range(n_teams):
        emitter = np.array([(i % side) * spacing, (i // side) * spacing])
        teams.append(
            Team(
                emitter=emitter,
                initial_guess=emitter + [2e3, -2.5e3],
                uav_positions=emitter + [36e3, 18.5e3] + offsets,
                sensors=SYNTHETIC_COMBOS[i % len(SYNTHETIC_COMBOS)],
                beta=5.0 if i % 2 == 0 else 8.0,
                hard_radius=5e3 if i % 2 == 0 else 8e3,
                name=f"team {i + 1}",
            )
        )
    threats = [
        Threat(center=[(l % side) * spacing + 20e3, (l // side) * spacing + 10e3 + 3e3 * l], kappa=2000.0 if l % 3 == 2 else 500.0)
        for l in range(n_threats)
    ]
    return Scenario(teams=teams, threats=threats, noise=base.noise, speed=base.speed, dt=base.dt,
                    turn_rate_deg=base.turn_rate_deg, clearance=base.clearance, name=f"synthetic_{n_teams}_teams")


def flat_sensors(scn) -> tuple[str, ...]:
    return tuple(k for team in scn.teams for k in team.sensors)


def team_sensors(scn) -> tuple[tuple[str, ...], ...]:
    return tuple(tuple(team.sensors) for team in scn.teams)
