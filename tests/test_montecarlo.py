"""Monte Carlo campaigns: seeds, identical results on every backend, resume, Dask."""

from __future__ import annotations

import json
import math
import pickle
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import planner.montecarlo  # noqa: F401  (binds the module; the attribute planner.montecarlo is the function)
from planner import load_scenario
from planner.montecarlo import CampaignMismatchError, MonteCarloSummary, montecarlo, run_seed

mc_module = sys.modules["planner.montecarlo"]

ROOT = Path(__file__).resolve().parents[1]
FIG1A = ROOT / "examples" / "scenarios" / "fig1a_sc_sc.toml"
RUNS, STEPS = 4, 25


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(FIG1A)


@pytest.fixture(scope="module")
def serial(scenario) -> MonteCarloSummary:
    return montecarlo(scenario, runs=RUNS, steps=STEPS, seed=3, workers=1)


def numbers(summary: MonteCarloSummary) -> list[dict]:
    """Every per-run number except the wall time."""
    return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in summary.table]


def assert_same_numbers(a: MonteCarloSummary, b: MonteCarloSummary) -> None:
    # NaN (a team that never reached the target) compares unequal to itself: compare as text.
    assert repr(numbers(a)) == repr(numbers(b))
    np.testing.assert_array_equal(a.run_rmse, b.run_rmse)
    np.testing.assert_array_equal(a.run_area_1sigma, b.run_area_1sigma)
    for stats in ("rmse", "area_1sigma"):
        for name in ("mean", "median", "p5", "p95"):
            np.testing.assert_array_equal(getattr(getattr(a, stats), name), getattr(getattr(b, stats), name))


def test_run_seed_is_the_spawned_child():
    for seed in (0, 12345):
        children = np.random.SeedSequence(seed).spawn(6)
        for i, child in enumerate(children):
            assert np.array_equal(child.generate_state(8), run_seed(seed, (), i).generate_state(8))
    # run i's seed does not depend on the number of runs
    assert np.array_equal(np.random.SeedSequence(1).spawn(3)[2].generate_state(4), np.random.SeedSequence(1).spawn(50)[2].generate_state(4))


def test_summary_content(serial, scenario):
    assert serial.n_runs == RUNS and serial.n_teams == 2
    assert [row["run"] for row in serial.table] == list(range(RUNS))
    assert [row["seed_spawn_key"] for row in serial.table] == [[i] for i in range(RUNS)]
    assert serial.time.shape == (STEPS + 1,) and serial.time[-1] == STEPS * scenario.dt
    assert serial.rmse.median.shape == (STEPS + 1, 2)
    errors = np.stack([r.rmse for r in serial.runs])
    np.testing.assert_allclose(serial.rmse.median, np.median(errors, axis=0), rtol=1e-14)
    np.testing.assert_allclose(serial.rmse.p95, np.percentile(errors, 95, axis=0), rtol=1e-12)
    np.testing.assert_allclose(serial.rmse_ensemble, np.sqrt(np.mean(errors**2, axis=0)), rtol=1e-12)
    for i, row in enumerate(serial.table):
        assert row["team2_final_rmse_m"] == float(serial.runs[i].rmse[-1, 1])
        assert row["team1_final_area_1sigma_m2"] == float(serial.runs[i].area_1sigma[-1, 0])
        below = np.flatnonzero(serial.runs[i].area_1sigma[:, 0] <= serial.target_area)
        expected = below[0] * scenario.dt if below.size else math.nan
        assert row["team1_time_to_target_s"] == expected or (math.isnan(expected) and math.isnan(row["team1_time_to_target_s"]))
    # different runs are different draws
    assert len({row["team1_final_rmse_m"] for row in serial.table}) == RUNS
    doc = json.loads(json.dumps(serial.to_dict(), allow_nan=False))
    assert doc["runs"] == RUNS and len(doc["series"]["rmse_m"]["median"]) == STEPS + 1


def test_quantile_keeps_infinities():
    data = np.array([[np.inf, 1.0], [np.inf, 3.0]])[:, :, None]
    from planner.studies.campaign_summary import _series_stats

    stats = _series_stats(data)
    assert stats.median[0, 0] == np.inf and stats.p95[0, 0] == np.inf and stats.median[1, 0] == 2.0


def test_process_pool_and_any_executor_give_identical_numbers(serial, scenario):
    pooled = montecarlo(scenario, runs=RUNS, steps=STEPS, seed=3, workers=2)
    assert pooled.backend.startswith("ProcessPoolExecutor")
    assert_same_numbers(serial, pooled)
    with ThreadPoolExecutor(max_workers=2) as pool:  # any concurrent.futures executor
        threaded = montecarlo(scenario, runs=RUNS, steps=STEPS, seed=3, executor=pool)
    assert_same_numbers(serial, threaded)


def test_tasks_ship_plain_data_and_planners_are_built_once(scenario):
    mc_module._PLANNERS.clear()
    text = mc_module.dump_scenario_toml(scenario)
    tasks = [mc_module._Task(text, i, 3, (), "myopic", 5, 20, "exact") for i in range(3)]
    assert len(pickle.dumps(tasks[0])) < 8000 and b"casadi" not in pickle.dumps(tasks[0])
    results = [mc_module._run_task(t) for t in tasks]
    assert len(mc_module._PLANNERS) == 1  # one planner for the three runs of this process
    assert all(r.scenario is None for r in results)  # the reply does not carry the scenario back
    assert [r.metadata["run"] for r in results] == [0, 1, 2]


def test_out_dir_writes_resumes_and_refuses_another_campaign(serial, scenario, tmp_path):
    from PIL import Image

    out = tmp_path / "mc"
    first = montecarlo(scenario, runs=2, steps=STEPS, seed=3, workers=1, out_dir=out)
    assert first.resumed == 0
    files = sorted(p.name for p in (out / "runs").iterdir())
    assert files == ["run_00000.npz", "run_00001.npz"]
    stamp = (out / "runs" / "run_00000.npz").stat().st_mtime_ns
    # Extending the same campaign reuses the finished runs and gives the same numbers.
    full = montecarlo(scenario, runs=RUNS, steps=STEPS, seed=3, workers=1, out_dir=out)
    assert full.resumed == 2
    assert (out / "runs" / "run_00000.npz").stat().st_mtime_ns == stamp
    assert_same_numbers(serial, full)
    rows = (out / "runs.csv").read_text().splitlines()
    assert rows[0].startswith("run,seed_entropy,seed_spawn_key,team1_final_rmse_m")
    assert [int(r.split(",")[0]) for r in rows[1:]] == list(range(RUNS))
    assert float(rows[1].split(",")[3]) == serial.table[0]["team1_final_rmse_m"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == RUNS and summary["resumed_runs"] == 2
    assert len(summary["series"]["area_1sigma_m2"]["p95"]) == STEPS + 1
    campaign = json.loads((out / "campaign.json").read_text())
    assert campaign["identity"]["steps"] == STEPS and campaign["identity"]["mode"] == "myopic"
    with Image.open(out / "montecarlo.png") as image:
        assert image.format == "PNG" and image.size[0] >= 600 and image.size[1] >= 300
    with pytest.raises(CampaignMismatchError, match="steps"):
        montecarlo(scenario, runs=RUNS, steps=STEPS + 1, seed=3, workers=1, out_dir=out)
    with pytest.raises(CampaignMismatchError, match="seed"):
        montecarlo(scenario, runs=RUNS, steps=STEPS, seed=4, workers=1, out_dir=out)
    other = scenario.replace(speed=25.0)
    with pytest.raises(CampaignMismatchError, match="scenario"):
        montecarlo(other, runs=RUNS, steps=STEPS, seed=3, workers=1, out_dir=out)


def test_argument_checks(scenario):
    for kwargs, match in (
        (dict(runs=0), "runs"),
        (dict(steps=-1), "steps"),
        (dict(mode="greedy"), "mode"),
        (dict(workers=0), "workers"),
        (dict(target_area=-1.0), "target_area"),
        (dict(seed=-3), "seed"),
    ):
        with pytest.raises((ValueError, TypeError), match=match):
            montecarlo(scenario, **kwargs)


# ---- Monte Carlo against the bound: MSE / tr CRLB with its confidence band


def _synthetic_campaign(rng, runs: int, steps: int, scale: float):
    """Errors drawn as N(0, scale * C_i) for anisotropic CRLBs C_i that differ between runs."""
    lam = np.stack([rng.uniform(0.5, 4.0, (runs, steps)), rng.uniform(0.01, 0.5, (runs, steps))], axis=-1)  # eigenvalues
    angle = rng.uniform(0, np.pi, (runs, steps))
    u = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    v = np.stack([-np.sin(angle), np.cos(angle)], axis=-1)
    z = rng.standard_normal((runs, steps, 2))
    e = np.sqrt(scale) * (np.sqrt(lam[..., :1]) * z[..., :1] * u + np.sqrt(lam[..., 1:]) * z[..., 1:] * v)
    squared = np.sum(e**2, axis=-1)[..., None]
    trace = lam.sum(axis=-1)[..., None]
    area = (np.pi * np.sqrt(lam.prod(axis=-1)))[..., None]  # pi sqrt(det CRLB)
    return squared, trace, area


@pytest.mark.parametrize("runs", [5, 40])
@pytest.mark.parametrize("scale", [1.0, 2.5])
def test_the_bound_ratio_band_covers_the_true_ratio_95_percent_of_the_time(runs, scale):
    from planner.studies.campaign_summary import bound_ratio

    rng = np.random.default_rng(runs)
    squared, trace, area = _synthetic_campaign(rng, runs, 4000, scale)  # 4000 independent campaigns side by side
    band = bound_ratio(squared, trace, area, confidence=0.95)
    covered = (band.low <= scale) & (scale <= band.high)
    assert 0.935 <= covered.mean() <= 0.965, covered.mean()
    assert abs(np.mean(band.ratio) / scale - 1) < 0.02  # the ratio of means estimates the scale
    assert np.all(band.dof > 0) and np.all(band.dof <= 2 * runs + 1e-9)
    # nu = 2R for circular ellipses (equal eigenvalues): the classic chi-square interval on 2R dof
    circle = bound_ratio(squared[:, :3], np.full((runs, 3, 1), 2.0), np.full((runs, 3, 1), np.pi), confidence=0.95)
    np.testing.assert_allclose(circle.dof, 2 * runs)


def test_the_bound_ratio_is_undefined_where_a_run_has_no_information():
    from planner.studies.campaign_summary import bound_ratio

    squared = np.ones((3, 2, 1))
    trace = np.array([[1.0, np.inf], [1.0, 1.0], [1.0, 1.0]])[..., None]
    area = np.full((3, 2, 1), 1.0)
    band = bound_ratio(squared, trace, area)
    assert np.isfinite(band.ratio[0, 0]) and np.isnan(band.ratio[1, 0]) and np.isnan(band.low[1, 0])


def test_an_efficient_campaign_has_mse_near_the_crlb_and_its_band_covers_1(tmp_path):
    """High SNR AOA team: the MLE reaches the bound, so MSE / mean tr CRLB ~ 1 over 100 runs."""
    from helpers import close_scenario

    summary = montecarlo(close_scenario(("AOA", "AOA", "AOA")), runs=100, steps=40, seed=1, workers=1, out_dir=tmp_path)
    band = summary.mse_over_crlb
    mse = np.mean(summary.run_rmse**2, axis=0)
    np.testing.assert_allclose(summary.crlb_trace.mean, np.mean(summary.run_crlb_trace, axis=0), rtol=1e-12)
    np.testing.assert_allclose(band.ratio, mse / summary.crlb_trace.mean, rtol=1e-10)
    later = slice(5, None)
    assert np.all((0.7 < band.ratio[later]) & (band.ratio[later] < 1.4)), band.ratio[later, 0]
    assert band.low[-1, 0] <= 1.0 <= band.high[-1, 0], (band.low[-1], band.high[-1])
    assert np.mean((band.low[later] <= 1.0) & (1.0 <= band.high[later])) > 0.8
    # summary.json, runs.csv and the figure carry it
    doc = json.loads((tmp_path / "summary.json").read_text())
    final = doc["final"]["team1"]
    assert final["mse_over_crlb"]["ratio"] == pytest.approx(band.ratio[-1, 0])
    assert final["mse_over_crlb"]["low"] <= 1.0 <= final["mse_over_crlb"]["high"] and final["mse_over_crlb"]["confidence"] == 0.95
    assert final["final_crlb_trace_m2"]["mean"] == pytest.approx(summary.crlb_trace.mean[-1, 0])
    series = doc["series"]
    assert len(series["crlb_trace_m2"]["mean"]) == 41 and len(series["mse_over_crlb"]["ratio"]) == 41
    assert "chi-square" in series["mse_over_crlb"]["method"]
    header = (tmp_path / "runs.csv").read_text().splitlines()[0].split(",")
    assert "team1_final_crlb_trace_m2" in header and "team1_final_squared_error_over_crlb" in header
    row = summary.table[7]
    assert row["team1_final_squared_error_over_crlb"] == pytest.approx(summary.run_rmse[7, -1, 0] ** 2 / summary.run_crlb_trace[7, -1, 0])
    from planner.plotting import plot_montecarlo

    axes = plot_montecarlo(summary)
    assert len(axes) == 3 and "CRLB" in axes[2].get_title()
    ratio_line = next(line for line in axes[2].get_lines() if "MSE" in line.get_label())
    np.testing.assert_allclose(ratio_line.get_ydata(), band.ratio[:, 0])


@pytest.mark.slow
def test_dask_local_cluster_gives_identical_numbers(serial, scenario, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as cluster, distributed.Client(cluster) as client:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        on_dask = montecarlo(scenario, runs=RUNS, steps=STEPS, seed=3, executor=client.get_executor(), out_dir=tmp_path / "dask")
        assert_same_numbers(serial, on_dask)
        workers = {r.metadata["worker"] for r in on_dask.runs}
        assert all(":" in w for w in workers)
        # The command line's --scheduler goes through the same code path.
        import subprocess
        import sys

        out = tmp_path / "cli"
        proc = subprocess.run(
            [sys.executable, "-m", "planner", "montecarlo", str(FIG1A), "--runs", str(RUNS), "--steps", str(STEPS),
             "--seed", "3", "--scheduler", cluster.scheduler_address, "--out", str(out)],
            capture_output=True, text=True, timeout=120, env={**__import__("os").environ, "MPLBACKEND": "Agg"},
        )
        assert proc.returncode == 0, proc.stderr
        assert "Dask at tcp://127.0.0.1:" in proc.stdout
    assert (out / "runs.csv").read_text().splitlines()[1:] != []
    local_rows = [r.rsplit(",", 1)[0] for r in (tmp_path / "dask" / "runs.csv").read_text().splitlines()]
    cli_rows = [r.rsplit(",", 1)[0] for r in (out / "runs.csv").read_text().splitlines()]
    assert local_rows == cli_rows  # every column but the wall time


def test_horizon_campaign_is_identical_on_one_or_two_processes():
    scenario = load_scenario(ROOT / "examples" / "scenarios" / "fig2_dynamic.toml")
    kwargs = dict(runs=3, steps=6, seed=1, mode="horizon", horizon=4)
    seen = []
    one = montecarlo(scenario, workers=1, progress=lambda done, total: seen.append((done, total)), **kwargs)
    two = montecarlo(scenario, workers=2, **kwargs)
    assert seen == [(0, 3), (1, 3), (2, 3), (3, 3)]
    assert_same_numbers(one, two)
    for a, b in zip(one.runs, two.runs):
        np.testing.assert_array_equal(a.positions, b.positions)
        assert a.solver_status.tolist() == b.solver_status.tolist()


def test_horizon_options_reach_every_run_and_are_checked_first():
    scenario = load_scenario(ROOT / "examples" / "scenarios" / "fig1a_sc_sc.toml")
    summary = montecarlo(scenario, runs=2, steps=3, seed=2, mode="horizon", horizon=4, workers=1, figure=False,
                         horizon_options={"solver": "ipopt", "circle_horizon": 2})
    assert [r.metadata["solver"] for r in summary.runs] == ["ipopt", "ipopt"]
    with pytest.raises(ValueError, match="circle_horizon"):
        montecarlo(scenario, runs=2, steps=3, mode="horizon", horizon=4, workers=1, horizon_options={"circle_horizon": 9})
    with pytest.raises(ValueError, match="horizon_options must not hold 'horizon'"):
        montecarlo(scenario, runs=2, steps=3, mode="horizon", horizon=4, workers=1, horizon_options={"horizon": 9})


def test_jit_is_not_part_of_a_campaigns_identity(tmp_path):
    """jit changes the speed, never the numbers: a campaign resumes whatever jit it is asked with, also one
    begun when the options counted it (identity holding "jit": False); another option still refuses."""
    scenario = load_scenario(ROOT / "examples" / "scenarios" / "fig1a_sc_sc.toml")
    out = tmp_path / "mc"
    kwargs = dict(runs=1, steps=2, seed=2, mode="horizon", horizon=3, workers=1, figure=False, out_dir=out)
    montecarlo(scenario, **kwargs, horizon_options={"solver": "ipopt", "jit": False})
    campaign = json.loads((out / "campaign.json").read_text())
    assert campaign["identity"]["horizon_options"] == {"solver": "ipopt"}
    campaign["identity"]["horizon_options"]["jit"] = False  # as written before jit left the identity
    (out / "campaign.json").write_text(json.dumps(campaign))
    again = montecarlo(scenario, **{**kwargs, "runs": 2}, horizon_options={"solver": "ipopt", "jit": "auto"})
    assert again.resumed == 1
    with pytest.raises(CampaignMismatchError, match="horizon_options"):
        montecarlo(scenario, **{**kwargs, "runs": 2}, horizon_options={"solver": "fatrop"})
