"""The uavplan command, driven for real in subprocesses; every test reads back what it wrote."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from planner import SimulationResult, load_scenario, simulate
from planner.montecarlo import montecarlo

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"
FIG1A = SCENARIOS / "fig1a_sc_sc.toml"
FIG2 = SCENARIOS / "fig2_dynamic.toml"
ENV = {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
TIMING_FIELDS = {"planning_time", "solver_time", "allocation_time"}


def uavplan(*args, cwd=None, timeout=180) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "planner", *map(str, args)],
        capture_output=True, text=True, cwd=cwd, env=ENV, timeout=timeout,
    )


def assert_real_png(path: Path, min_size=(400, 300)) -> None:
    with Image.open(path) as image:
        assert image.format == "PNG", path
        assert image.size[0] >= min_size[0] and image.size[1] >= min_size[1], (path, image.size)
        pixels = np.asarray(image.convert("L"), dtype=float)
    assert pixels.std() > 5, f"{path} looks blank"


def assert_same_arrays(a: SimulationResult, b: SimulationResult, skip=TIMING_FIELDS) -> None:
    for name in SimulationResult.array_fields():
        if name in skip:
            continue
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name


# ---- help and usage


@pytest.mark.parametrize("command", [None, "run", "compare", "montecarlo", "export", "demo", "validate"])
def test_help_with_examples(command):
    proc = uavplan(*([command] if command else []), "--help")
    assert proc.returncode == 0, proc.stderr
    assert "examples:" in proc.stdout and "uavplan" in proc.stdout


def test_bad_usage_exits_2():
    proc = uavplan("run", FIG1A, "--steps", "-4")
    assert proc.returncode == 2 and "--steps" in proc.stderr
    proc = uavplan("fly")
    assert proc.returncode == 2
    proc = uavplan("run", FIG1A, "--mode", "greedy")
    assert proc.returncode == 2 and "greedy" in proc.stderr


def test_console_script_is_installed():
    script = Path(sys.executable).with_name("uavplan")
    if not script.exists():
        script = shutil.which("uavplan")
        if script is None:
            pytest.skip("the uavplan console script is not installed next to this interpreter")
    proc = subprocess.run([str(script), "--version"], capture_output=True, text=True, env=ENV, timeout=60)
    assert proc.returncode == 0 and proc.stdout.startswith("uavplan ")


# ---- bad scenario files


@pytest.fixture()
def bad_scenarios(tmp_path):
    text = FIG1A.read_text()
    cases = {
        "unknown.toml": (text.replace("hard_radius_km = 8.0", "hard_radus_km = 8.0"), "teams[1].hard_radus_km"),
        "type.toml": (text.replace("beta = 8.0 ", 'beta = "eight" '), "teams[1].beta"),
        "value.toml": (text.replace("hard_radius_km = 8.0", "hard_radius_km = -8.0"), "teams[1].hard_radius"),
        "syntax.toml": ("speed = [\n", "invalid TOML"),
        "fast.toml": (text.replace("speed = 30.0 ", "speed = 1e308 "), "speed"),
        "far.toml": (text.replace("emitter_km = [20.0, 30.0]", "emitter_km = [20.0, 3e300]"), "teams[1].emitter"),
        "deep.toml": ("speed = " + "[" * 100_000 + "]" * 100_000 + "\n", "too deeply"),
        "deep_key.toml": (text.replace("beta = 8.0 ", "beta = " + "[" * 2_000 + "]" * 2_000 + " "), "'beta'"),
    }
    paths = {}
    for name, (content, field) in cases.items():
        (tmp_path / name).write_text(content)
        paths[tmp_path / name] = field
    return paths


def test_bad_scenario_is_one_clear_line_exit_2(bad_scenarios, tmp_path, capsys):
    from planner.cli import main

    # `run` in this process (the same code path as the command's), one file at a time ...
    for path, field in bad_scenarios.items():
        assert main(["run", str(path), "--steps", "3", "--out", str(tmp_path / "x")]) == 2, path
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1, lines
        assert str(path) in lines[0] and field in lines[0], lines[0]
    assert not (tmp_path / "x").exists()
    # ... `validate` of them all in one real process: a line each, the exit code 2, no traceback ...
    proc = uavplan("validate", *bad_scenarios)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == len(bad_scenarios) and "Traceback" not in proc.stderr, proc.stderr
    for line, (path, field) in zip(lines, bad_scenarios.items()):
        assert str(path) in line and field in line, line
    # ... and `run` in real processes: the deepest file (the parser's recursion) and a missing one.
    deep = next(p for p in bad_scenarios if p.name == "deep.toml")
    proc = uavplan("run", deep, "--steps", "3", "--out", tmp_path / "x")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "too deeply" in proc.stderr, proc.stderr
    proc = uavplan("run", tmp_path / "missing.toml")
    assert proc.returncode == 2 and "missing.toml" in proc.stderr and "Traceback" not in proc.stderr


def test_bad_scenario_message_says_expected_and_given(bad_scenarios):
    path = next(p for p in bad_scenarios if p.name == "type.toml")
    line = uavplan("validate", path).stderr.strip()
    assert "must be a number" in line and "'eight'" in line and "line 60" in line


def test_validate_ok():
    proc = uavplan("validate", *sorted(SCENARIOS.glob("*.toml")))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == len(list(SCENARIOS.glob("*.toml"))) and all(line.startswith("ok: ") for line in lines)
    by_name = {line.split()[1]: line for line in lines}
    fig1a = by_name[str(FIG1A)]
    assert "2 team(s)" in fig1a and "3 threat(s)" in fig1a and "allocation" not in fig1a
    # Dynamic teams: how they allocate and what a step of it costs.
    assert by_name[str(FIG2)].count("allocation: exhaustive over 9 combinations") == 2
    assert "allocation: greedy search of the 3^12" in by_name[str(SCENARIOS / "dynamic12.toml")]
    assert "ms a step" in by_name[str(SCENARIOS / "dynamic12.toml")]


def test_other_errors_exit_1_with_traceback_only_on_request():
    args = ("montecarlo", FIG1A, "--runs", "1", "--steps", "1", "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1")
    proc = uavplan(*args)
    assert proc.returncode == 1
    assert "Dask scheduler" in proc.stderr and "Traceback" not in proc.stderr
    proc = uavplan(*args, "--debug")
    assert proc.returncode == 1 and "Traceback" in proc.stderr


# ---- run, export


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "fig2"
    proc = uavplan("run", FIG2, "--steps", 30, "--seed", 4, "--out", out, "--animate", "--frames", 6)
    assert proc.returncode == 0, proc.stderr
    assert "final error" in proc.stdout
    return out


def test_run_writes_result_and_figures(run_dir):
    names = {p.name for p in run_dir.iterdir()}
    assert {"result.npz", "result.json", "trajectories.png", "metrics.png", "allocation.png", "trajectories.gif"} <= names
    assert not [n for n in names if n.startswith(".")], names  # no temporary left behind
    for name in ("trajectories.png", "metrics.png", "allocation.png"):
        assert_real_png(run_dir / name)
    with Image.open(run_dir / "trajectories.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == 6 and gif.size[0] >= 300


def test_run_result_round_trips(run_dir):
    loaded = SimulationResult.load(run_dir)
    scenario = load_scenario(FIG2)
    assert loaded.scenario == scenario
    assert loaded.metadata["seed"] == 4 and loaded.metadata["steps"] == 30 and loaded.metadata["mode"] == "myopic"
    expected = simulate(scenario, steps=30, seed=4)
    assert_same_arrays(expected, loaded)
    with np.load(run_dir / "result.npz", allow_pickle=False) as data:
        assert set(data.files) == set(SimulationResult.array_fields())
        for name in SimulationResult.array_fields():
            assert data[name].dtype == getattr(loaded, name).dtype
    doc = json.loads((run_dir / "result.json").read_text())
    assert doc["seed"] == 4 and doc["summary"]["final_rmse_m"] == pytest.approx(expected.rmse[-1].tolist())


def test_run_without_dynamic_teams_has_no_allocation_figure(tmp_path):
    proc = uavplan("run", FIG1A, "--steps", 5, "--out", tmp_path, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""
    assert (tmp_path / "trajectories.png").exists() and not (tmp_path / "allocation.png").exists()
    # --no-figures: the result files alone, and the figures of the run before are gone (they were of another run)
    proc = uavplan("run", FIG1A, "--steps", 3, "--out", tmp_path, "--quiet", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert {p.name for p in tmp_path.iterdir()} == {"result.npz", "result.json"}
    assert SimulationResult.load(tmp_path).steps == 3
    proc = uavplan("run", FIG1A, "--steps", 3, "--out", tmp_path, "--no-figures", "--animate")
    assert proc.returncode == 2 and "--no-figures" in proc.stderr and "Traceback" not in proc.stderr


def test_export_qgc_wpl_and_geojson(run_dir, tmp_path):
    mavwp = pytest.importorskip("pymavlink.mavwp")
    import pymap3d

    origin = (47.3977, 8.5456, 408.0)
    proc = uavplan("export", run_dir, "--origin", "47.3977,8.5456,408", "--format", "qgc-wpl", "--every", 10, "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = SimulationResult.load(run_dir)
    files = sorted(tmp_path.glob("uav_*.waypoints"))
    assert len(files) == result.positions.shape[1] == 6
    ks = [0, 10, 20, 30]
    for u, path in enumerate(files):
        loader = mavwp.MAVWPLoader()
        assert loader.load(str(path)) == 1 + len(ks)
        items = [loader.wp(i) for i in range(1, loader.count())]
        lat, lon = np.array([w.x for w in items]), np.array([w.y for w in items])
        e, n, _ = pymap3d.geodetic2enu(lat, lon, origin[2] + np.array([w.z for w in items]), *origin)
        np.testing.assert_allclose(np.stack([e, n], axis=1), result.positions[ks, u], atol=1e-6, rtol=0)

    proc = uavplan("export", run_dir, "--origin", "47.3977,8.5456", "--format", "geojson", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "mission.geojson").read_text())
    kinds = [f["geometry"]["type"] for f in doc["features"]]
    assert kinds.count("LineString") == 6 and kinds.count("Point") == 2 + 2 + 3

    proc = uavplan("export", run_dir, "--origin", "147,8")
    assert proc.returncode == 2 and "latitude" in proc.stderr
    proc = uavplan("export", tmp_path / "nothing", "--origin", "47,8")
    assert proc.returncode == 2 and "not a result directory" in proc.stderr


@pytest.mark.parametrize(
    "argv, origin",
    [
        (["--origin", "-34.9,138.6"], "-34.9,138.6"),  # Adelaide: south
        (["--origin", "-34.6,-58.4,25"], "-34.6,-58.4,25"),  # Buenos Aires: south and west, with altitude
        (["--origin", "40.7,-74.0"], "40.7,-74.0"),  # New York: west
        (["--origin", "-.5,-.5"], "-.5,-.5"),
        (["--origin", "-33.9, 18.4, 10"], "-33.9, 18.4, 10"),  # one argument with spaces
        (["--orig", "-1e1,2e1"], "-1e1,2e1"),  # an abbreviated option
        (["--origin=-12.0,-77.0"], "-12.0,-77.0"),  # the spelling that always worked
    ],
)
def test_export_origin_accepts_southern_and_western_coordinates(argv, origin):
    from planner.cli import build_parser

    args = build_parser().parse_args(["export", "some/dir", *argv, "--format", "geojson"])
    assert args.origin == origin and args.format == "geojson" and args.result_dir == "some/dir"


def test_export_origin_still_needs_a_value(capsys):
    from planner.cli import build_parser

    for argv in (["--origin", "-q"], ["--origin"], ["--origin", "--format", "geojson"]):
        with pytest.raises(SystemExit) as info:
            build_parser().parse_args(["export", "some/dir", *argv])
        assert info.value.code == 2
    assert "--origin" in capsys.readouterr().err


@pytest.mark.parametrize("origin", ["-34.9,138.6", "-22.9,-43.2,12"])
def test_export_to_a_southern_origin(run_dir, tmp_path, origin):
    proc = uavplan("export", run_dir, "--origin", origin, "--format", "geojson", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "mission.geojson").read_text())
    lat, lon, *alt = (float(v) for v in origin.split(","))
    assert doc["properties"]["origin"] == {"lat_deg": lat, "lon_deg": lon, "alt_m": alt[0] if alt else 0.0}
    first = doc["features"][0]["geometry"]["coordinates"][0]
    assert abs(first[1] - lat) < 1.0 and abs(first[0] - lon) < 1.0


@pytest.mark.parametrize(
    "option, match",
    [(("--altitude", "1e300"), "altitude"), (("--altitude", "-50000"), "altitude"), (("--origin", "47,8,1e300"), "origin altitude")],
)
def test_export_refuses_altitudes_outside_a_sane_range(run_dir, tmp_path, option, match):
    args = ("--origin", "47.3977,8.5456") if option[0] != "--origin" else ()
    proc = uavplan("export", run_dir, *args, *option, "--out", tmp_path / "x")
    assert proc.returncode == 2 and match in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())


@pytest.mark.parametrize("damage", ["truncated npz", "empty json", "other run's arrays"])
def test_export_of_a_damaged_result_is_one_line_naming_the_file(run_dir, tmp_path, damage):
    broken = tmp_path / "broken"
    shutil.copytree(run_dir, broken)
    if damage == "truncated npz":
        data = (broken / "result.npz").read_bytes()
        (broken / "result.npz").write_bytes(data[: len(data) // 2])
        culprit = broken / "result.npz"
    elif damage == "empty json":
        (broken / "result.json").write_bytes(b"")
        culprit = broken / "result.json"
    else:  # a 3-UAV result's arrays beside the 6-UAV scenario
        scenario = load_scenario(FIG2)
        simulate(scenario.replace(teams=scenario.teams[:1]), steps=30).save(tmp_path / "small")
        shutil.copy(tmp_path / "small" / "result.npz", broken / "result.npz")
        culprit = broken / "result.npz"
    proc = uavplan("export", broken, "--origin", "47.3977,8.5456", "--out", tmp_path / "x")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr and str(culprit) in lines[0], lines
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())


# ---- output locations checked before any work (issue 13, defect 2)


def _bad_location(tmp_path: Path, kind: str) -> Path:
    if kind == "a file":
        (tmp_path / "afile").write_text("precious\n")
        return tmp_path / "afile"
    if kind == "under a file":
        (tmp_path / "afile").write_text("precious\n")
        return tmp_path / "afile" / "sub"
    if kind == "dangling link":
        (tmp_path / "link").symlink_to(tmp_path / "gone" / "away")
        return tmp_path / "link"
    if kind == "read-only":
        if os.geteuid() == 0:
            pytest.skip("root writes into read-only directories")
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        return ro / "out"
    if kind == "a file where a figure goes":
        (tmp_path / "out" / "trajectories.png").mkdir(parents=True)
        return tmp_path / "out"
    raise AssertionError(kind)


LONG = ("--steps", 200_000)  # minutes of work: an error after it would time the test out


@pytest.mark.parametrize("kind", ["a file", "under a file", "dangling link", "read-only"])
@pytest.mark.parametrize(
    "command",
    [
        ("run", FIG1A, *LONG),
        ("demo", *LONG),
        ("compare", FIG1A, *LONG),
        ("montecarlo", FIG1A, "--runs", 1000, *LONG, "--workers", 1),
    ],
    ids=["run", "demo", "compare", "montecarlo"],
)
def test_a_bad_output_location_is_refused_before_any_work(tmp_path, kind, command):
    out = _bad_location(tmp_path, kind)
    proc = uavplan(*command, "--out", out, "--quiet", timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr and "--out" in lines[0] and str(out) in lines[0], lines
    if kind in ("a file", "under a file"):
        assert (tmp_path / "afile").read_text() == "precious\n"


@pytest.mark.parametrize("kind", ["a file", "under a file", "dangling link", "a file where a figure goes"])
def test_export_and_run_check_their_output_files_first(run_dir, tmp_path, kind):
    out = _bad_location(tmp_path, kind)
    if kind == "a file where a figure goes":
        proc = uavplan("run", FIG1A, *LONG, "--out", out, timeout=60)
        culprit = out / "trajectories.png"
    else:
        proc = uavplan("export", run_dir, "--origin", "47,8", "--out", out, timeout=60)
        culprit = out
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(culprit) in lines[0], lines


def test_library_writers_name_a_bad_output_location(tmp_path):
    (tmp_path / "afile").write_text("x")
    result = simulate(load_scenario(FIG1A), steps=2)
    with pytest.raises(ValueError, match=r"afile.*not a directory"):
        result.save(tmp_path / "afile")
    with pytest.raises(ValueError, match=r"afile.*not a directory"):
        montecarlo(load_scenario(FIG1A), runs=1, steps=1, workers=1, out_dir=tmp_path / "afile" / "mc")
    from planner.results.export import export

    result.save(tmp_path / "ok")
    with pytest.raises(ValueError, match=r"afile.*not a directory"):
        export(tmp_path / "ok", (47.0, 8.0), out_dir=tmp_path / "afile")


# ---- temporaries of killed runs (issue 13, defect 9)


def test_a_later_run_removes_the_temporaries_a_killed_run_left(tmp_path, monkeypatch):
    import planner._atomic as atomic
    from planner.cli import main

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    stale = [
        f".trajectories.png.{int(dead.stdout)}-1a2b3c4d.tmp.png",
        "..trajectories.png.1a2b3c4d.tmp.png.5e6f7a8b.tmp.png",  # what an older version could leave
        f".trajectories.gif.{int(dead.stdout)}-99999999.tmp.gif",
    ]
    out = tmp_path / "out"
    out.mkdir()
    for name in stale:
        (out / name).write_bytes(b"half a file")
    (out / ".keep").write_text("not ours")
    asked = []
    make = atomic._temporary_name
    monkeypatch.setattr(atomic, "_temporary_name", lambda path: (asked.append(Path(path)), make(path))[1])
    assert main(["run", str(FIG2), "--steps", "3", "--out", str(out), "--animate", "--frames", "2", "--quiet"]) == 0
    hidden = sorted(p.name for p in out.iterdir() if p.name.startswith("."))
    assert hidden == [".keep"], hidden
    assert asked and not [p for p in asked if atomic._TEMPORARY.match(p.name)], asked  # never a temporary of a temporary


# ---- a run directory describes one run (issue 13, defect 10)


def test_a_rerun_removes_what_an_earlier_run_left_and_says_which(run_dir, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(run_dir, out)  # fig2 (dynamic teams), 30 steps, animated
    for fmt in ("qgc-wpl", "geojson"):
        assert uavplan("export", out, "--origin", "47,8", "--format", fmt).returncode == 0
    (out / "notes.txt").write_text("mine")
    earlier = {p.name for p in out.iterdir()}
    assert {"trajectories.gif", "allocation.png", "mission.geojson", "uav_01.waypoints"} <= earlier

    bad = tmp_path / "bad.toml"
    bad.write_text("speed = -1\n")
    assert uavplan("run", bad, "--out", out).returncode == 2
    assert {p.name for p in out.iterdir()} == earlier  # a run that does not happen removes nothing

    proc = uavplan("run", FIG1A, "--steps", 4, "--out", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    now = {p.name for p in out.iterdir()}
    assert now == {"result.npz", "result.json", "trajectories.png", "metrics.png", "safety.png", "notes.txt"}, now
    removed = sorted(earlier - now)
    assert "trajectories.gif" in removed and "uav_06.waypoints" in removed
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and all(name in lines[0] for name in removed) and str(out) in lines[0], lines
    assert SimulationResult.load(out).steps == 4


def test_one_target_area_default_for_compare_montecarlo_and_the_library():
    """Issue 13, defect 15: the A_1sigma target has one default, 1e-3 m^2, wherever it is asked for."""
    import inspect

    from planner.cli import build_parser
    from planner.studies import DEFAULT_TARGET_AREA
    from planner.studies.montecarlo import DEFAULT_TARGET_AREA as MONTECARLO_DEFAULT

    parser = build_parser()
    compare = parser.parse_args(["compare", "s.toml"]).target_area
    campaign = parser.parse_args(["montecarlo", "s.toml"]).target_area
    assert compare == campaign == DEFAULT_TARGET_AREA == MONTECARLO_DEFAULT == 1e-3
    assert inspect.signature(montecarlo).parameters["target_area"].default == DEFAULT_TARGET_AREA
    for command in ("compare", "montecarlo"):
        text = " ".join(uavplan(command, "--help").stdout.split())
        assert "(default: 0.001)" in text.rsplit("--target-area M2", 1)[1][:200]


def test_numbering_is_one_based_in_everything_people_read(tmp_path):
    """Issue 13, defect 14: team 1 and UAV 1 are the first everywhere a person reads."""
    unnamed = tmp_path / "unnamed.toml"
    unnamed.write_text("\n".join(line for line in FIG1A.read_text().splitlines() if not line.startswith('name = "team')))
    assert all(t.name == "" for t in load_scenario(unnamed).teams)
    checked = uavplan("validate", unnamed).stdout
    assert "team 1: 3 UAVs" in checked and "team 2: 3 UAVs" in checked and "team 0" not in checked
    out = tmp_path / "run"
    proc = uavplan("run", unnamed, "--steps", 3, "--out", out)
    assert proc.returncode == 0 and "  team 1: final error" in proc.stdout and "team 0" not in proc.stdout, proc.stdout
    pair = json.loads((out / "result.json").read_text())["summary"]["closest_uav_pair"]
    assert all(1 <= u <= 6 for u in pair)
    assert uavplan("export", out, "--origin", "47,8").returncode == 0
    assert sorted(p.name for p in out.glob("uav_*.waypoints")) == [f"uav_{u:02d}.waypoints" for u in range(1, 7)]
    assert uavplan("export", out, "--origin", "47,8", "--format", "geojson").returncode == 0
    features = json.loads((out / "mission.geojson").read_text())["features"]
    paths = [f["properties"] for f in features if f["properties"]["kind"] == "path"]
    assert [p["uav"] for p in paths] == [1, 2, 3, 4, 5, 6] and [p["team"] for p in paths] == [1, 1, 1, 2, 2, 2]
    assert sorted(f["properties"]["team"] for f in features if f["properties"]["kind"] == "emitter") == [1, 2]
    assert sorted(f["properties"]["threat"] for f in features if f["properties"]["kind"] == "threat") == [1, 2, 3]
    mc = tmp_path / "mc"
    proc = uavplan("montecarlo", unnamed, "--runs", 2, "--steps", 3, "--workers", 1, "--out", mc)
    assert proc.returncode == 0 and "  team 1: final error" in proc.stdout and "team 0" not in proc.stdout, proc.stdout
    header = (mc / "runs.csv").read_text().splitlines()[0]
    assert "team1_final_rmse_m" in header and "team2_final_rmse_m" in header and "team0" not in header
    assert sorted(json.loads((mc / "summary.json").read_text())["final"]) == ["team1", "team2"]


# ---- progress for every long phase, on a terminal only (issue 13, defect 13)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _stderr_of(argv, monkeypatch, terminal: bool) -> str:
    from planner.cli import main

    err = _Terminal() if terminal else io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    assert main([str(a) for a in argv]) == 0
    return err.getvalue()


def test_every_long_phase_shows_progress_on_a_terminal(tmp_path, monkeypatch):
    out = tmp_path / "run"
    shown = _stderr_of(["run", FIG2, "--steps", 6, "--out", out, "--animate", "--frames", 4], monkeypatch, terminal=True)
    for phase in ("fig2_dynamic (myopic)", "result.npz", "trajectories.png", "metrics.png", "allocation.png", "trajectories.gif"):
        assert phase in shown, (phase, shown[-600:])
    assert "frame" in shown and "/5" in shown  # four frames and the encoding of the GIF
    shown = _stderr_of(["export", out, "--origin", "47,8", "--format", "geojson"], monkeypatch, terminal=True)
    assert "mission.geojson" in shown
    shown = _stderr_of(["compare", FIG1A, "--steps", 2, "--horizon", 3, "--out", tmp_path / "cmp"], monkeypatch, terminal=True)
    assert all(phase in shown for phase in ("(myopic)", "(horizon)", "comparison.png")), shown[-600:]
    shown = _stderr_of(["montecarlo", FIG1A, "--runs", 2, "--steps", 2, "--workers", 1, "--out", tmp_path / "mc"], monkeypatch, terminal=True)
    assert all(phase in shown for phase in ("run", "montecarlo.png")), shown[-600:]


def test_no_progress_off_a_terminal_or_with_quiet(tmp_path, monkeypatch):
    assert _stderr_of(["run", FIG2, "--steps", 3, "--out", tmp_path / "a", "--animate", "--frames", 2], monkeypatch, terminal=False) == ""
    assert _stderr_of(["run", FIG2, "--steps", 3, "--out", tmp_path / "b", "--animate", "--frames", 2, "--quiet"], monkeypatch, terminal=True) == ""


# ---- compare, demo


def test_compare(tmp_path):
    proc = uavplan("compare", FIG1A, "--steps", 8, "--horizon", 4, "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    header = next(line for line in proc.stdout.splitlines() if "myopic" in line and "horizon" in line)
    assert header.split()[-2:] == ["myopic", "horizon"]
    assert "final RMSE" in proc.stdout and "time to A_1sigma" in proc.stdout and "fallback steps" in proc.stdout
    # One planning call plans both teams: its times come once, not under each team (issue 13, defect 16),
    # with the first call (its set-up) apart from the later ones and from the solver's own time,
    # labelled with the solver the run used (fatrop by default: no time limit, an iteration limit).
    teams, run = proc.stdout.split("all teams (one planning call a step)")
    assert "planning" not in teams and run.count("median planning time") == 1
    assert "first planning call" in run and "later steps" in run and "max fatrop time [ms] (no time limit; max_iter 50)" in run
    assert "IPOPT" not in run
    assert_real_png(tmp_path / "comparison.png", min_size=(600, 300))
    myopic, horizon = SimulationResult.load(tmp_path / "myopic"), SimulationResult.load(tmp_path / "horizon")
    assert myopic.metadata["mode"] == "myopic" and horizon.metadata["mode"] == "horizon"
    from planner.studies import planning_times

    times = planning_times({"myopic": myopic, "horizon": horizon})
    assert times["horizon"].first_ms == horizon.planning_time[0] * 1e3
    assert times["horizon"].max_after_first_ms == horizon.planning_time[1:].max() * 1e3
    assert times["horizon"].max_solver_ms == horizon.solver_time.max() * 1e3 and math.isnan(times["myopic"].max_solver_ms)
    assert myopic.steps == horizon.steps == 8
    assert_same_arrays(simulate(load_scenario(FIG1A), steps=8), myopic)


def test_packaged_demo_scenario_matches_the_example():
    assert (ROOT / "planner" / "data" / "fig1a_sc_sc.toml").read_bytes() == FIG1A.read_bytes()


def test_demo_with_defaults_is_quick(tmp_path):
    """What 'make demo' runs: the paper's Fig. 1a with every default."""
    proc = uavplan("demo", "--out", tmp_path / "out", timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "out"
    for name in ("trajectories.png", "metrics.png"):
        assert_real_png(out / name, min_size=(800, 600))
    result = SimulationResult.load(out)
    assert result.steps == 2000 and result.scenario == load_scenario(FIG1A)


# ---- montecarlo


MC_ARGS = ("--runs", 10, "--steps", 150, "--seed", 11, "--workers", 2)


def run_files(out: Path) -> list[str]:
    runs = out / "runs"
    return sorted(p.name for p in runs.iterdir() if p.name.startswith("run_")) if runs.is_dir() else []


def read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_montecarlo_killed_midway_resumes_every_run_once(tmp_path):
    out = tmp_path / "mc"
    command = [sys.executable, "-m", "planner", "montecarlo", str(FIG1A), *map(str, MC_ARGS), "--out", str(out)]
    proc = subprocess.Popen(command, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(run_files(out)) < 3:
            assert proc.poll() is None, f"the campaign ended before it could be killed: {proc.stderr.read()}"
            assert time.monotonic() < deadline, "no run finished in time"
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the command and its worker processes
        proc.wait(timeout=30)
        proc.stderr.close()
    before = {name: (out / "runs" / name).stat().st_mtime_ns for name in run_files(out)}
    assert 3 <= len(before) < 10, before
    assert not (out / "runs.csv").exists()

    again = subprocess.run(command, capture_output=True, text=True, env=ENV, timeout=180)
    assert again.returncode == 0, again.stderr
    assert f"{len(before)} resumed" in again.stdout
    assert run_files(out) == [f"run_{i:05d}.npz" for i in range(10)]
    assert not [p.name for p in (out / "runs").iterdir() if p.name.startswith(".")]  # no torn temporaries
    for name, stamp in before.items():  # finished runs were kept, not recomputed
        assert (out / "runs" / name).stat().st_mtime_ns == stamp
    rows = read_rows(out / "runs.csv")
    assert [int(r["run"]) for r in rows] == list(range(10))

    # The same numbers as an uninterrupted campaign (here: serial, in this process).
    reference = montecarlo(load_scenario(FIG1A), runs=10, steps=150, seed=11, workers=1)
    for row, ref in zip(rows, reference.table):
        for key, value in ref.items():
            if key in ("wall_time_s", "seed_spawn_key"):
                continue
            assert row[key] == (repr(value) if isinstance(value, float) else str(value)), key
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 10 and summary["resumed_runs"] == len(before)
    assert_real_png(out / "montecarlo.png", min_size=(600, 300))

    # A different campaign into the same directory is refused.
    refused = uavplan("montecarlo", FIG1A, "--runs", 10, "--steps", 151, "--seed", 11, "--workers", 1, "--out", out)
    assert refused.returncode == 2 and "steps" in refused.stderr and "Traceback" not in refused.stderr


# ---- workers end with their parent (issue 13, defect 8)


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has ended; only its parent (gone) could reap it


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process tree from /proc")
@pytest.mark.parametrize("mode", ["myopic", "horizon"])
def test_montecarlo_workers_end_when_their_parent_is_killed(tmp_path, mode):
    command = [sys.executable, "-m", "planner", "montecarlo", str(FIG1A), "--runs", "8", "--steps", "3000", "--mode", mode,
               "--workers", "2", "--out", str(tmp_path / "mc"), "--quiet"]
    proc = subprocess.Popen(command, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        family: set[int] = set()
        while True:  # the two workers and the resource tracker, busy
            family |= set(_children(proc.pid))
            workers = [p for p in family if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text(errors="replace")] if family else []
            if len(workers) >= 2 and all(_alive(p) for p in workers):
                break
            assert proc.poll() is None and time.monotonic() < deadline, "the campaign did not start its workers"
            time.sleep(0.05)
        time.sleep(3.0 if mode == "myopic" else 6.0)  # inside their runs (horizon: inside IPOPT)
        family |= {g for p in family for g in _children(p)}
        os.kill(proc.pid, signal.SIGKILL)  # the parent alone
        proc.wait(timeout=30)
        deadline = time.monotonic() + 10
        while [p for p in family if _alive(p)] and time.monotonic() < deadline:
            time.sleep(0.1)
        survivors = [p for p in family if _alive(p)]
        assert not survivors, f"still running 10 s after their parent was killed: {survivors}"
    finally:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)  # the group this test started, if anything is left


def test_run_horizon_with_the_solver_options(tmp_path):
    """--solver, --circle-horizon, --terminal reach the planner; the result says which solver and terminal planned (figures not drawn: the metadata is what is checked)."""
    proc = uavplan("run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--steps", "4", "--horizon", "6",
                   "--solver", "ipopt", "--circle-horizon", "3", "--out", str(tmp_path / "ip"), "-q", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    from planner import SimulationResult

    result = SimulationResult.load(tmp_path / "ip")
    assert result.metadata["solver"] == "ipopt" and result.metadata["horizon"] == 6 and result.metadata["jit"] is False
    assert result.metadata["terminal"] == "fixed"
    proc = uavplan("run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--steps", "3", "--horizon", "4",
                   "--terminal", "time_left", "--out", str(tmp_path / "tl"), "-q", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert SimulationResult.load(tmp_path / "tl").metadata["terminal"] == "time_left"
    assert SimulationResult.load(tmp_path / "tl").metadata["proximal"] == 1e-3
    assert SimulationResult.load(tmp_path / "tl").metadata["cold_start"] == "ipopt"
    proc = uavplan("run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--steps", "3", "--horizon", "4",
                   "--cold-start", "fatrop", "--proximal", "0", "--out", str(tmp_path / "cf"), "-q", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    meta = SimulationResult.load(tmp_path / "cf").metadata
    assert meta["cold_start"] == "fatrop" and meta["proximal"] == 0.0 and meta["split_teams"] is True
    proc = uavplan("run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--steps", "3", "--horizon", "4", "--joint",
                   "--out", str(tmp_path / "jt"), "-q", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert SimulationResult.load(tmp_path / "jt").metadata["split_teams"] is False
    assert SimulationResult.load(tmp_path / "jt").metadata["terminal_allocation"] == "final"
    proc = uavplan("run", str(SCENARIOS / "fig2_dynamic.toml"), "--mode", "horizon", "--steps", "3", "--horizon", "4",
                   "--terminal-allocation", "current", "--out", str(tmp_path / "ta"), "-q", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert SimulationResult.load(tmp_path / "ta").metadata["terminal_allocation"] == "current"
    assert SimulationResult.load(tmp_path / "ta").metadata["criterion"] == "sum"
    proc = uavplan("run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--steps", "3", "--horizon", "4",
                   "--criterion", "steps", "--out", str(tmp_path / "cr"), "-q", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert SimulationResult.load(tmp_path / "cr").metadata["criterion"] == "steps"
    proc = uavplan("run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--steps", "3", "--horizon", "4",
                   "--solve-timeout", "30", "--out", str(tmp_path / "wd"), "-q", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert SimulationResult.load(tmp_path / "wd").metadata["solve_timeout"] == 30.0
    for extra in (["--cold-start", "fatrop"], ["--proximal", "0.1"]):
        bad = uavplan("run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--steps", "2", "--solver", "ipopt", *extra,
                      "--out", str(tmp_path / "badip"))
        assert bad.returncode == 2 and "apply to --solver fatrop" in bad.stderr
    bad = uavplan("run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--proximal", "-1", "--out", str(tmp_path / "badp"))
    assert bad.returncode == 2 and "--proximal" in bad.stderr
    bad = uavplan("run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--steps", "4", "--horizon", "6",
                  "--circle-horizon", "8", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "--circle-horizon (8) must not exceed --horizon (6)" in bad.stderr
    assert not (tmp_path / "bad" / "result.npz").exists()
    bad = uavplan("montecarlo", str(SCENARIOS / "fig1a_sc_sc.toml"), "--mode", "horizon", "--runs", "1", "--steps", "2", "--horizon", "6",
                  "--circle-horizon", "8", "--out", str(tmp_path / "badmc"))
    assert bad.returncode == 2 and "--circle-horizon (8) must not exceed --horizon (6)" in bad.stderr


def test_jit_flags_reach_the_planner_options():
    """No flag: jit="auto" (compiled where cached, else compiled in the background); --jit: compile first; --no-jit: never."""
    from planner.cli.common import _horizon_options
    from planner.cli.parser import build_parser

    parser = build_parser()
    for flags, want in (((), "auto"), (("--jit",), True), (("--no-jit",), False)):
        args = parser.parse_args(["run", str(FIG1A), "--mode", "horizon", *flags])
        got = _horizon_options(args)["jit"]
        assert got == want and type(got) is type(want)
    with contextlib.redirect_stderr(io.StringIO()), pytest.raises(SystemExit):
        parser.parse_args(["run", str(FIG1A), "--jit", "--no-jit"])


@pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="no C compiler")
def test_compile_fills_the_cache_and_says_what_it_did(tmp_path):
    """uavplan compile: the joint NLP of a 2-node planner compiled into $UAVPLAN_JIT_CACHE, then found there; without a
    compiler a usage error (exit code 2)."""
    env = {**ENV, "UAVPLAN_JIT_CACHE": str(tmp_path / "cache")}
    args = [sys.executable, "-m", "planner", "compile", str(FIG1A), "--horizon", "2", "--joint"]
    first = subprocess.run(args, capture_output=True, text=True, env=env, timeout=180)
    assert first.returncode == 0, first.stderr
    assert "every team, 2 nodes: compiling..." in first.stdout and "1 of 1 NLP(s) compiled into" in first.stdout
    assert len(list((tmp_path / "cache").glob("*.so"))) == 1
    again = subprocess.run(args, capture_output=True, text=True, env=env, timeout=180)
    assert again.returncode == 0 and "every team, 2 nodes: in the cache" in again.stdout
    bare = subprocess.run(args, capture_output=True, text=True, env={**env, "PATH": str(tmp_path), "CC": ""}, timeout=180)
    assert bare.returncode == 2 and "no C compiler" in bare.stderr
