"""Saving and loading results: exact round trips, no pickle, atomic writes."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import re
import struct
import subprocess
import sys
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

from planner import SimulationResult, load_scenario, simulate
from planner._atomic import atomic_open, atomic_path, atomic_write_text, remove_stale_temporaries
from planner.results import ResultFileError
from planner.results_io import (
    from_json_value,
    load_result,
    load_result_file,
    result_summary,
    save_result,
    save_result_file,
    to_json_value,
)

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "examples" / "scenarios" / "fig2_dynamic.toml"


@pytest.fixture(scope="module")
def result() -> SimulationResult:
    res = simulate(load_scenario(FIG2), steps=12, seed=5)
    # Make the string and metadata round trips non-trivial: statuses of several lengths
    # and metadata values JSON does not hold natively.
    status = np.array(["Solve_Succeeded", "", "Maximum_Iterations_Exceeded"] * 4)
    metadata = dict(res.metadata, extra_tuple=(1, 2.5, "x"), extra_inf=math.inf, extra_array=np.arange(3.0), nested={"a": [1, None]})
    return dataclasses.replace(res, solver_status=status, metadata=metadata)


def assert_same_result(a: SimulationResult, b: SimulationResult) -> None:
    for name in SimulationResult.array_fields():
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, name
        assert x.shape == y.shape, name
        assert np.array_equal(x, y), name
    assert set(a.metadata) == set(b.metadata)
    for key, value in a.metadata.items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, b.metadata[key]) and value.dtype == b.metadata[key].dtype
        else:
            assert b.metadata[key] == value and type(b.metadata[key]) is type(value), key
    assert a.scenario == b.scenario


def test_round_trip_is_exact(result, tmp_path):
    result.save(tmp_path)
    loaded = SimulationResult.load(tmp_path)
    assert_same_result(result, loaded)


def test_npz_holds_every_array_without_pickle(result, tmp_path):
    save_result(result, tmp_path)
    with np.load(tmp_path / "result.npz", allow_pickle=False) as data:
        assert set(data.files) == set(SimulationResult.array_fields())
        assert data["sensors"].dtype.kind == "U"
        assert data["solver_status"].dtype.kind == "U"
        assert data["positions"].shape == result.positions.shape


def test_json_document(result, tmp_path):
    save_result(result, tmp_path)
    doc = json.loads((tmp_path / "result.json").read_text())  # strict JSON: no NaN/Infinity
    assert doc["format"] == "uavplan-result"
    assert set(doc["versions"]) == {"uavplan", "casadi", "numpy", "python"}
    assert doc["seed"] == 5
    summary = doc["summary"]
    assert len(summary["final_rmse_m"]) == 2
    assert summary["final_rmse_m"][0] == pytest.approx(float(result.rmse[-1, 0]))
    assert summary["final_area_1sigma_m2"][1] == pytest.approx(float(result.area_1sigma[-1, 1]))
    assert len(summary["min_distance_to_threats_m"]) == len(result.scenario.threats)
    pos = result.positions
    pair = min(np.hypot(*(pos[:, a] - pos[:, b]).T).min() for a in range(6) for b in range(a))
    assert summary["min_distance_between_uavs_m"] == pytest.approx(pair)
    assert summary["median_planning_time_s"] == pytest.approx(float(np.median(result.planning_time)))
    assert doc["scenario"]["teams"][0]["sensors"] == "dynamic"
    assert "Infinity" not in (tmp_path / "result.json").read_text()


def test_object_string_arrays_are_stored_as_unicode(result, tmp_path):
    res = dataclasses.replace(result, solver_status=result.solver_status.astype(object))
    save_result(res, tmp_path)
    loaded = load_result(tmp_path)
    assert loaded.solver_status.dtype.kind == "U"
    assert loaded.solver_status.tolist() == result.solver_status.tolist()


def test_zero_steps_round_trip(tmp_path):
    res = simulate(load_scenario(FIG2), steps=0)
    res.save(tmp_path)
    assert_same_result(res, SimulationResult.load(tmp_path))


def test_single_file_round_trip(result, tmp_path):
    path = save_result_file(result, tmp_path / "run.npz", extra={"campaign_id": "abc", "k": (1, 2)})
    loaded, extra = load_result_file(path, scenario=result.scenario)
    assert_same_result(result, loaded)
    assert extra == {"campaign_id": "abc", "k": (1, 2)}
    np.load(path, allow_pickle=False).close()


@pytest.mark.parametrize(
    "field, index, value",
    [
        ("positions", (3, 1, 0), math.inf),
        ("positions", (0, 0, 1), math.nan),
        ("headings", (2, 4), -math.inf),
        ("estimates", (5, 1, 0), math.nan),
        ("squared_error", (-1, 0), math.inf),
        ("planning_time", (1,), math.nan),
        ("area_1sigma", (4, 1), math.nan),  # inf is "no information yet"; NaN is never a result
        ("crlb_trace", (4, 0), -math.inf),
    ],
)
def test_a_result_with_non_finite_values_is_not_saved(result, tmp_path, field, index, value):
    arr = np.array(getattr(result, field), dtype=float)
    arr[index] = value
    bad = dataclasses.replace(result, **{field: arr})
    shown = tuple(i % n for i, n in zip(index, arr.shape))
    for save in (lambda: bad.save(tmp_path / "dir"), lambda: save_result_file(bad, tmp_path / "one.npz")):
        with pytest.raises(ValueError, match=rf"{field} .*{value}.* at index {re.escape(str(shown))}") as info:
            save()
        assert "not saved" in str(info.value)
    assert not any(tmp_path.rglob("*.npz")) and not any(tmp_path.rglob("*.json"))


def test_infinite_information_areas_are_saved(result, tmp_path):
    area = np.array(result.area_1sigma)
    area[0] = math.inf  # singular information before the first useful step
    ok = dataclasses.replace(result, area_1sigma=area, instant_crlb_trace=np.full_like(result.instant_crlb_trace, math.inf))
    ok.save(tmp_path)
    assert_same_result(ok, SimulationResult.load(tmp_path))


def test_json_values_round_trip():
    value = {"a": (1, (2.0, -math.inf)), "b": [math.nan, None, True], "c": np.array([[1, 2]], dtype=np.int32), "d": np.float64(0.1)}
    back = from_json_value(json.loads(json.dumps(to_json_value(value), allow_nan=False)))
    assert back["a"] == (1, (2.0, -math.inf))
    assert math.isnan(back["b"][0]) and back["b"][1:] == [None, True]
    assert back["c"].dtype == np.int32 and back["c"].tolist() == [[1, 2]]
    assert back["d"] == 0.1
    with pytest.raises(TypeError, match="metadata"):
        to_json_value({"f": object()})


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="result.json"):
        load_result(tmp_path)
    (tmp_path / "result.json").write_text('{"format": "something else"}')
    (tmp_path / "result.npz").write_bytes(b"")
    with pytest.raises(ValueError, match="not a uavplan result"):
        load_result(tmp_path)


def _content_changed(data: bytes, name: str) -> bool:
    """The archive ``data`` fails its checks on member ``name`` (bad deflate stream or CRC)."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            archive.read(name)
    except (zipfile.BadZipFile, zlib.error, EOFError, ValueError):
        return True
    return False


def _damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "empty":
        path.write_bytes(b"")
    elif how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "short tail":
        path.write_bytes(data[:-30])
    elif how == "bit flip":  # in the compressed data of the largest array (a flipped header date is harmless)
        with zipfile.ZipFile(path) as archive:
            member = max(archive.infolist(), key=lambda info: info.compress_size)
        start = member.header_offset
        name_length, extra_length = struct.unpack("<HH", data[start + 26 : start + 30])
        begin = start + 30 + name_length + extra_length
        # A flip that leaves the inflated bytes as they were (an unused bit of a Huffman table;
        # about 1 in 60 runs here) damages nothing: take the first one from the middle on that does.
        for offset in range(begin + member.compress_size // 2, begin + member.compress_size):
            flipped = bytearray(data)
            flipped[offset] ^= 0x10
            if _content_changed(bytes(flipped), member.filename):
                break
        path.write_bytes(bytes(flipped))
    elif how == "random bytes":
        path.write_bytes(np.random.default_rng(1).bytes(len(data)))
    elif how == "text":
        path.write_text("positions = [[0, 0]]\n")
    elif how == "pickle":
        np.savez(path, positions=np.array([object()], dtype=object))
    else:
        raise AssertionError(how)


DAMAGES = ["empty", "truncated", "short tail", "bit flip", "random bytes", "text", "pickle"]


@pytest.mark.parametrize("how", DAMAGES)
def test_a_damaged_result_npz_is_named_with_the_reason(result, tmp_path, how):
    result.save(tmp_path)
    path = tmp_path / "result.npz"
    _damage(path, how)
    with pytest.raises(ValueError) as info:
        load_result(tmp_path)
    message = str(info.value)
    assert isinstance(info.value, ResultFileError) and info.value.file == str(path)
    assert message.startswith(f"{path}: ") and "\n" not in message and len(message) < 300, message
    assert "allow_pickle" not in message
    if how == "pickle":
        assert "pickled" in message


@pytest.mark.parametrize("how", DAMAGES[:5])
def test_a_damaged_single_file_result_is_named_with_the_reason(result, tmp_path, how):
    path = save_result_file(result, tmp_path / "run_00003.npz")
    _damage(path, how)
    with pytest.raises(ValueError, match=re.escape(str(path))):
        load_result_file(path, scenario=result.scenario)


@pytest.mark.parametrize(
    "content",
    [b"", b'{"format": "uavplan-result", "format_v', b'\xff\xfe{"format"}', b"[" * 100_000 + b"]" * 100_000,
     b'{"format": "uavplan-result", "format_version": 1, "metadata": 7}'],
    ids=["empty", "truncated", "not UTF-8", "nested 100 000 deep", "metadata not a table"],
)
def test_a_damaged_result_json_is_named_with_the_reason(result, tmp_path, content):
    result.save(tmp_path)
    (tmp_path / "result.json").write_bytes(content)
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "result.json")) + ": ") as info:
        load_result(tmp_path)
    assert "\n" not in str(info.value) and len(str(info.value)) < 300


def _one_team(fig2_result) -> SimulationResult:
    scenario = fig2_result.scenario
    return simulate(scenario.replace(teams=scenario.teams[:1]), steps=12, seed=5)


def test_arrays_that_do_not_match_the_saved_scenario_are_refused(result, tmp_path):
    small = _one_team(result)  # 3 UAVs, 1 team
    small.save(tmp_path / "small")
    result.save(tmp_path / "big")  # 6 UAVs, 2 teams
    os.replace(tmp_path / "small" / "result.npz", tmp_path / "big" / "result.npz")
    with pytest.raises(ValueError, match=r"result\.npz.*3 UAVs.*scenario.*6 UAVs|result\.npz.*result\.json") as info:
        load_result(tmp_path / "big")
    assert str(tmp_path / "big") in str(info.value)


@pytest.mark.parametrize(
    "field, change, match",
    [
        ("positions", lambda a: a[:, :3], r"holds 3 UAVs \(positions has shape \(13, 3, 2\)\).*scenario.*has 6 UAVs"),
        ("sensors", lambda a: a[:-1], r"sensors has shape \(12, 6\).*expected \(13, 6\).*12 steps"),
        ("estimates", lambda a: a[:, :1], r"holds 1 team \(estimates has shape \(13, 1, 2\)\).*scenario.*has 2 teams"),
        ("planning_time", lambda a: a[:5], r"planning_time has shape \(5,\).*expected \(12,\)"),
        ("team_of_uav", lambda a: a[::-1].copy(), r"team_of_uav .*does not match the scenario"),
        ("emitters", lambda a: a + 1.0, r"emitters .*do not match the scenario"),
        ("active", lambda a: a.astype(float), r"active has dtype float64.*expected bool"),
    ],
)
def test_every_array_is_checked_against_the_scenario(result, tmp_path, field, change, match):
    changed = change(np.asarray(getattr(result, field)))
    # The changed array saved with the document of the good result, as if from another run
    # (the document describes the changed array, so only the scenario can tell).
    result.save(tmp_path)
    with np.load(tmp_path / "result.npz", allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    arrays[field] = changed
    np.savez_compressed(tmp_path / "result.npz", **arrays)
    document = json.loads((tmp_path / "result.json").read_text())
    document["arrays"][field] = {"dtype": changed.dtype.str, "shape": list(changed.shape)}
    (tmp_path / "result.json").write_text(json.dumps(document))
    with pytest.raises(ValueError, match=match) as info:
        load_result(tmp_path)
    assert str(tmp_path / "result.npz") in str(info.value)
    # The single-file form is checked against the scenario it is read with.
    path = save_result_file(result, tmp_path / "run.npz")
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    arrays[field] = changed
    np.savez_compressed(path, **arrays)
    with pytest.raises(ValueError, match=match):
        load_result_file(path, scenario=result.scenario)


def test_metadata_steps_must_match_the_arrays(result, tmp_path):
    result.save(tmp_path)
    document = json.loads((tmp_path / "result.json").read_text())
    document["metadata"]["steps"] = 40
    (tmp_path / "result.json").write_text(json.dumps(document))
    with pytest.raises(ValueError, match=r"steps.*40.*12"):
        load_result(tmp_path)


def test_summary_without_threats_or_pairs(result):
    summary = result_summary(result)
    assert summary["steps"] == 12
    assert summary["closest_uav_pair"] is not None and len(summary["closest_uav_pair"]) == 2


# ---- atomic writes


def test_atomic_write_replaces_whole(tmp_path):
    path = tmp_path / "a.txt"
    atomic_write_text(path, "old\n")
    with pytest.raises(RuntimeError):
        with atomic_open(path, "w") as fh:
            fh.write("half of the new")
            raise RuntimeError("writer died")
    assert path.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]  # temporary removed
    atomic_write_text(path, "new\n")
    assert path.read_text() == "new\n"


def test_atomic_path_keeps_the_suffix_and_cleans_up(tmp_path):
    target = tmp_path / "figure.png"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".png" and tmp.name.startswith(".")
        tmp.write_bytes(b"png")
    assert target.read_bytes() == b"png"
    stale = tmp_path / ".run_00001.npz.deadbeef.tmp.npz"
    stale.write_bytes(b"x")
    assert remove_stale_temporaries(tmp_path) == [stale]
    assert sorted(os.listdir(tmp_path)) == ["figure.png"]


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    return int(proc.stdout)


def test_temporaries_name_their_writer_and_a_later_run_removes_only_stale_ones(tmp_path):
    with atomic_path(tmp_path / "trajectories.png") as tmp:
        assert re.fullmatch(rf"\.trajectories\.png\.{os.getpid()}-[0-9a-f]{{8}}\.tmp\.png", tmp.name), tmp.name
        tmp.write_bytes(b"png")
    dead, alive = _dead_pid(), os.getppid()
    stale = [
        f".trajectories.png.{dead}-0a1b2c3d.tmp.png",  # a writer that was killed
        ".result.npz.1a2b3c4d.tmp.npz",  # an older version's name (no writer recorded)
        "..trajectories.png.1a2b3c4d.tmp.png.5e6f7a8b.tmp.png",  # an older version's nested name (issue 13)
        f".trajectories.gif.{dead}-00000000.tmp.gif",
    ]
    kept = [
        f".metrics.png.{alive}-0a1b2c3d.tmp.png",  # being written by a live process right now
        f".metrics.png.{os.getpid()}-0a1b2c3d.tmp.png",  # by this one
        ".hidden.tmp.txt", ".notes.tmp", "plain.tmp.png", ".config",  # not uavplan's
    ]
    for name in stale + kept:
        (tmp_path / name).write_bytes(b"x")
    assert sorted(p.name for p in remove_stale_temporaries(tmp_path)) == sorted(stale)
    assert sorted(os.listdir(tmp_path)) == sorted(kept + ["trajectories.png"])
    # Saving a result into the directory does the same.
    for name in stale:
        (tmp_path / name).write_bytes(b"x")
    simulate(load_scenario(FIG2), steps=1).save(tmp_path)
    assert sorted(os.listdir(tmp_path)) == sorted(kept + ["trajectories.png", "result.npz", "result.json"])


def test_an_old_live_writer_is_not_trusted_forever(tmp_path):
    name = tmp_path / f".result.npz.{os.getppid()}-0a1b2c3d.tmp.npz"  # a live pid, maybe recycled
    name.write_bytes(b"x")
    day = 24 * 3600
    os.utime(name, (time.time() - 2 * day, time.time() - 2 * day))
    assert remove_stale_temporaries(tmp_path) == [name]
