"""The steering objective ``log J_C`` and its exact gradient.

The value is checked term by term against a numpy oracle; the gradient against central
finite differences with steps in metres and by the slope of the Taylor remainder.
"""

import math

import numpy as np
import pytest

from models import NoiseModel, hybrid_fim, log_objective, log_objective_gradient
from oracles import (
    GAMMAS,
    log_objective_oracle,
    paper_noise,
    polar_positions,
    random_scene,
    random_sensors,
)

KINDS6 = ("AOA", "TDOA", "SC", "TDOA", "SC", "AOA")


def _busy_scene(rng, noise):
    """Six UAVs of three kinds, every soft factor active: a close pair inside the team (25 m,
    rho = 20 m), another team's UAV 36 m away, two threats within a few kappa, and a prior."""
    s = rng.uniform(-500, 500, 2)
    P = polar_positions(s, rng.uniform(-np.pi, np.pi, 6), rng.uniform(3e3, 2e4, 6))
    P[3] = P[1] + [25.0, 10.0]
    threats = [(P[0] + [600.0, 200.0], 500.0), (P[2] + [-900.0, 1500.0], 2000.0)]
    other = np.array([P[4] + [30.0, -20.0], [5e4, 5e4]])
    prior = 0.5 * hybrid_fim(polar_positions(s, [0.1, 1.2], [5e3, 7e3]), ("AOA", "AOA"), s, noise)
    return P, s, dict(beta=5.0, threats=threats, other_uavs=other, clearance=20.0, fim_prior=prior)


TERMS = ("logdet", "beta", "threats", "intra", "inter", "prior", "all")


def _scene_for(term, rng, noise):
    P, s, full = _busy_scene(rng, noise)
    if term == "all":
        return P, s, full
    if term != "intra":
        P[3] = P[3] + [3e3, -2e3]  # move the close pair apart: intra-team factor ~ exp(-150)
    kw = {
        "logdet": {},
        "beta": {"beta": 8.0},
        "threats": {"threats": full["threats"]},
        "intra": {},
        "inter": {"other_uavs": full["other_uavs"]},
        "prior": {"fim_prior": full["fim_prior"]},
    }[term]
    return P, s, kw


def _central_differences(P, kinds, s, noise, h, kw):
    fd = np.zeros_like(P)
    for j in range(P.shape[0]):
        for a in range(2):
            E = np.zeros_like(P)
            E[j, a] = h
            fd[j, a] = (log_objective(P + E, kinds, s, noise, **kw) - log_objective(P - E, kinds, s, noise, **kw)) / (2 * h)
    return fd


# --------------------------------------------------------------------------- value


@pytest.mark.parametrize("term", TERMS)
def test_value_matches_term_by_term_oracle(term):
    rng = np.random.default_rng(TERMS.index(term))
    noise = paper_noise()
    P, s, kw = _scene_for(term, rng, noise)
    v = log_objective(P, KINDS6, s, noise, **kw)
    assert isinstance(v, float)
    assert v == pytest.approx(log_objective_oracle(P, KINDS6, s, noise, **kw), rel=1e-10, abs=1e-10)


def test_collision_terms_count_every_pair():
    """With rho comparable to the spacing every intra-team pair and every other-team UAV counts."""
    rng = np.random.default_rng(43)
    noise = paper_noise()
    s = np.zeros(2)
    P = polar_positions(s, rng.uniform(-np.pi, np.pi, 5), rng.uniform(2e3, 4e3, 5))
    kinds = ("SC", "AOA", "SC", "TDOA", "TDOA")
    other = polar_positions(s, rng.uniform(-np.pi, np.pi, 3), rng.uniform(2e3, 4e3, 3))
    kw = dict(other_uavs=other, clearance=3e3)
    v = log_objective(P, kinds, s, noise, **kw)
    assert v == pytest.approx(log_objective_oracle(P, kinds, s, noise, **kw), rel=1e-10)
    assert v < log_objective(P, kinds, s, noise, clearance=3e3) - 1.0


def test_soft_terms_have_the_intended_sign():
    """Each penalty lowers the objective; the prior raises it (it is information)."""
    rng = np.random.default_rng(40)
    noise = paper_noise()
    P, s, full = _busy_scene(rng, noise)
    base = log_objective(P, KINDS6, s, noise)
    assert log_objective(P, KINDS6, s, noise, threats=full["threats"]) < base
    assert log_objective(P, KINDS6, s, noise, other_uavs=full["other_uavs"]) < base
    assert log_objective(P, KINDS6, s, noise, clearance=40.0) < base
    assert log_objective(P, KINDS6, s, noise, fim_prior=full["fim_prior"]) > base


def test_value_on_random_teams():
    rng = np.random.default_rng(41)
    for _ in range(15):
        K = int(rng.integers(2, 7))
        P, s = random_scene(rng, K)
        kinds = random_sensors(rng, K, min_measurements=2)
        noise = paper_noise(float(rng.choice(GAMMAS)))
        beta = float(rng.uniform(0, 8))
        got = log_objective(P, kinds, s, noise, beta=beta)
        assert got == pytest.approx(log_objective_oracle(P, kinds, s, noise, beta=beta), rel=1e-9, abs=1e-9)


def test_large_beta_does_not_overflow():
    """r**beta with r = 40 km and beta = 80 is 1e368: the log-sum-exp must keep it finite."""
    rng = np.random.default_rng(42)
    P, s = random_scene(rng, 3, r_min=3e4)
    noise = paper_noise()
    v0 = log_objective(P, ("AOA",) * 3, s, noise)
    v = log_objective(P, ("AOA",) * 3, s, noise, beta=80.0)
    r = np.hypot(*(P - s).T)
    lse = np.log(np.sum(np.exp(80.0 * np.log(r) - 80.0 * np.log(r).max()))) + 80.0 * np.log(r).max()
    assert math.isfinite(v)
    assert v == pytest.approx(v0 + math.log(3) - lse, rel=1e-12)
    assert np.all(np.isfinite(log_objective_gradient(P, ("AOA",) * 3, s, noise, beta=80.0)))


# --------------------------------------------------------------------------- gradient


@pytest.mark.parametrize("term", TERMS)
def test_gradient_matches_central_differences(term):
    rng = np.random.default_rng(100 + TERMS.index(term))
    noise = paper_noise()
    P, s, kw = _scene_for(term, rng, noise)
    g = log_objective_gradient(P, KINDS6, s, noise, **kw)
    assert g.shape == P.shape
    errors = {}
    for h in (1e-2, 1e-1, 1.0):
        errors[h] = np.abs(_central_differences(P, KINDS6, s, noise, h, kw) - g).max()
    scale = np.abs(g).max()
    # truncation error of a central difference ~ h^2 f''' / 6; the busiest term (the 25 m
    # collision pair, rho = 20 m) allows ~1e-3 relative at h = 1 m
    assert errors[1.0] < 2e-3 * scale
    assert errors[1e-2] < 1e-6 * scale


@pytest.mark.parametrize("gamma", GAMMAS)
def test_gradient_matches_central_differences_on_random_teams(gamma):
    rng = np.random.default_rng([200, GAMMAS.index(gamma)])
    noise = paper_noise(gamma)
    for _ in range(4):
        K = int(rng.integers(2, 7))
        P, s = random_scene(rng, K)
        kinds = random_sensors(rng, K, min_measurements=2)
        kw = dict(beta=float(rng.uniform(0, 8)))
        g = log_objective_gradient(P, kinds, s, noise, **kw)
        fd = _central_differences(P, kinds, s, noise, 1.0, kw)
        np.testing.assert_allclose(fd, g, rtol=1e-5, atol=1e-7 * np.abs(g).max())


def test_truncation_error_falls_as_h_squared():
    """An exact gradient leaves only the h^2 truncation error: a 10x smaller step cuts it 100x.

    A gradient with a small error (a dropped term, a wrong factor) would plateau instead.
    """
    rng = np.random.default_rng(300)
    noise = paper_noise()
    P, s, kw = _busy_scene(rng, noise)
    g = log_objective_gradient(P, KINDS6, s, noise, **kw)
    e = [np.abs(_central_differences(P, KINDS6, s, noise, h, kw) - g).max() for h in (1.0, 0.1, 0.01)]
    assert 80 < e[0] / e[1] < 120
    assert 80 < e[1] / e[2] < 120


@pytest.mark.parametrize("kinds", [("AOA", "SC", "SC"), ("TDOA", "TDOA", "AOA"), KINDS6])
def test_taylor_remainder_has_slope_two(kinds):
    rng = np.random.default_rng(400 + len(kinds))
    noise = paper_noise()
    if kinds == KINDS6:
        P, s, kw = _busy_scene(rng, noise)
        hs = np.logspace(-2, 0.5, 11)  # curvature scale here is rho = 20 m
    else:
        P, s = random_scene(rng, len(kinds), r_min=5e3)
        kw = dict(beta=5.0, threats=[(P[0] + [700.0, 0.0], 500.0)])
        hs = np.logspace(-1, 2, 13)
    v = log_objective(P, kinds, s, noise, **kw)
    g = log_objective_gradient(P, kinds, s, noise, **kw)
    d = rng.standard_normal(P.shape)
    d /= np.linalg.norm(d)
    rem = np.array([abs(log_objective(P + h * d, kinds, s, noise, **kw) - v - h * np.sum(g * d)) for h in hs])
    above = rem > 1e4 * np.finfo(float).eps * max(1.0, abs(v))
    assert above.sum() >= 6
    slope = np.polyfit(np.log(hs[above]), np.log(rem[above]), 1)[0]
    assert 1.9 < slope < 2.1
    # and the first-order term really is the gradient: without it the remainder has slope 1
    rem1 = np.array([abs(log_objective(P + h * d, kinds, s, noise, **kw) - v) for h in hs])
    assert np.polyfit(np.log(hs), np.log(rem1), 1)[0] < 1.2


def test_gradient_is_finite_at_collinear_sc_pair():
    """The optimal AOA + SC + SC geometry (alpha = pi) has a finite gradient, matching differences."""
    noise = paper_noise()
    s = np.array([0.0, 0.0])
    P = polar_positions(s, [math.pi / 2, 0.0, math.pi], 10e3)
    kinds = ("AOA", "SC", "SC")
    g = log_objective_gradient(P, kinds, s, noise)
    assert np.all(np.isfinite(g))
    fd = _central_differences(P, kinds, s, noise, 0.5, {})
    np.testing.assert_allclose(fd, g, rtol=1e-5, atol=1e-6 * np.abs(g).max() + 1e-12)


def test_scaled_noise_shifts_log_objective_by_a_constant():
    """sigma * k divides the FIM by k^2: log det drops by 4 log k and the gradient is unchanged."""
    rng = np.random.default_rng(500)
    noise = NoiseModel(sigma_aoa=1e-6, sigma_tdoa=2e-3, sigma_sc=1e-7, gamma=0.5)
    P, s = random_scene(rng, 5)
    kinds = ("AOA", "TDOA", "TDOA", "SC", "SC")
    k = 3.0
    assert log_objective(P, kinds, s, noise.scaled(k)) == pytest.approx(log_objective(P, kinds, s, noise) - 4 * math.log(k), rel=1e-12)
    np.testing.assert_allclose(
        log_objective_gradient(P, kinds, s, noise.scaled(k)), log_objective_gradient(P, kinds, s, noise), rtol=1e-8
    )
