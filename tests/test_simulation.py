"""The closed loop: result shapes, bookkeeping against independent recomputation, reproducibility."""

import numpy as np
import pytest

from models import hybrid_fim
from planner import SimulationResult, allocate, simulate


@pytest.fixture(scope="module")
def short_fig2(fig2):
    return simulate(fig2, steps=60, seed=5)


def test_result_shapes(fig1e):
    steps = 40
    r = simulate(fig1e, steps=steps, seed=0)
    U, N = fig1e.n_uavs, fig1e.n_teams
    assert r.positions.shape == (steps + 1, U, 2)
    assert r.headings.shape == (steps + 1, U)
    assert r.sensors.shape == (steps + 1, U) and r.sensors.dtype.kind == "U"
    assert r.estimates.shape == (steps + 1, N, 2)
    for name in ("area_1sigma", "squared_error", "crlb_trace", "instant_area_1sigma", "instant_crlb_trace", "estimator_success"):
        assert getattr(r, name).shape == (steps + 1, N), name
    assert r.planning_time.shape == (steps,) and np.all(r.planning_time > 0)
    assert r.team_of_uav.tolist() == [0, 0, 0, 1, 1, 1]
    np.testing.assert_array_equal(r.positions[0], fig1e.uav_positions)
    np.testing.assert_array_equal(r.headings[0], fig1e.uav_headings)
    assert r.sensors[0].tolist() == ["SC", "SC", "AOA", "TDOA", "TDOA", "AOA"]
    assert set(SimulationResult.array_fields()) >= {"positions", "headings", "sensors", "estimates", "area_1sigma", "squared_error", "team_of_uav"}


def test_information_bookkeeping_matches_independent_recomputation(fig1e):
    r = simulate(fig1e, steps=30, seed=3)
    for i, (team, sl) in enumerate(zip(fig1e.teams, fig1e.team_slices)):
        info = np.zeros((2, 2))
        for k in range(r.steps + 1):
            F = hybrid_fim(r.positions[k, sl], tuple(r.sensors[k, sl]), team.emitter, fig1e.noise)
            info += F
            assert r.area_1sigma[k, i] == pytest.approx(np.pi / np.sqrt(np.linalg.det(info)), rel=1e-9)
            assert r.crlb_trace[k, i] == pytest.approx(np.trace(np.linalg.inv(info)), rel=1e-9)
            assert r.instant_area_1sigma[k, i] == pytest.approx(np.pi / np.sqrt(np.linalg.det(F)), rel=1e-9)
        np.testing.assert_allclose(r.squared_error[:, i], np.sum((r.estimates[:, i] - team.emitter) ** 2, axis=1), rtol=1e-12)
    assert np.all(np.diff(r.area_1sigma, axis=0) < 0)  # information only grows


def test_dynamic_allocation_is_eq_21_at_the_measurement_positions(fig2, short_fig2):
    r = short_fig2
    for k in (0, 1, 17, 59):
        for i, sl in enumerate(fig2.team_slices):
            guess = fig2.teams[i].initial_guess if k == 0 else r.estimates[k - 1, i]
            assert tuple(r.sensors[k, sl]) == allocate(r.positions[k, sl], guess, fig2.noise)


def test_horizon_mode_allocates_as_the_myopic_mode_does_on_the_instantaneous_information(fig2):
    """eq. (21) without the gathered information in instantaneous mode, in both modes (the planner still gets it)."""
    r = simulate(fig2, steps=40, mode="horizon", seed=4)
    assert r.metadata["information"] == "instantaneous"
    differs = 0
    for k in range(1, 41):
        for i, sl in enumerate(fig2.team_slices):
            P, s = r.positions[k, sl], r.estimates[k - 1, i]
            assert tuple(r.sensors[k, sl]) == allocate(P, s, fig2.noise)
            gathered = sum(hybrid_fim(r.positions[j, sl], tuple(r.sensors[j, sl]), s, fig2.noise) for j in range(k))
            differs += allocate(P, s, fig2.noise, fim_prior=gathered) != allocate(P, s, fig2.noise)
    assert differs > 0  # the prior would have chosen otherwise somewhere: the check can fail


def test_same_seed_same_run_other_seed_other_noise(fig1a):
    a = simulate(fig1a, steps=25, seed=11)
    b = simulate(fig1a, steps=25, seed=11)
    c = simulate(fig1a, steps=25, seed=12)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.estimates, b.estimates)
    assert not np.array_equal(a.estimates, c.estimates)
    gen = simulate(fig1a, steps=25, seed=np.random.default_rng(11))
    np.testing.assert_array_equal(gen.estimates, a.estimates)


def test_estimates_converge_and_errors_follow_the_crlb(fig1a):
    r = simulate(fig1a, steps=300, seed=0)
    assert r.estimator_success[-20:].all()
    # the final error is a few sigma of the CRLB at most
    assert np.all(r.squared_error[-1] < 25 * r.crlb_trace[-1])
    assert np.all(r.squared_error[-1] < r.squared_error[0])


def test_zero_steps_measures_once(fig1a):
    r = simulate(fig1a, steps=0, seed=0)
    assert r.positions.shape[0] == 1 and r.planning_time.shape == (0,)


def test_bad_arguments(fig1a):
    with pytest.raises(ValueError, match="steps"):
        simulate(fig1a, steps=-1)
    with pytest.raises(TypeError, match="steps"):
        simulate(fig1a, steps=2.5)
    with pytest.raises(ValueError, match="mode"):
        simulate(fig1a, steps=3, mode="greedy")
    with pytest.raises(ValueError, match="gradient"):
        simulate(fig1a, steps=3, gradient="numeric")


@pytest.mark.slow
def test_closed_loop_mle_error_matches_the_crlb(fig1e):
    """Monte Carlo over noise seeds: RMSE / sqrt(mean trace CRLB) within 10 % of 1, every team."""
    steps, runs = 15, 160
    sq = np.zeros((runs, 2))
    crlb = np.zeros((runs, 2))
    for seed in range(runs):
        r = simulate(fig1e, steps=steps, seed=seed)
        sq[seed] = r.squared_error[-1]
        crlb[seed] = r.crlb_trace[-1]
    ratio = np.sqrt(sq.mean(axis=0) / crlb.mean(axis=0))
    # 160 runs of a 2-D error: the ratio's standard error is about 1 / sqrt(2 * 160) ~ 0.056
    np.testing.assert_allclose(ratio, 1.0, atol=0.1)
