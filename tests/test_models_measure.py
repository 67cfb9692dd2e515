"""Simulated measurements and the noise-free measurement model (``measure``, ``predict``)."""

import math

import numpy as np
import pytest

from models import Measurement, hybrid_fim, measure, predict, wrap_angle
from oracles import (
    GAMMAS,
    explicit_model,
    paper_noise,
    polar_positions,
    random_scene,
    random_sensors,
    rel_err,
    wrap,
)

# --------------------------------------------------------------------------- predict


@pytest.mark.parametrize("gamma", GAMMAS)
def test_predict_matches_explicit_model(gamma):
    rng = np.random.default_rng([1, GAMMAS.index(gamma)])
    noise = paper_noise(gamma)
    for _ in range(15):
        K = int(rng.integers(2, 7))
        P, s = random_scene(rng, K)
        kinds = random_sensors(rng, K)
        values, cov, jac = predict(P, kinds, s, noise)
        ref_values, ref_cov, ref_jac = explicit_model(P, kinds, s, noise)
        assert values.shape == ref_values.shape
        # angles agree modulo 2 pi; ranges to round-off of 40 km
        kinds_of_values = Measurement(P, kinds, values).kinds
        angle = np.array([k != "TDOA" for k in kinds_of_values])
        np.testing.assert_allclose(wrap(values[angle] - ref_values[angle]), 0.0, atol=1e-12)
        np.testing.assert_allclose(values[~angle], ref_values[~angle], rtol=1e-12, atol=1e-8)
        assert rel_err(cov, ref_cov) < 1e-12
        assert rel_err(jac, ref_jac) < 1e-10


def test_predict_jacobian_matches_differences_in_emitter():
    rng = np.random.default_rng(2)
    noise = paper_noise()
    kinds = ("SC", "AOA", "TDOA", "SC", "TDOA", "SC")
    P, s = random_scene(rng, len(kinds))
    values, _, jac = predict(P, kinds, s, noise)
    h = 0.5  # m
    fd = np.column_stack(
        [
            np.where(
                Measurement(P, kinds, values).angle_mask,
                wrap(predict(P, kinds, s + e, noise)[0] - predict(P, kinds, s - e, noise)[0]),
                predict(P, kinds, s + e, noise)[0] - predict(P, kinds, s - e, noise)[0],
            )
            / (2 * h)
            for e in (np.array([h, 0.0]), np.array([0.0, h]))
        ]
    )
    np.testing.assert_allclose(fd, jac, rtol=1e-6, atol=1e-12)


def test_predict_information_equals_hybrid_fim():
    rng = np.random.default_rng(3)
    for _ in range(10):
        K = int(rng.integers(2, 7))
        P, s = random_scene(rng, K)
        kinds = random_sensors(rng, K)
        noise = paper_noise(float(rng.choice(GAMMAS)))
        _, cov, jac = predict(P, kinds, s, noise)
        assert rel_err(jac.T @ np.linalg.solve(cov, jac), hybrid_fim(P, kinds, s, noise)) < 1e-9


def test_predict_values_are_in_block_order_and_wrapped():
    """AOA, then TDOA differences to the first TDOA UAV in team order, then SC angles."""
    s = np.array([0.0, 0.0])
    P = polar_positions(s, np.radians([0.0, 90.0, 170.0, -170.0, 45.0]), [5e3, 7e3, 9e3, 11e3, 13e3])
    kinds = ("SC", "TDOA", "SC", "AOA", "TDOA")
    values, cov, _ = predict(P, kinds, s, paper_noise())
    # AOA UAV at bearing -170 deg from the emitter: the LOS s - p points at +10 deg
    # TDOA: r(13 km) - r(7 km); SC: wrap(theta(9 km UAV) - theta(5 km UAV)) with bearings
    # (LOS) 180 and -10 deg: wrap(-190 deg) = +170 deg
    np.testing.assert_allclose(values, [math.radians(10.0), 6e3, math.radians(170.0)], rtol=1e-12)
    assert cov.shape == (3, 3)
    assert cov[0, 1] == cov[0, 2] == cov[1, 2] == 0.0  # blocks are independent


# --------------------------------------------------------------------------- measure


def test_measure_returns_a_measurement_record():
    rng = np.random.default_rng(4)
    P, s = random_scene(rng, 5)
    kinds = ("TDOA", "SC", "AOA", "SC", "TDOA")
    m = measure(P, kinds, s, paper_noise(), np.random.default_rng(0))
    assert isinstance(m, Measurement)
    np.testing.assert_array_equal(m.uav_positions, P)
    assert m.sensors == kinds
    assert m.kinds == ("AOA", "TDOA", "SC")
    np.testing.assert_array_equal(m.angle_mask, [True, False, True])
    assert m.values.shape == (3,)
    with pytest.raises(ValueError):
        m.values[0] = 0.0  # read-only record


def test_measure_is_reproducible_and_noisy():
    rng = np.random.default_rng(5)
    P, s = random_scene(rng, 4)
    kinds = ("AOA", "AOA", "SC", "SC")
    noise = paper_noise()
    a = measure(P, kinds, s, noise, np.random.default_rng(7)).values
    b = measure(P, kinds, s, noise, np.random.default_rng(7)).values
    c = measure(P, kinds, s, noise, np.random.default_rng(8)).values
    np.testing.assert_array_equal(a, b)
    assert np.all(a != c)


def test_measure_with_vanishing_noise_returns_predicted_values():
    rng = np.random.default_rng(6)
    P, s = random_scene(rng, 6)
    kinds = ("SC", "TDOA", "AOA", "SC", "TDOA", "TDOA")
    noise = paper_noise().scaled(1e-9)
    values = predict(P, kinds, s, noise)[0]
    m = measure(P, kinds, s, noise, np.random.default_rng(0))
    np.testing.assert_allclose(m.values, values, rtol=1e-9, atol=1e-12)


def _whitened_residuals(P, kinds, s, noise, n_draws, seed):
    rng = np.random.default_rng(seed)
    values, cov, _ = predict(P, kinds, s, noise)
    X = np.array([measure(P, kinds, s, noise, rng).values for _ in range(n_draws)])
    resid = X - values
    mask = Measurement(P, kinds, values).angle_mask
    resid[:, mask] = wrap(resid[:, mask])
    L = np.linalg.cholesky(cov)
    return np.linalg.solve(L, resid.T).T, X, cov


MC_DRAWS = 3000
# whitened residuals z ~ N(0, I): a sample mean has sd 1/sqrt(N), a sample covariance entry
# (known mean) sd sqrt(2/N) on the diagonal and 1/sqrt(N) off it; allow 5 sd (seeded)
MEAN_TOL = 5 / math.sqrt(MC_DRAWS)
COV_TOL = 5 * math.sqrt(2 / MC_DRAWS)


@pytest.mark.parametrize(
    "kinds, gamma",
    [
        (("TDOA",) * 4, 0.8),
        (("SC",) * 4, 0.8),
        (("SC",) * 4, 0.0),
        (("TDOA", "SC", "AOA", "TDOA", "SC", "TDOA", "SC"), 1.5),
    ],
)
def test_monte_carlo_covariance_and_mean_match_predict(kinds, gamma):
    scene_rng = np.random.default_rng(len(kinds) * 10 + int(10 * gamma))
    P, s = random_scene(scene_rng, len(kinds), r_max=2e4)
    noise = paper_noise(gamma)
    z, X, cov = _whitened_residuals(P, kinds, s, noise, MC_DRAWS, seed=99)
    assert np.abs(z.mean(axis=0)).max() < MEAN_TOL
    C = z.T @ z / MC_DRAWS
    assert np.abs(C - np.eye(z.shape[1])).max() < COV_TOL
    # the mean squared whitened residual pools N m chi-square(1) terms: sd sqrt(2 / (N m)),
    # tight enough to catch a 5 % error in every noise sd (10 % in variance)
    m = z.shape[1]
    assert abs(np.trace(C) / m - 1) < 5 * math.sqrt(2 / (MC_DRAWS * m))
    # the correlated blocks really are correlated (about -0.5 for SC and +0.5 for TDOA at
    # similar ranges) and the sample sees it: a diagonal model would fail the check above
    corr = cov / np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    sample_corr = np.corrcoef(X.T) if X.shape[1] > 1 else np.ones((1, 1))
    off = ~np.eye(len(cov), dtype=bool)
    assert np.abs(corr[off]).max() > 0.2
    np.testing.assert_allclose(sample_corr[off], corr[off], atol=5 / math.sqrt(MC_DRAWS))


def test_monte_carlo_wraps_angles_at_pi():
    """An AOA bearing and an SC angle sitting at pi: draws straddle the cut and are wrapped."""
    s = np.array([0.0, 0.0])
    # AOA UAV due east of the emitter: LOS bearing pi. SC pair on opposite sides: alpha = pi.
    P = np.array([[10e3, 0.0], [0.0, 8e3], [0.0, -8e3]])
    kinds = ("AOA", "SC", "SC")
    noise = paper_noise()
    z, X, _ = _whitened_residuals(P, kinds, s, noise, 1000, seed=3)
    assert np.all(X > -math.pi) and np.all(X <= math.pi)
    for col in range(2):
        assert np.any(X[:, col] > 3.0) and np.any(X[:, col] < -3.0)
    assert np.abs(z.mean(axis=0)).max() < 5 / math.sqrt(1000)
    assert np.abs(z.T @ z / 1000 - np.eye(2)).max() < 5 * math.sqrt(2 / 1000)


def test_wrap_angle():
    x = np.array([-3 * math.pi, -math.pi, -0.5, 0.0, math.pi, 3 * math.pi + 0.25, 7.0])
    np.testing.assert_allclose(wrap_angle(x), [math.pi, math.pi, -0.5, 0.0, math.pi, -math.pi + 0.25, 7.0 - 2 * math.pi], atol=1e-15)


# --------------------------------------------------------------------------- Measurement validation


def test_measurement_rejects_bad_values():
    P = np.array([[1e3, 0.0], [0.0, 2e3]])
    with pytest.raises(ValueError, match="values must have shape"):
        Measurement(P, ("AOA", "AOA"), [0.1])
    with pytest.raises(ValueError, match="values must be finite"):
        Measurement(P, ("AOA", "AOA"), [0.1, np.nan])
    with pytest.raises(ValueError, match="single TDOA"):
        Measurement(P, ("AOA", "TDOA"), [0.1])


def test_the_closed_loops_unchecked_record_is_the_constructors():
    """``Measurement._checked`` (the closed loop's, for inputs it has checked) builds the same record, copied and read-only."""
    P = np.array([[1e3, 0.0], [0.0, 2e3], [-1.5e3, 4e2]])
    z = np.array([0.3, -0.2, 12.5])
    kinds = ("AOA", "TDOA", "TDOA")
    made, fast = Measurement(P, kinds, z[: 2]), Measurement._checked(P, kinds, z[:2])
    assert type(fast) is Measurement and fast.sensors == made.sensors and fast.kinds == made.kinds
    for a, b in ((fast.uav_positions, made.uav_positions), (fast.values, made.values)):
        assert a.dtype == b.dtype == float and a.shape == b.shape and not a.flags.writeable
        np.testing.assert_array_equal(a, b)
    P[0, 0], z[0] = 7.0, 7.0  # the caller's arrays are copied, not kept
    assert fast.uav_positions[0, 0] == 1e3 and fast.values[0] == 0.3
