"""Smoke test of the benchmark suite: it runs and writes well-formed JSON (no timing assertions)."""

import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_benchmarks_quick_sections_1_2_write_results(tmp_path):
    out = tmp_path / "results.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--quick", "--only", "1", "2", "--out", str(out)],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "section" in proc.stdout and "met" in proc.stdout  # the table was printed
    doc = json.loads(out.read_text(encoding="utf-8"))
    assert not list(tmp_path.glob(".results.json.*"))  # no temporary file left behind

    assert doc["format"] == "uavplan-benchmarks"
    assert doc["quick"] is True
    assert doc["sections_run"] == ["1", "2"]
    machine = doc["machine"]
    for key in ("platform", "cpu_model", "cores", "python", "numpy", "casadi", "date"):
        assert machine.get(key), key
    assert isinstance(machine["cores"], int) and machine["cores"] >= 1

    assert sorted(doc["sections"]) == ["1", "2"]
    for key, section in doc["sections"].items():
        assert section["error"] is None, section["error"]
        assert section["quick"] is True
        assert isinstance(section["name"], str) and section["name"]
        assert isinstance(section["details"], dict)
        assert isinstance(section["profiles"], dict)
        assert section["rows"], key
        for row in section["rows"]:
            assert row["section"] == key
            assert {"quantity", "measured", "unit", "display", "target", "met", "note"} <= set(row)
            assert row["met"] in (True, False, None)
            if row["met"] is not None:
                assert row["target_value"] is not None and row["op"] in ("<=", ">=")
            if row["measured"] is not None:
                assert math.isfinite(row["measured"])
    assert doc["table"] == [r for key in ("1", "2") for r in doc["sections"][key]["rows"]]
    assert isinstance(doc["missed_targets"], list)

    # The rows the issue asks for are there (values are not judged here).
    quantities = [r["quantity"] for r in doc["sections"]["1"]["rows"]]
    assert any("plan() public, median" in q for q in quantities)
    assert any("_plan() validated args, median" in q for q in quantities)
    assert any("(a) finite-difference planner" in q for q in quantities)
    assert any("(b) numpy FD step" in q for q in quantities)
    assert any("sanity" in q for q in quantities)
    details = doc["sections"]["1"]["details"]
    assert details["states"][0] == "start" and len(details["states"]) >= 2
    teams = [r["teams"] for r in doc["sections"]["2"]["details"]["results"]]
    assert teams[:3] == [1, 5, 20]


def test_bench_horizon_short_run_builds_beforehand_and_writes_results(tmp_path):
    # The horizon benchmark builds every NLP before it times a call (its prebuild reaches into
    # the planner's constraint sets and lifted rescue NLP); a short run catches a rename there.
    out = tmp_path / "horizon.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_horizon.py"), "--configs", "myopic", "fatrop",
         "--steps", "12", "--rounds", "1", "--out", str(out)],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    doc = json.loads(out.read_text(encoding="utf-8"))
    assert doc["format"] == "uavplan-bench-horizon"
    fig1a = doc["scenarios"]["fig1a"]
    labels = [s["label"] for s in fig1a["builds"]["fatrop"]["structures"]]
    assert labels[0] == "full" and "team 1 full" in labels and "team 2 full" in labels
    for structure in fig1a["builds"]["fatrop"]["structures"]:
        assert structure["build_s"] > 0 and structure["rescue_build_s"] > 0  # IPOPT's rescue NLP built too
        assert structure["jit_used"] is False
    runs = {r["config"]: r for r in fig1a["runs"]}
    assert sorted(runs) == ["fatrop", "myopic"]
    horizon = runs["fatrop"]
    assert horizon["steps"] == 12 and horizon["calls"] == 12 and horizon["warm_calls"] == 11
    assert horizon["iterations_total"] > 0 and horizon["fallbacks"] == 0
    assert sorted(horizon["phases"]) == ["approach", "circle", "mixed"]
    # the run timed solves, not builds: every structure was built before the first call
    assert all(s["problem_s"] < 0.05 for s in horizon["build"]["structures"])
