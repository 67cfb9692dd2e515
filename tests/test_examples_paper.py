"""The paper examples (examples/paper_fig1.py, paper_fig2.py) run end to end at small size."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def assert_images(paths):
    for path in paths:
        path = Path(path)
        assert path.read_bytes()[:8] == PNG_SIGNATURE, path
        with Image.open(path) as im:
            assert im.width > 400 and im.height > 300, (path, im.size)


def test_paper_fig1_runs_end_to_end(tmp_path, capsys):
    example = load_example("paper_fig1")
    out = example.main(show=False, steps=40, out_dir=tmp_path)
    names = ["fig1a.png", "fig1b.png", "fig1c.png", "fig1d.png", "fig1e.png"]
    assert [Path(p).name for p in out["files"]] == names
    assert sorted(p.name for p in tmp_path.iterdir()) == names  # and nothing else (no temporaries)
    assert_images(out["files"])
    assert set(out["separations"]) == {"fig1a_sc_sc", "fig1d_tdoa_aoa", "fig1e_mixed"}
    for teams in out["separations"].values():
        assert len(teams) == 2
        for gaps in teams.values():
            assert gaps.shape == (3,) and np.all(np.diff(gaps) >= 0) and gaps.sum() == pytest.approx(360.0)
    assert out["closest_approach"]["distance"] > 0
    printed = capsys.readouterr().out
    assert "angular gaps" in printed and "closest approach" in printed


def test_paper_fig2_runs_end_to_end(tmp_path, capsys):
    example = load_example("paper_fig2")
    out = example.main(show=False, steps=40, out_dir=tmp_path / "fig2", runs=2, workers=1)
    assert [Path(p).name for p in out["files"]] == ["fig2.png", "fig2_paths.png"]
    assert_images(out["files"])
    result = out["result"]
    assert result.steps == 40 and len(out["runs"]) == 2
    for team, changes in out["changes"].items():
        assert changes[0][0] == 0 and all(len(kinds) == 3 for _, kinds in changes)
    assert out["curves"]["mse"].shape == (41, 2)
    np.testing.assert_allclose(out["curves"]["mse"], np.mean([r.squared_error for r in out["runs"]], axis=0))
    assert "team 1" in capsys.readouterr().out


def test_paper_fig2_one_step_bound_jumps_where_the_cumulative_does_not(tmp_path):
    """Team 1 changes from SC, SC, AOA to TDOA x3 at k = 484: the one-step CRLB trace jumps
    several-fold there, the cumulative one (which the estimator of all measurements follows)
    moves by a few per cent."""
    example = load_example("paper_fig2")
    out = example.main(show=False, steps=520, out_dir=tmp_path, runs=2, workers=1)
    (row,) = [r for r in out["ratios"] if r["team"] == 0]
    assert row["before"] == ("SC", "SC", "AOA") and row["after"] == ("TDOA",) * 3
    assert row["instant_jump"] > 2.0 and row["instant_ratio"] > 2.0
    assert 0.85 < row["crlb_ratio"] < 1.0 and 0.97 < row["crlb_jump"] < 1.0
    assert 0.85 < row["area_ratio"] < 1.0
    assert row["mse_ratio_lo"] <= row["mse_ratio"] <= row["mse_ratio_hi"]


def test_paper_fig2_command_line(tmp_path):
    # PYTHONPATH makes the run independent of how uavplan is installed (editable or not).
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / "paper_fig2.py"), "--steps", "5", "--runs", "2", "--workers", "1", "--out", str(tmp_path), "--no-show"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "fig2.png").is_file() and (tmp_path / "fig2_paths.png").is_file()


def test_paper_threats_runs_end_to_end(tmp_path, capsys):
    example = load_example("paper_threats")
    out = example.main(show=False, steps=30, out_dir=tmp_path, seeds=(0, 1))
    assert [Path(p).name for p in out["files"]] == ["threats.png"]
    assert_images(out["files"])
    assert len(out["rows"]) == 4 * 3  # four scenarios, three threats each
    for row in out["rows"]:
        assert row["kappa"] in (500.0, 2000.0) and 0 < row["ratio_min"] <= row["ratio_max"]
        assert row["ratio_min"] <= row["distance"] / row["kappa"] <= row["ratio_max"]  # of seed 0
    printed = capsys.readouterr().out
    assert out["table"] in printed and out["table"].count("\n") == 2 + 4 * 3 - 1


def test_paper_geometry_runs_end_to_end(tmp_path, capsys):
    example = load_example("paper_geometry")
    out = example.main(
        show=False, out_dir=tmp_path, lengths=(40, 60), restart_at=50, restart_steps=40, window=20, workers=1, names=("fig1e_mixed",)
    )
    assert [Path(p).name for p in out["files"]] == ["geometry.json", "swing.png"]
    assert_images(out["files"][1:])
    table = out["table"]["fig1e_mixed"]
    assert set(table["continuous"]) == {40, 60} and set(table["variants"]) == set(example.VARIANTS)
    for rows in [*table["continuous"].values(), *table["variants"].values()]:
        assert [r["team"] for r in rows] == [1, 2]
        for r in rows:
            assert sum(r["mean"]) == pytest.approx(360.0) and r["mean_dev"] >= 0 and r["swing"] >= 0
    # the restarted runs start where the first one stood, with what each variant changes
    base = example.simulate(example.load_scenario(example.SCENARIOS / "fig1e_mixed.toml"), steps=5, seed=0)
    s = example.restarted(base, -1, beta=0.0, turn_rate_deg=60.0)
    np.testing.assert_array_equal(s.uav_positions, base.positions[-1])
    np.testing.assert_array_equal(s.uav_headings, base.headings[-1])
    np.testing.assert_array_equal(s.initial_guesses, base.estimates[-1])
    assert [t.beta for t in s.teams] == [0.0, 0.0] and s.turn_rate_deg == 60.0
    assert "gaps of the mean bearings" in capsys.readouterr().out


def test_compare_modes_prints_the_gains(tmp_path, capsys):
    # examples/compare_modes.py: both modes on a look-ahead scenario (by default all three), the
    # times to 1e-3 and 1e-4 m^2 with the horizon's gain, the figures of merit and a figure.
    example = load_example("compare_modes")
    import inspect

    defaults = {k: v.default for k, v in inspect.signature(example.main).parameters.items()}
    assert defaults["names"] == example.LOOKAHEAD and set(example.LOOKAHEAD) <= set(example.NAMES) and defaults["guide"] is False
    out = example.main(show=False, steps=6, out_dir=tmp_path, horizon=4, names=("lookahead_pocket",))
    gains = out["lookahead_pocket"]["gains"]
    assert sorted(g.target_area_m2 for g in gains) == [1e-4, 1e-3]  # one team, two levels
    printed = capsys.readouterr().out
    assert "horizon sooner by" in printed and "final RMSE" in printed and "A_1sigma <= 0.0001 m^2: reached by either mode" in printed
    assert_images([tmp_path / "compare_lookahead_pocket.png"])
    assert (tmp_path / "lookahead_pocket" / "horizon" / "result.json").exists()
