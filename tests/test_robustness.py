"""Robustness (issue 7): bad input, degenerate geometry and numerics, estimator and solver
failures, long runs, scenario files that would run code, and ``uavplan run`` killed mid-write.

Each test asserts what the tool does in one failure mode of ``docs/failure-modes.md``.
"""

from __future__ import annotations

import builtins
import json
import logging
import math
import marshal
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from helpers import PAPER_NOISE, close_scenario  # noqa: E402
from models import Measurement, NoiseModel, hybrid_fim, log_objective, log_objective_gradient, measure, predict  # noqa: E402
from planner import (  # noqa: E402
    HybridMLE,
    MyopicPlanner,
    RecedingHorizonPlanner,
    Scenario,
    ScenarioError,
    SimulationResult,
    Team,
    Threat,
    hybrid_mle,
    load_scenario,
    simulate,
)
from planner import plotting  # noqa: E402
from planner.export import export  # noqa: E402
from planner.montecarlo import montecarlo  # noqa: E402
from planner.myopic import MyopicPlan  # noqa: E402
from planner.studies.comparison import compare_results  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"
ENV = {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
KINDS = ("AOA", "TDOA", "SC")


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def team(**changes) -> Team:
    args = dict(emitter=[0.0, 0.0], initial_guess=[1000.0, -500.0], uav_positions=[[30e3, 0.0], [30e3, 2e3], [31e3, 1e3]],
                sensors=("SC", "SC", "AOA"), beta=5.0, hard_radius=5e3)
    args.update(changes)
    return Team(**args)


def scenario(**changes) -> Scenario:
    args = dict(teams=(team(),), threats=(Threat([15e3, 3e3], 500.0),), noise=PAPER_NOISE)
    args.update(changes)
    return Scenario(**args)


def step_lengths(r):
    return np.hypot(*np.diff(r.positions, axis=0).transpose(2, 0, 1))


# ------------------------------------------------------------------------------------------
# bad input: ValueError or TypeError naming the argument, what is allowed and what was given

P3 = np.array([[30e3, 0.0], [30e3, 2e3], [31e3, 1e3]])

BAD_INPUT = [
    # wrong shapes
    ("shape", lambda: hybrid_fim(P3[:, :1], ("AOA",) * 3, [0, 0], PAPER_NOISE), ValueError, r"uav_positions must have shape \(n, 2\), got shape \(3, 1\)"),
    ("shape", lambda: team(emitter=[0.0, 0.0, 0.0]), ValueError, r"emitter must have shape \(2,\), got shape \(3,\)"),
    ("shape", lambda: team(uav_headings=[0.0, 1.0]), ValueError, r"uav_headings must have shape \(3,\), one per UAV"),
    ("shape", lambda: MyopicPlanner(scenario()).plan(P3, [0, 0, 0], [[0, 0], [1, 1]], ["AOA"] * 3), ValueError, r"emitter_estimates must have shape \(1, 2\)"),
    # NaN or inf anywhere
    ("nan", lambda: team(initial_guess=[np.nan, 0.0]), ValueError, r"initial_guess must be finite, got \[nan, 0.0\]"),
    ("inf", lambda: team(uav_positions=[[30e3, 0.0], [np.inf, 2e3], [31e3, 1e3]]), ValueError, r"uav_positions must be finite, got inf at index \(1, 0\)"),
    ("nan", lambda: NoiseModel(sigma_aoa=np.nan, sigma_tdoa=1e-3, sigma_sc=1e-7), ValueError, r"sigma_aoa must be finite, got nan"),
    ("inf", lambda: scenario(speed=np.inf), ValueError, r"speed must be finite"),
    ("nan", lambda: log_objective(P3, ("AOA",) * 3, [0, 0], PAPER_NOISE, fim_prior=[[np.nan, 0], [0, 1]]), ValueError, r"fim_prior must be finite"),
    # negative or zero sigmas, speeds, radii, kappas, turn rates; gamma outside [0, 2)
    ("sigma", lambda: NoiseModel(sigma_aoa=1e-6, sigma_tdoa=0.0, sigma_sc=1e-7), ValueError, r"sigma_tdoa must be > 0, got 0.0"),
    ("sigma", lambda: NoiseModel(sigma_aoa=1e-6, sigma_tdoa=1e-3, sigma_sc=-1e-7), ValueError, r"sigma_sc must be > 0, got -1e-07"),
    ("speed", lambda: scenario(speed=-30.0), ValueError, r"speed must be > 0, got -30.0"),
    ("speed", lambda: scenario(dt=0), ValueError, r"dt must be > 0, got 0.0"),
    ("radius", lambda: team(hard_radius=0.0), ValueError, r"hard_radius must be > 0, got 0.0"),
    ("kappa", lambda: Threat([1.0, 2.0], -5.0), ValueError, r"kappa must be > 0, got -5.0"),
    ("turn", lambda: scenario(turn_rate_deg=-5.0), ValueError, r"turn_rate_deg must be > 0, got -5.0"),
    ("gamma", lambda: NoiseModel(1e-6, 1e-3, 1e-7, gamma=2.0), ValueError, r"gamma must satisfy 0 <= gamma < 2, got 2.0"),
    ("gamma", lambda: NoiseModel(1e-6, 1e-3, 1e-7, gamma=-0.1), ValueError, r"gamma must satisfy 0 <= gamma < 2, got -0.1"),
    # unknown sensor kinds, too few UAVs for a fixed kind
    ("kind", lambda: team(sensors=("AOA", "RADAR", "AOA")), ValueError, r"sensors\[1\] must be one of \('AOA', 'TDOA', 'SC'\), got 'RADAR'"),
    ("kind", lambda: hybrid_fim(P3, np.array([["AOA", "SC"]] * 3), [0, 0], PAPER_NOISE), ValueError, r"sensors\[0\] must be one of"),
    ("too few", lambda: team(sensors=("TDOA", "AOA", "AOA")), ValueError, r"a single TDOA UAV measures nothing \(TDOA needs at least 2 UAVs\)"),
    ("too few", lambda: team(uav_positions=P3[:2], sensors=("SC", "SC")), ValueError, r"give 1 scalar measurement\(s\) per step"),
    # an initial guess or UAV exactly at an emitter, duplicate UAV positions
    ("guess", lambda: team(initial_guess=[0.0, 0.0]), ValueError, r"initial_guess \[0.0, 0.0\] coincides with the emitter"),
    ("on emitter", lambda: team(uav_positions=[[30e3, 0.0], [0.0, 0.0], [31e3, 1e3]]), ValueError, r"uav_positions\[1\] = \[0.0, 0.0\] coincides with the emitter"),
    ("on emitter", lambda: predict([[0.0, 0.0], [1.0, 1.0]], ("AOA", "AOA"), [0, 0], PAPER_NOISE), ValueError, r"uav_positions\[0\] = .* coincides with the emitter"),
    ("duplicate", lambda: team(uav_positions=[[30e3, 0.0], [30e3, 0.0], [31e3, 1e3]]), ValueError, r"uav_positions\[1\] = .* duplicates uav_positions\[0\]"),
    ("duplicate", lambda: scenario(teams=(team(), team(emitter=[5e4, 0.0], initial_guess=[5.1e4, 0.0], uav_positions=[[30e3, 0.0], [9e4, 0.0]], sensors=("AOA", "AOA")))),
     ValueError, r"teams\[1\]\.uav_positions\[0\] = .* duplicates teams\[0\]\.uav_positions\[0\]"),
    # empty teams, steps < 0
    ("empty", lambda: team(uav_positions=[], sensors=()), ValueError, r"uav_positions must hold at least one UAV"),
    ("empty", lambda: scenario(teams=()), ValueError, r"teams must hold at least one Team, got none"),
    ("steps", lambda: simulate(scenario(), steps=-1), ValueError, r"steps must be >= 0, got -1"),
    ("steps", lambda: simulate(scenario(), steps=1.5), TypeError, r"steps must be a whole number, got float 1.5"),
    # wrong types
    ("type", lambda: team(uav_positions=[[1j, 0.0], [0.0, 1.0], [2.0, 2.0]]), TypeError, r"uav_positions must be an \(n, 2\) array of real numbers, got list"),
    ("type", lambda: team(uav_positions=np.array([[1j, 0.0], [0.0, 1.0], [2.0, 2.0]])), TypeError, r"uav_positions must be an \(n, 2\) array of real numbers, got a complex128 array"),
    ("type", lambda: team(emitter=[True, False]), TypeError, r"emitter must be a point \(x, y\) of real numbers, got list of boolean values"),
    ("type", lambda: team(beta="5"), TypeError, r"beta must be a real number, got str '5'"),
    ("type", lambda: scenario(noise={"sigma_aoa": 1e-6}), TypeError, r"noise must be a models.NoiseModel, got dict"),
    ("type", lambda: log_objective(P3, ("AOA",) * 3, [0, 0], PAPER_NOISE, fim_prior="identity"), TypeError, r"fim_prior must be a \(2, 2\) array of real numbers, got str"),
    ("type", lambda: load_scenario(3), TypeError, r"path must be a file name \(str or path-like\), got int 3"),
    # simulate's own arguments
    ("simulate", lambda: simulate({"teams": []}, steps=3), TypeError, r"scenario must be a planner.Scenario, got dict"),
    ("simulate", lambda: simulate(scenario(), steps=3, mode="greedy"), ValueError, r"mode must be one of \('myopic', 'horizon'\), got 'greedy'"),
    ("simulate", lambda: simulate(scenario(), steps=3, mode=np.array(["myopic", "x"])), ValueError, r"mode must be one of"),
    ("simulate", lambda: simulate(scenario(), steps=3, gradient="numeric"), ValueError, r"gradient must be one of"),
    ("simulate", lambda: simulate(scenario(), steps=3, horizon=0), ValueError, r"horizon must be a whole number >= 1, got 0"),
    ("simulate", lambda: simulate(scenario(), steps=3, seed=-1), ValueError, r"seed must be an int >= 0"),
    ("simulate", lambda: simulate(scenario(), steps=3, seed="abc"), TypeError, r"seed must be an int >= 0, a numpy SeedSequence or Generator"),
    ("simulate", lambda: simulate(scenario(), steps=3, progress="bar"), TypeError, r"progress must be callable"),
    ("simulate", lambda: simulate(scenario(), steps=3, planner=MyopicPlanner(close_scenario())), ValueError, r"planner was built for a different scenario"),
    ("simulate", lambda: simulate(scenario(), steps=3, planner="myopic"), TypeError, r"planner must be a MyopicPlanner or RecedingHorizonPlanner, got str"),
    ("simulate", lambda: simulate(scenario(), steps=3, mode="myopic", planner=RecedingHorizonPlanner(scenario(), horizon=3)), ValueError, r"mode='myopic' does not match the planner"),
    ("simulate", lambda: simulate(scenario(), steps=3, loss="l1"), ValueError, r"loss must be one of \('l2', 'huber', 'cauchy'\), got 'l1'"),
]


@pytest.mark.parametrize("what, call, exc, match", BAD_INPUT, ids=[f"{w}-{i}" for i, (w, *_rest) in enumerate(BAD_INPUT)])
def test_bad_input_is_refused_naming_the_argument(what, call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def _tiny_result():
    return simulate(scenario(), steps=2)


def _tiny_summary():
    return montecarlo(scenario(), runs=1, steps=1, workers=1)


# Objects of the wrong type where the API expects an executor, a callback, an Axes, a result or
# a path: a TypeError naming the argument, never an AttributeError from deep inside (issue 13, defect 12).
WRONG_OBJECTS = [
    ("executor", lambda: montecarlo(scenario(), runs=2, steps=1, executor="x"), r"executor must be a concurrent\.futures\.Executor.*got str"),
    ("executor", lambda: montecarlo(scenario(), runs=2, steps=1, executor=4), r"executor must be .*got int"),
    ("progress", lambda: montecarlo(scenario(), runs=1, steps=1, workers=1, progress="bar"), r"progress must be callable.*got str"),
    ("ax", lambda: plotting.plot_trajectories(_tiny_result(), ax="x"), r"ax must be a matplotlib Axes.*got str"),
    ("ax", lambda: plotting.plot_allocation(_tiny_result(), ax=3), r"ax must be a matplotlib Axes.*got int"),
    ("axes", lambda: plotting.plot_metrics(_tiny_result(), axes=["a", "b", "c"]), r"axes\[0\] must be a matplotlib Axes.*got str"),
    ("axes", lambda: plotting.plot_montecarlo(_tiny_summary(), axes=["a", "b", "c"]), r"axes\[0\] must be a matplotlib Axes"),
    ("result", lambda: plotting.plot_trajectories("x"), r"result must be a planner\.SimulationResult.*got str"),
    ("result", lambda: plotting.plot_metrics(5), r"result must be a planner\.SimulationResult.*got int"),
    ("result", lambda: plotting.animate_trajectories({"positions": []}, "a.gif"), r"result must be a planner\.SimulationResult.*got dict"),
    ("result", lambda: plotting.cumulative_fim("x", 0), r"result must be a planner\.SimulationResult"),
    ("result", lambda: plotting.closest_approach(None), r"result must be a planner\.SimulationResult.*got NoneType"),
    ("results", lambda: plotting.plot_comparison({"myopic": "x"}), r"results\['myopic'\] must be a planner\.SimulationResult.*got str"),
    ("summary", lambda: plotting.plot_montecarlo("x"), r"summary must be a MonteCarloSummary.*got str"),
    ("results", lambda: compare_results({"a": 3}), r"results\['a'\] must be a planner\.SimulationResult.*got int"),
    ("results", lambda: compare_results(["a"]), r"results must be a dict of mode -> SimulationResult.*got list"),
    ("result_dir", lambda: export(5, (47.0, 8.0)), r"result_dir must be a directory .*or a SimulationResult, got int"),
    ("out_dir", lambda: _tiny_result().save(5), r"out_dir must be a directory path.*got int"),
]


@pytest.mark.parametrize("argument, call, match", WRONG_OBJECTS, ids=[f"{a}-{i}" for i, (a, *_rest) in enumerate(WRONG_OBJECTS)])
def test_wrong_objects_are_a_type_error_naming_the_argument(argument, call, match, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(TypeError, match=match):
        call()
    plt.close("all")


MINIMAL = """\
speed = 30
[noise]
sigma_aoa = 1e-6
sigma_tdoa = 0.001
sigma_sc = 1e-7

[[teams]]
emitter = [0, 0]
initial_guess = [1000, -500]
uav_positions = [[30000, 0], [30000, 2000]]
sensors = ["AOA", "AOA"]
beta = 5
hard_radius = 5000
"""


@pytest.mark.parametrize(
    "old, new, cls, match, line",
    [
        ("beta = 5", "beta = 5\nbta = 6", ScenarioError, r"unknown key 'teams\[0\]\.bta'; did you mean 'beta'\?", 13),
        ("speed = 30", 'speed = "fast"', TypeError, r"speed must be a number, got string 'fast'", 1),
        ("hard_radius = 5000", "hard_radius = [5000]", TypeError, r"teams\[0\]\.hard_radius must be a number, got array", 13),
        ('sensors = ["AOA", "AOA"]', 'sensors = ["AOA", "SONAR"]', ValueError, r"teams\[0\]\.sensors\[1\] must be one of", 11),
        ("sigma_tdoa = 0.001", "sigma_tdoa = -0.001", ValueError, r"noise.sigma_tdoa must be > 0", 4),
    ],
)
def test_bad_files_name_file_line_and_field(tmp_path, old, new, cls, match, line):
    path = tmp_path / "bad.toml"
    path.write_text(MINIMAL.replace(old, new), encoding="utf-8")
    with pytest.raises(cls, match=match) as info:
        load_scenario(path)
    assert isinstance(info.value, ScenarioError) and info.value.line == line
    assert str(info.value).startswith(f"{path}, line {line}: ")


# ------------------------------------------------------------------------------------------
# degenerate geometry and numerics


def test_uavs_collinear_with_the_emitter_fly_on_hold_headings_and_say_singular():
    # Three AOA UAVs on a line through the initial guess, flying along it: every bearing is
    # the same, the information singular. The myopic planner holds their headings (the rule
    # of docs/failure-modes.md) until the keep-out turn breaks the line.
    t = Team(emitter=[0, 0], initial_guess=[0, 0.5], uav_positions=[[10e3, 0.5], [12e3, 0.5], [14e3, 0.5]],
             sensors=("AOA",) * 3, beta=5, hard_radius=3e3, uav_headings=[math.pi] * 3)
    s = Scenario(teams=(t,), threats=(), noise=PAPER_NOISE)
    r = simulate(s, steps=400, seed=0)
    for name in ("positions", "headings", "estimates", "squared_error"):
        assert np.all(np.isfinite(getattr(r, name))), name
    assert r.singular[:100, 0].all() and not r.singular[-50:, 0].any()
    held = r.singular[:, 0] & ~r.keep_out_active.any(axis=1)
    np.testing.assert_array_equal(r.headings[1:][held], r.headings[:-1][held])
    np.testing.assert_allclose(step_lengths(r), s.step_length, rtol=1e-9)  # the planner still moves
    assert not r.estimator_success[0, 0]  # one bearing direction fixes nothing: the guess is kept
    np.testing.assert_array_equal(r.estimates[0, 0], t.initial_guess)
    assert r.estimator_success[-1, 0] and r.squared_error[-1, 0] < 25 * r.crlb_trace[-1, 0]


@pytest.mark.parametrize("sensors", [("AOA",) * 3, ("TDOA",) * 3, ("SC",) * 3, ("SC", "SC", "AOA")])
def test_all_uavs_at_one_point(sensors):
    P = np.tile([[7000.0, 100.0]], (3, 1))
    planner = MyopicPlanner(close_scenario(sensors).replace(min_separation=0.0))  # the planner's own handling, no safety layer
    plan = planner.plan(P, [0.1, 0.2, 0.3], [[0.0, 0.0]], list(sensors))
    assert plan.singular.all()
    assert np.all(np.isfinite(plan.positions)) and np.all(np.isfinite(plan.headings))
    np.testing.assert_allclose(plan.headings, [0.1, 0.2, 0.3])  # singular: headings held
    np.testing.assert_allclose(np.hypot(*(plan.positions - P).T), planner.layout.step_length, rtol=1e-12)
    F = hybrid_fim(P, sensors, [0, 0], PAPER_NOISE)
    assert np.all(np.isfinite(F)) and abs(np.linalg.det(F)) <= 1e-9 * np.trace(F) ** 2 + 1e-300
    assert log_objective(P, sensors, [0, 0], PAPER_NOISE) == -math.inf
    with pytest.raises(ValueError, match="singular|-inf"):
        log_objective_gradient(P, sensors, [0, 0], PAPER_NOISE)


@pytest.mark.parametrize("far", [[25e3, 0.0], [-25e3, 0.0]], ids=["same side", "opposite sides"])
def test_sc_pair_exactly_collinear_with_the_emitter(far):
    P = np.array([[10e3, 0.0], far, [0.0, 20e3]])
    kinds = ("SC", "SC", "AOA")
    values, cov, jac = predict(P, kinds, [0, 0], PAPER_NOISE)
    assert abs(abs(values[1]) - (0.0 if far[0] > 0 else math.pi)) < 1e-12
    assert np.all(np.isfinite(values)) and np.all(np.isfinite(cov)) and np.all(np.isfinite(jac))
    F = hybrid_fim(P, kinds, [0, 0], PAPER_NOISE)
    assert np.all(np.isfinite(F)) and np.linalg.eigvalsh(F).min() > 0  # the SC angle still informs
    rng = np.random.default_rng(0)
    records = [measure(P, kinds, [0, 0], PAPER_NOISE, rng) for _ in range(3)]
    assert all(np.all(np.isfinite(m.values)) for m in records)
    est = hybrid_mle(records, [800.0, -600.0], PAPER_NOISE)
    assert est.success and np.all(np.isfinite(est.position)) and np.hypot(*est.position) < 5 * math.sqrt(np.trace(est.covariance))
    # ... and the closed loop flies through it.
    t = Team(emitter=[0, 0], initial_guess=[1.0, -1.0], uav_positions=P, sensors=kinds, beta=5, hard_radius=5e3)
    r = simulate(Scenario(teams=(t,), threats=(), noise=PAPER_NOISE), steps=30, seed=1)
    assert np.all(np.isfinite(r.positions)) and np.all(np.isfinite(r.estimates))


@pytest.mark.parametrize("distance", [1.0, 1e3, 1e6], ids=["1 m", "1 km", "1000 km"])
@pytest.mark.parametrize("sigma", [1e-12, 1e-6, 1e-1], ids=["1e-12", "1e-6", "1e-1"])
def test_ranges_and_noise_levels_at_the_extremes(distance, sigma):
    noise = NoiseModel(sigma_aoa=sigma, sigma_tdoa=sigma, sigma_sc=sigma, gamma=1.5)
    angles = np.deg2rad([10.0, 100.0, 230.0])
    P = distance * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    rng = np.random.default_rng(7)
    for kinds in (("AOA",) * 3, ("TDOA",) * 3, ("SC",) * 3, ("SC", "SC", "AOA"), ("TDOA", "TDOA", "AOA")):
        F = hybrid_fim(P, kinds, [0, 0], noise)
        assert np.all(np.isfinite(F)), kinds
        value = log_objective(P, kinds, [0, 0], noise, beta=5.0)
        assert not math.isnan(value) and value < math.inf
        if value > -math.inf:
            assert np.all(np.isfinite(log_objective_gradient(P, kinds, [0, 0], noise, beta=5.0)))
        records = [measure(P, kinds, [0, 0], noise, rng) for _ in range(2)]
        assert all(np.all(np.isfinite(m.values)) for m in records)
        guess = np.array([0.1, -0.05]) * distance
        est = hybrid_mle(records, guess, noise, covariance_at=[0.0, 0.0])
        assert np.all(np.isfinite(est.position)) and not np.any(np.isnan(est.covariance))
        if not est.success:
            np.testing.assert_array_equal(est.position, guess)


@pytest.mark.parametrize(
    "distance, speed, sigma",
    [(10.0, 0.05, 1e-12), (10.0, 0.05, 1e-1), (1e6, 300.0, 1e-12), (1e6, 300.0, 1e-1)],
    ids=["10 m, 1e-12", "10 m, 1e-1", "1000 km, 1e-12", "1000 km, 1e-1"],
)
def test_closed_loop_and_figures_at_the_extremes(distance, speed, sigma):
    noise = NoiseModel(sigma_aoa=sigma, sigma_tdoa=sigma, sigma_sc=sigma, gamma=1.0)
    angles = np.deg2rad([80.0, 95.0, 110.0])
    teams = tuple(
        Team(emitter=[3 * distance * i, 0.0], initial_guess=[3 * distance * i + 0.05 * distance, -0.03 * distance],
             uav_positions=[3 * distance * i, 0.0] + distance * np.stack([np.cos(angles), np.sin(angles)], axis=1),
             sensors=sensors, beta=5, hard_radius=0.3 * distance)
        for i, sensors in enumerate((("SC", "SC", "AOA"), "dynamic"))
    )
    s = Scenario(teams=teams, threats=(), noise=noise, speed=speed, turn_rate_deg=10.0, min_separation=0.0)  # UAVs metres apart at 10 m
    r = simulate(s, steps=40, seed=3)
    for name in ("positions", "headings", "estimates", "squared_error"):
        assert np.all(np.isfinite(getattr(r, name))), name
    assert not np.any(np.isnan(r.area_1sigma)) and not np.any(np.isnan(r.crlb_trace))
    # The figures draw finite data only (inf metrics are left out, not plotted as NaN lines).
    ax = plotting.plot_trajectories(r)
    for line in ax.get_lines():
        xy = line.get_xydata()
        assert np.all(np.isfinite(xy[~np.isnan(xy).any(axis=1)]))
    assert np.all(np.isfinite(ax.get_xlim())) and np.all(np.isfinite(ax.get_ylim()))
    axes = plotting.plot_metrics(r)
    for a in np.ravel(axes):
        assert np.all(np.isfinite(a.get_ylim())) and a.get_ylim()[0] > 0
    plt.close("all")


@pytest.mark.parametrize(
    "distance, sigma",
    [(1e-3, 1e-30), (1e-3, 1e30), (1e8, 1e-30), (1e8, 1e30)],
    ids=["1 mm, 1e-30", "1 mm, 1e30", "100 000 km, 1e-30", "100 000 km, 1e30"],
)
def test_the_largest_accepted_values_still_give_finite_results(distance, sigma):
    """The loader's limits (issue 13, defect 3) are the truth: at their corners a run stays finite."""
    from models._checks import MAX_LENGTH, SIGMA_RANGE

    assert SIGMA_RANGE[0] <= sigma <= SIGMA_RANGE[1]
    noise = NoiseModel(sigma_aoa=sigma, sigma_tdoa=sigma, sigma_sc=sigma, gamma=1.9, scan_rate=sigma)
    corner = np.array([0.99 * MAX_LENGTH - 7 * distance, -0.99 * MAX_LENGTH + 2 * distance]) if distance > 1 else np.zeros(2)
    angles = np.deg2rad([80.0, 95.0, 110.0])
    teams = tuple(
        Team(emitter=corner + [3 * distance * i, 0.0], initial_guess=corner + [3 * distance * i + 0.05 * distance, -0.03 * distance],
             uav_positions=corner + [3 * distance * i, 0.0] + distance * np.stack([np.cos(angles), np.sin(angles)], axis=1),
             sensors=sensors, beta=5.0, hard_radius=0.3 * distance)
        for i, sensors in enumerate((("SC", "SC", "AOA"), "dynamic", ("TDOA", "TDOA", "TDOA")))
    )
    s = Scenario(teams=teams, threats=(Threat(corner + 0.5 * distance, 0.1 * distance),), noise=noise,
                 speed=0.05 * min(distance, 1e6), turn_rate_deg=10.0, min_separation=0.0)
    r = simulate(s, steps=30, seed=3)
    for name in ("positions", "headings", "estimates", "squared_error"):
        assert np.all(np.isfinite(getattr(r, name))), name
    for name in ("area_1sigma", "crlb_trace", "instant_area_1sigma", "instant_crlb_trace"):
        assert not np.any(np.isnan(getattr(r, name))), name


# ------------------------------------------------------------------------------------------
# the estimator: far-off guesses, single steps, two solutions; never NaN

NOISE_EST = NoiseModel(sigma_aoa=1e-4, sigma_tdoa=1e-2, sigma_sc=1e-6)


@pytest.mark.parametrize("kinds", [("AOA",) * 3, ("TDOA",) * 3, ("SC",) * 3, ("SC", "SC", "AOA"), ("TDOA", "TDOA", "AOA")])
def test_far_off_guess_and_a_single_step_converge_or_report_failure(kinds):
    rng = np.random.default_rng(0)
    P = np.array([[30e3, 0.0], [30e3, 2e3], [31e3, 1e3]])
    m = measure(P, kinds, [0, 0], NOISE_EST, rng)  # one step's measurements only
    converged = 0
    for bearing in np.deg2rad(np.arange(0, 360, 45)):
        guess = 20e3 * np.array([math.cos(bearing), math.sin(bearing)])  # 20 km off
        est = hybrid_mle([m], guess, NOISE_EST)
        assert np.all(np.isfinite(est.position)) and not np.any(np.isnan(est.covariance))
        if est.success:
            converged += 1
            sigma = math.sqrt(np.trace(est.covariance))
            assert np.hypot(*est.position) < 5 * sigma, (guess, est.position, sigma)
        else:
            np.testing.assert_array_equal(est.position, guess)  # failure keeps the previous estimate
            assert est.message
    assert converged >= 1  # (a TDOA pair and a bearing cross twice: the far crossing is a solution too)


def test_two_solution_geometry_converges_to_a_solution_or_reports_failure():
    # Three TDOA UAVs and an emitter outside their triangle: the two range differences are
    # met exactly at the emitter and at a second point.
    P = np.array([[0.0, 0.0], [10e3, 0.0], [0.0, 10e3]])
    kinds = ("TDOA",) * 3
    truth = np.array([-30e3, -30e3])
    alias = np.array([1029.43725152, 1029.43725152])
    z, _, _ = predict(P, kinds, truth, NOISE_EST)
    np.testing.assert_allclose(predict(P, kinds, alias, NOISE_EST)[0], z, atol=1e-6)
    m = Measurement(P, kinds, z)
    reached = set()
    for guess in [(-25e3, -25e3), (2e3, 2e3), (5e3, -5e3), (-10e3, -10e3), (50e3, 50e3), (0.0, 0.0), (-60e3, 10e3), (1e3, 3e3)]:
        est = hybrid_mle([m], guess, NOISE_EST, covariance_at=truth)
        assert np.all(np.isfinite(est.position))
        if est.success:
            d = [np.hypot(*(est.position - x)) for x in (truth, alias)]
            assert min(d) < 1.0, (guess, est.position)
            reached.add(int(np.argmin(d)))
        else:
            np.testing.assert_array_equal(est.position, guess)
    assert reached == {0, 1}  # both solutions are found, each from its own basin
    # The incremental estimator agrees, and a failed update keeps the previous estimate.
    mle = HybridMLE(NOISE_EST, [2e3, 2e3])
    mle.add(m, covariance_at=truth)
    assert mle.update().success and np.hypot(*(mle.position - alias)) < 1.0


def test_singular_first_steps_keep_the_guess_then_the_estimator_recovers():
    mle = HybridMLE(NOISE_EST, [500.0, 400.0])
    P = np.array([[30e3, 0.0]])
    mle.add(measure(P, ("AOA",), [0, 0], NOISE_EST, np.random.default_rng(1)))
    est = mle.update()
    assert not est.success and "singular" in est.message
    np.testing.assert_array_equal(est.position, [500.0, 400.0])
    assert np.all(np.isinf(est.covariance))
    mle.add(measure([[0.0, 30e3]], ("AOA",), [0, 0], NOISE_EST, np.random.default_rng(2)))
    est = mle.update()
    assert est.success and np.hypot(*est.position) < 5 * math.sqrt(np.trace(est.covariance))


def test_closed_loop_from_a_guess_20_km_off():
    t = team(initial_guess=[12e3, -16e3], uav_positions=[[35e3, 19e3], [36e3, 17.5e3], [37e3, 19e3]])
    r = simulate(scenario(teams=(t,)), steps=150, seed=0)
    assert np.all(np.isfinite(r.estimates))
    assert r.estimator_success[1:].all()
    assert r.squared_error[-1, 0] < 25 * r.crlb_trace[-1, 0]


# ------------------------------------------------------------------------------------------
# Solver failure or time-out in horizon mode, and planners that fail outright


@pytest.mark.parametrize("options, status", [({"max_iter": 1}, "Maximum_Iterations_Exceeded"), ({"max_wall_time": 1e-4}, "Maximum_WallTime_Exceeded")])
def test_ipopt_failure_or_time_out_falls_back_to_myopic_and_the_run_finishes(options, status):
    s = close_scenario()
    planner = RecedingHorizonPlanner(s, horizon=5, solver="ipopt", ipopt_options=options)
    r = simulate(s, steps=12, seed=0, planner=planner)  # the mode follows the planner
    assert r.metadata["mode"] == "horizon" and r.metadata["horizon"] == 5
    assert r.fallback.all() and all(status in text for text in r.solver_status)
    assert np.all(np.isfinite(r.positions)) and np.all(np.isfinite(r.estimates))
    np.testing.assert_allclose(step_lengths(r), s.step_length, rtol=1e-9)
    myopic = simulate(s, steps=12, seed=0)
    np.testing.assert_allclose(r.positions, myopic.positions, rtol=0, atol=1e-6)  # it flew the myopic steps


class _RaisingHorizon(RecedingHorizonPlanner):
    """A horizon planner whose solver raises on some steps (as CasADi does on internal errors)."""

    calls = 0

    def _plan(self, *args):
        type(self).calls += 1
        if type(self).calls % 2:
            raise RuntimeError("injected solver crash")
        return super()._plan(*args)


def test_a_horizon_solver_that_raises_falls_back_to_myopic():
    s = close_scenario()
    _RaisingHorizon.calls = 0
    r = simulate(s, steps=8, seed=0, planner=_RaisingHorizon(s, horizon=4))
    assert r.fallback[::2].all() and all(t.startswith("error: injected solver crash") for t in r.solver_status[::2])
    assert np.all(np.isfinite(r.positions))
    np.testing.assert_allclose(step_lengths(r), s.step_length, rtol=1e-9)
    # A myopic planner that raises is a bug, not a solver failure: it is not swallowed.
    class Broken(MyopicPlanner):
        def _plan(self, *args):
            raise RuntimeError("bug")
    with pytest.raises(RuntimeError, match="bug"):
        simulate(s, steps=2, planner=Broken(s))


class _NanPlanner(MyopicPlanner):
    """A myopic planner that returns a NaN waypoint for UAV 0 every third step."""

    def _plan(self, P, H, S, team_sensors, priors):
        plan = super()._plan(P, H, S, team_sensors, priors)
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls % 3 == 0:
            positions = plan.positions.copy()
            positions[0] = np.nan
            headings = plan.headings.copy()
            headings[0] = np.inf
            return MyopicPlan(positions, headings, plan.gradients, plan.objective, plan.singular, plan.keep_out_active, plan.solve_time)
        return plan


def test_a_non_finite_plan_never_reaches_a_waypoint():
    s = close_scenario()
    r = simulate(s, steps=12, seed=0, planner=_NanPlanner(s))
    assert np.all(np.isfinite(r.positions)) and np.all(np.isfinite(r.headings))
    assert r.metadata["held_steps"] == 4
    for k in (2, 5, 8, 11):  # planning calls 3, 6, 9, 12: UAV 0 holds its heading
        assert r.headings[k + 1, 0] == r.headings[k, 0]
    np.testing.assert_allclose(step_lengths(r), s.step_length, rtol=1e-9)


# ------------------------------------------------------------------------------------------
# long runs: no NaN, memory proportional to what the run keeps

LONG_RUN = """
import json, sys
import numpy as np
from planner import load_scenario, simulate

def rss():
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024

steps = int(sys.argv[2])
scenario = load_scenario(sys.argv[1])
simulate(scenario, steps=20, seed=0)  # compile everything first
samples = {}
marks = {steps // 5, steps}
def progress(k, total):
    if k in marks:
        samples[k] = rss()
r = simulate(scenario, steps=steps, seed=0, progress=progress)
finite = all(bool(np.all(np.isfinite(getattr(r, name)))) for name in ("positions", "headings", "estimates", "squared_error", "area_1sigma"))
print(json.dumps({"samples": samples, "nbytes": sum(getattr(r, f).nbytes for f in r.array_fields()), "finite": finite,
                  "success": float(r.estimator_success[-100:].mean()), "error_ratio": float(r.squared_error[-1].max() / r.crlb_trace[-1].min())}))
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads VmRSS from /proc")
def test_long_two_team_run_has_no_nan_and_memory_grows_only_with_what_it_keeps(tmp_path):
    # A 6000-step run of the paper's two-team scenario (benchmarks/long_run.py runs 100,000).
    steps = 6000
    script = tmp_path / "long_run.py"
    script.write_text(LONG_RUN, encoding="utf-8")
    proc = subprocess.run([sys.executable, str(script), str(SCENARIOS / "fig1e_mixed.toml"), str(steps)],
                          capture_output=True, text=True, env={**ENV, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["finite"] and out["success"] == 1.0 and out["error_ratio"] < 25
    early, late = out["samples"][str(steps // 5)], out["samples"][str(steps)]
    per_step = (late - early) / (steps - steps // 5)
    # What a step keeps: its row of the result arrays, and one measurement record per team in
    # each team's estimator (about 1 kB each). Bound: 3 result rows + 2 kB per team-step.
    result_row = out["nbytes"] / (steps + 1)
    bound = 3 * result_row + 2 * 2048
    assert per_step < bound, f"memory grows {per_step:.0f} B/step, bound {bound:.0f} B/step"


# ------------------------------------------------------------------------------------------
# loading a scenario never executes code


def test_loading_a_scenario_never_executes_code(tmp_path, monkeypatch):
    marker = tmp_path / "pwned"
    payloads = [
        f"__import__('os').system('touch {marker}')",
        f"!!python/object/apply:os.system ['touch {marker}']",
        "{{ ''.__class__.__mro__[1].__subclasses__() }}",
        pickle.dumps(os.system).decode("latin-1").replace("\\", "").replace('"', "'"),
    ]

    def forbidden(*args, **kwargs):
        raise AssertionError("the loader tried to run code")

    for name in ("eval", "exec", "compile"):
        monkeypatch.setattr(builtins, name, forbidden)
    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(pickle, "load", forbidden)
    monkeypatch.setattr(marshal, "loads", forbidden)
    for i, payload in enumerate(payloads):
        text = MINIMAL.replace("speed = 30", f"speed = 30\nname = {json.dumps(payload)}\ndescription = {json.dumps(payload)}")
        text = text.replace('beta = 5', f'beta = 5\nname = {json.dumps(payload)}')
        path = tmp_path / f"evil{i}.toml"
        path.write_text(text, encoding="utf-8")
        s = load_scenario(path)
        assert s.name == payload and s.teams[0].name == payload  # plain data, nothing else
        bad = tmp_path / f"evil_kind{i}.toml"
        bad.write_text(MINIMAL.replace('["AOA", "AOA"]', json.dumps(["AOA", payload])), encoding="utf-8")
        with pytest.raises(ScenarioError):
            load_scenario(bad)
    raw = tmp_path / "pickle.toml"
    raw.write_bytes(pickle.dumps({"teams": []}, protocol=0))
    with pytest.raises(ScenarioError):
        load_scenario(raw)
    assert not marker.exists()
    monkeypatch.undo()
    for module in sorted((ROOT / "planner" / "scenario").glob("*.py")):  # the model, the reader, the events
        source = module.read_text(encoding="utf-8")
        for word in ("pickle", "eval(", "exec(", "yaml", "marshal", "__import__", "importlib", "subprocess"):
            assert word not in source, (module, word)


# ------------------------------------------------------------------------------------------
# `uavplan run` killed mid-write: every file is the previous complete one or a new complete one

OUTPUTS = ("result.npz", "result.json", "trajectories.png", "metrics.png", "trajectories.gif")


def _run_command(out: Path, seed: int) -> list[str]:
    return [sys.executable, "-m", "planner", "run", str(SCENARIOS / "fig1a_sc_sc.toml"), "--steps", "40", "--seed", str(seed),
            "--out", str(out), "--animate", "--frames", "20", "--quiet"]


def _assert_complete(path: Path) -> None:
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as data:
            assert set(SimulationResult.array_fields()) <= set(data.files)
            for name in data.files:
                data[name]
    elif path.suffix == ".json":
        document = json.loads(path.read_text(encoding="utf-8"))
        assert document["format"] == "uavplan-result"
    else:
        with Image.open(path) as image:
            image.load()
            if path.suffix == ".gif":
                for frame in range(image.n_frames):
                    image.seek(frame)
                    image.load()


def _snapshot(out: Path) -> dict[str, tuple[int, bytes]]:
    return {name: ((out / name).stat().st_ino, (out / name).read_bytes()) for name in OUTPUTS}


def test_uavplan_run_killed_mid_write_leaves_old_or_new_complete_files(tmp_path):
    out = tmp_path / "out"
    first = subprocess.run(_run_command(out, seed=1), capture_output=True, text=True, env=ENV, timeout=180)
    assert first.returncode == 0, first.stderr
    previous = _snapshot(out)
    killed_while_writing = 0
    mixed = 0
    torn = 0
    for attempt, delay in enumerate((0.0, 0.4, 1.2)):
        stale = {p.name for p in out.iterdir() if p.name.startswith(".")}  # torn temporaries of earlier kills
        proc = subprocess.Popen(_run_command(out, seed=2 + attempt), env=ENV, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, start_new_session=True)
        try:
            deadline = time.monotonic() + 120
            # Wait until the run starts writing (a temporary file or a replaced output appears) ...
            while not ({p.name for p in out.iterdir() if p.name.startswith(".")} - stale
                       or any((out / n).stat().st_ino != previous[n][0] for n in OUTPUTS if (out / n).exists())):
                assert proc.poll() is None, f"the run ended before it wrote anything: {proc.stderr.read()}"
                assert time.monotonic() < deadline, "the run never started writing"
                time.sleep(0.001)
            time.sleep(delay)
            # ... and kill it hard, in the middle of its writes.
            alive = proc.poll() is None
            os.killpg(proc.pid, signal.SIGKILL)
        finally:
            proc.wait(timeout=30)
            proc.stderr.close()
        killed_while_writing += alive
        torn += bool({p.name for p in out.iterdir() if p.name.startswith(".")} - stale)
        replaced = 0
        for name in OUTPUTS:
            path = out / name
            assert path.exists(), name
            if path.stat().st_ino == previous[name][0]:
                assert path.read_bytes() == previous[name][1], f"{name} was modified in place"
            else:
                _assert_complete(path)  # a new file, whole
                replaced += 1
                previous[name] = (path.stat().st_ino, path.read_bytes())
        mixed += 0 < replaced < len(OUTPUTS)
        # Whatever is there reads back as a result (old and new files never tear).
        with np.load(out / "result.npz", allow_pickle=False) as data:
            assert np.all(np.isfinite(data["positions"]))
    assert killed_while_writing >= 2, "the kills came too late to interrupt the writes"
    assert mixed + torn >= 1, "no kill landed inside a write or between two output files"
    # A run left to finish replaces every file with a complete new one.
    last = subprocess.run(_run_command(out, seed=9), capture_output=True, text=True, env=ENV, timeout=180)
    assert last.returncode == 0, last.stderr
    for name in OUTPUTS:
        _assert_complete(out / name)
    assert SimulationResult.load(out).metadata["seed"] == 9
