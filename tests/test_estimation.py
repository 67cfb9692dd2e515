"""The hybrid maximum-likelihood estimator (paper eqs. 22-23): batch and incremental."""

import math

import numpy as np
import pytest

from models import Measurement, NoiseModel, hybrid_fim, measure, predict
from planner.estimation import EmitterEstimate, HybridMLE, fisher_information, hybrid_mle

# Section VI of the paper.
NOISE = NoiseModel(sigma_aoa=2 * math.pi * 1e-5 / 180, sigma_tdoa=0.0015, sigma_sc=1e-7)
EMITTER = np.array([1.0e3, -2.0e3])

TEAMS = {
    "AOA": ("AOA", "AOA", "AOA"),
    "TDOA": ("TDOA", "TDOA", "TDOA"),
    "SC": ("SC", "SC", "SC"),
    "SSA": ("SC", "SC", "AOA"),
    "TTA": ("TDOA", "TDOA", "AOA"),
    "ATT": ("AOA", "TDOA", "TDOA"),
}
# One combination per step, cycled: a team under dynamic allocation.
DYNAMIC = [TEAMS["AOA"], TEAMS["TDOA"], TEAMS["SC"], TEAMS["SSA"], TEAMS["ATT"]]


def team_positions(k: int, emitter=EMITTER, radius: float = 20e3) -> np.ndarray:
    """Three UAVs about 120 degrees apart around the emitter, drifting round it with k."""
    phase = np.array([0.3, 2.4, 4.3]) + 0.02 * k
    r = radius * (1.0 - 0.01 * k)
    return emitter + r * np.column_stack([np.cos(phase), np.sin(phase)])


def exact_record(P, kinds, emitter=EMITTER) -> Measurement:
    values, _, _ = predict(P, kinds, emitter, NOISE)
    return Measurement(P, kinds, values)


def kinds_at(team, k):
    return team[k % len(team)] if isinstance(team, list) else team


def crlb(measurements, emitter=EMITTER, noise=NOISE) -> np.ndarray:
    """Inverse summed FIM at the truth, from models.hybrid_fim (not the estimator's code)."""
    F = sum(hybrid_fim(m.uav_positions, m.sensors, emitter, noise) for m in measurements)
    return np.linalg.inv(F)


def offset(rng, lo, hi) -> np.ndarray:
    angle = rng.uniform(0, 2 * np.pi)
    return rng.uniform(lo, hi) * np.array([np.cos(angle), np.sin(angle)])


# --------------------------------------------------------------------------- zero noise


@pytest.mark.parametrize("team", [*TEAMS, "dynamic"])
def test_noise_free_measurements_give_the_truth(team):
    rng = np.random.default_rng(abs(hash(team)) % 2**32)
    kinds = DYNAMIC if team == "dynamic" else TEAMS[team]
    records = [exact_record(team_positions(k), kinds_at(kinds, k)) for k in range(6)]
    for _ in range(3):
        guess = EMITTER + offset(rng, 1e3, 3e3)
        est = hybrid_mle(records, guess, NOISE)
        assert est.success, est.message
        assert np.hypot(*(est.position - EMITTER)) < 1e-6
        assert est.cost < 1e-6


def test_estimate_is_a_frozen_record_of_finite_arrays():
    records = [exact_record(team_positions(k), TEAMS["SSA"]) for k in range(3)]
    est = hybrid_mle(records, EMITTER + [500.0, 500.0], NOISE)
    assert isinstance(est, EmitterEstimate)
    assert est.position.shape == (2,) and est.covariance.shape == (2, 2)
    assert est.iterations >= 1 and isinstance(est.message, str)
    with pytest.raises(AttributeError):
        est.success = False
    with pytest.raises(ValueError):
        est.position[0] = 0.0


# --------------------------------------------------------------------------- Monte Carlo vs CRLB


@pytest.mark.parametrize("team", ["AOA", "TDOA", "SC", "SSA", "dynamic"])
def test_monte_carlo_error_matches_the_crlb(team):
    rng = np.random.default_rng([7, len(team), ord(team[0])])
    kinds = DYNAMIC if team == "dynamic" else TEAMS[team]
    steps = [(team_positions(3 * k), kinds_at(kinds, k)) for k in range(4)]
    bound = crlb([Measurement(P, s, predict(P, s, EMITTER, NOISE)[0]) for P, s in steps])
    runs = 400
    errors = np.zeros((runs, 2))
    for n in range(runs):
        records = [measure(P, s, EMITTER, NOISE, rng) for P, s in steps]
        est = hybrid_mle(records, EMITTER + offset(rng, 100.0, 300.0), NOISE)
        assert est.success, est.message
        errors[n] = est.position - EMITTER
    ratio = math.sqrt(np.mean(np.sum(errors**2, axis=1)) / np.trace(bound))
    assert abs(ratio - 1.0) < 0.10, ratio
    # the reported covariance is the CRLB (covariances at a guess 300 m off change it ~1 %)
    assert np.linalg.norm(est.covariance - bound) < 0.05 * np.linalg.norm(bound)
    # and the estimate is unbiased at this SNR
    assert np.linalg.norm(errors.mean(axis=0)) < 4 * math.sqrt(np.trace(bound) / runs)


def test_fisher_information_is_the_sum_of_hybrid_fims():
    records = [exact_record(team_positions(k), kinds_at(DYNAMIC, k)) for k in range(5)]
    expected = sum(hybrid_fim(m.uav_positions, m.sensors, EMITTER, NOISE) for m in records)
    F = fisher_information(records, EMITTER, NOISE)
    np.testing.assert_allclose(F, expected, rtol=1e-10)
    # covariances evaluated elsewhere change the weights, not the Jacobians
    F_far = fisher_information(records, EMITTER, NOISE, covariance_at=EMITTER + [5e3, 0.0])
    assert not np.allclose(F_far, expected, rtol=1e-3)


# --------------------------------------------------------------------------- wrapped residuals


def test_bearing_near_pi_converges():
    """The emitter due west of the UAVs: measured bearings straddle +-pi."""
    rng = np.random.default_rng(3)
    noise = NOISE.scaled(300.0)
    kinds = TEAMS["AOA"]
    records = []
    for k in range(8):
        P = EMITTER + np.array([[20e3, -5.0], [25e3, 5.0], [30e3, 40.0 * (k - 4)]])
        records.append(measure(P, kinds, EMITTER, noise, rng))
    values = np.concatenate([m.values for m in records])
    assert values.max() > 3.1 and values.min() < -3.1, "the test needs bearings on both sides of pi"
    # a west-east baseline alone is weak across track; anchor it with a northern AOA step
    records.append(measure(EMITTER + np.array([[0.0, 20e3], [4e3, 20e3], [-4e3, 20e3]]), kinds, EMITTER, noise, rng))
    est = hybrid_mle(records, EMITTER + [800.0, 600.0], noise)
    assert est.success, est.message
    error = est.position - EMITTER
    assert error @ np.linalg.solve(crlb(records, noise=noise), error) < 20.0  # chi2(2) tail 5e-5
    assert est.cost < 3 * sum(len(m.values) for m in records)


def test_sc_angle_near_pi_converges():
    """An SC pair on opposite sides of the emitter (its optimal geometry): alpha near +-pi."""
    rng = np.random.default_rng(4)
    noise = NOISE.scaled(100.0)
    records = []
    for k in range(6):
        P = EMITTER + np.array([[-15e3, 2.0 * (k - 3)], [15e3, -3.0 * (k - 2)], [0.0, 15e3]])
        records.append(measure(P, TEAMS["SSA"], EMITTER, noise, rng))
    alphas = np.array([m.values[1] for m in records])  # values: AOA first, then the SC angle
    assert np.all(np.abs(alphas) > 3.1) and alphas.max() > 0 > alphas.min()
    est = hybrid_mle(records, EMITTER + [-700.0, 900.0], noise)
    assert est.success, est.message
    error = est.position - EMITTER
    assert error @ np.linalg.solve(crlb(records, noise=noise), error) < 20.0


# --------------------------------------------------------------------------- incremental


@pytest.mark.parametrize("noise_scale, team", [(1.0, "SSA"), (50.0, "dynamic")])
def test_incremental_equals_batch(noise_scale, team):
    rng = np.random.default_rng([11, int(noise_scale)])
    noise = NOISE.scaled(noise_scale)
    kinds = DYNAMIC if team == "dynamic" else TEAMS[team]
    guess = EMITTER + [1500.0, -1200.0]
    mle = HybridMLE(noise, guess)
    worst = 0.0
    for k in range(200):
        before = mle.position
        P = team_positions(k // 4, radius=25e3) + 50.0 * k
        mle.add(measure(P, kinds_at(kinds, k), EMITTER, noise, rng))
        np.testing.assert_array_equal(mle.covariance_points[-1], before)
        est = mle.update()
        assert est.success, (k, est.message)
        batch = hybrid_mle(mle.measurements, guess, noise, covariance_at=mle.covariance_points)
        assert batch.success, (k, batch.message)
        deviation = np.hypot(*(est.position - batch.position)) / np.hypot(*(batch.position - EMITTER))
        worst = max(worst, deviation)
        assert deviation < 1e-6, (k, deviation)
        np.testing.assert_allclose(est.covariance, batch.covariance, rtol=1e-5)
    assert len(mle) == 200
    # the summary did the work: the records were re-expanded only a few times
    assert mle.relinearizations < 30, mle.relinearizations


def test_taylor_summary_matches_the_exact_cost_and_predicts_its_error():
    """White box: the cubic summary's gradient departs from the exact one by its computed
    fourth-order term, to O(delta / range), and that departure grows as delta^3."""
    rng = np.random.default_rng(21)
    noise = NOISE.scaled(30.0)
    mle = HybridMLE(noise, EMITTER + [50.0, -30.0])
    for k in range(20):
        mle.add(measure(team_positions(k), kinds_at(DYNAMIC, k), EMITTER, noise, rng))
    mle.update()
    summary, exact = mle._summary, mle._exact_evaluator()
    assert summary.count == 20
    direction = np.array([0.6, 0.8])
    gaps = []
    for delta in (3.0, 30.0, 300.0):
        s = summary.point + delta * direction
        full, cubic = exact(s), summary.normal(s)
        gap = -2.0 * (full.b - cubic.b)  # the cost gradient is -2 b
        predicted = summary.gradient_error(s)
        assert np.linalg.norm(gap - predicted) < 5 * delta / summary.min_range * np.linalg.norm(predicted)
        assert np.linalg.norm(full.F - cubic.F) < 10 * (delta / summary.min_range) ** 2 * np.linalg.norm(full.F)
        gaps.append(np.linalg.norm(gap))
    np.testing.assert_allclose(np.diff(np.log10(gaps)), 3.0, atol=0.1)


def test_incremental_summary_is_needed_to_be_exact():
    """Freezing the summary (never re-expanding) breaks the agreement: the check above can fail."""
    rng = np.random.default_rng(12)
    noise = NOISE.scaled(50.0)
    guess = EMITTER + [1500.0, -1200.0]
    mle = HybridMLE(noise, guess, rtol=1e300)
    mle._within_reach = lambda s: True  # white box: accept any summary
    deviations = []
    for k in range(30):
        mle.add(measure(team_positions(k), TEAMS["SSA"], EMITTER, noise, rng))
        mle.update()
        batch = hybrid_mle(mle.measurements, guess, noise, covariance_at=mle.covariance_points)
        deviations.append(np.hypot(*(mle.position - batch.position)) / np.hypot(*(batch.position - EMITTER)))
    assert max(deviations) > 1e-3


def test_incremental_failure_keeps_the_previous_estimate():
    guess = EMITTER + [1e3, 1e3]
    mle = HybridMLE(NOISE, guess)
    # one bearing from one UAV: rank-1 information, no fix
    mle.add(Measurement(team_positions(0)[:1], ("AOA",), [0.1]))
    est = mle.update()
    assert not est.success and "singular" in est.message
    np.testing.assert_array_equal(est.position, guess)
    assert np.all(np.isinf(est.covariance))
    rng = np.random.default_rng(5)
    for k in range(5):
        mle.add(measure(team_positions(k), TEAMS["AOA"], EMITTER, NOISE, rng))
        est = mle.update()
    assert est.success
    previous = mle.position
    mle.add(measure(team_positions(5), TEAMS["AOA"], EMITTER, NOISE, rng))
    mle.max_iter = 0
    est = mle.update()
    assert not est.success
    np.testing.assert_array_equal(est.position, previous)
    np.testing.assert_array_equal(mle.position, previous)
    assert not np.any(np.isnan(est.covariance)) and math.isfinite(est.cost)
    mle.max_iter = 50
    assert mle.update().success


def test_failed_batch_returns_the_guess_and_no_nan():
    guess = EMITTER + [2e3, -1e3]
    records = [exact_record(team_positions(k), TEAMS["TDOA"]) for k in range(3)]
    est = hybrid_mle(records, guess, NOISE, max_iter=1)
    assert not est.success and "max_iter" in est.message
    np.testing.assert_array_equal(est.position, guess)
    assert np.all(np.isfinite(est.covariance))
    single = [Measurement(team_positions(0)[:1], ("AOA",), [0.3])]
    est = hybrid_mle(single, guess, NOISE)
    assert not est.success
    np.testing.assert_array_equal(est.position, guess)
    assert np.all(np.isinf(est.covariance)) and not np.any(np.isnan(est.covariance))


def test_incremental_robust_loss_equals_batch():
    rng = np.random.default_rng(6)
    guess = EMITTER + [300.0, 300.0]
    mle = HybridMLE(NOISE, guess, loss="cauchy")
    for k in range(15):
        mle.add(measure(team_positions(k), TEAMS["SSA"], EMITTER, NOISE, rng))
        est = mle.update()
    batch = hybrid_mle(mle.measurements, guess, NOISE, covariance_at=mle.covariance_points, loss="cauchy")
    assert est.success and batch.success
    assert np.hypot(*(est.position - batch.position)) < 1e-6 * np.hypot(*(batch.position - EMITTER))


# --------------------------------------------------------------------------- robust loss


def test_robust_loss_resists_an_outlier():
    """One bearing 100 sigma off among 120: l2 moves ~12 sigma, Huber ~c = 3 times less than
    100 times the per-sigma pull (about 0.35 sigma), Cauchy hardly at all."""
    rng = np.random.default_rng(8)
    kinds = TEAMS["AOA"]
    steps = [team_positions(k) for k in range(40)]
    records = [measure(P, kinds, EMITTER, NOISE, rng) for P in steps]
    guess = EMITTER + [200.0, -150.0]
    clean = hybrid_mle(records, guess, NOISE)
    info = np.linalg.inv(clean.covariance)

    def shift(a, b=clean):  # in standard deviations of the clean estimate
        d = a.position - b.position
        return math.sqrt(d @ info @ d)

    _, cov, _ = predict(steps[20], kinds, EMITTER, NOISE)
    bad = records[20].values.copy()
    bad[0] += 100 * math.sqrt(cov[0, 0])
    corrupt = records[:20] + [Measurement(steps[20], kinds, bad)] + records[21:]
    plain = hybrid_mle(corrupt, guess, NOISE)
    assert plain.success and shift(plain) > 5.0
    huber = hybrid_mle(corrupt, guess, NOISE, loss="huber")
    assert huber.success and shift(huber) < 0.6
    cauchy_clean = hybrid_mle(records, guess, NOISE, loss="cauchy")
    cauchy = hybrid_mle(corrupt, guess, NOISE, loss="cauchy")
    assert cauchy.success and shift(cauchy, cauchy_clean) < 0.1
    # on clean data the robust estimates stay close to the maximum-likelihood one
    assert shift(hybrid_mle(records, guess, NOISE, loss="huber")) < 0.1
    assert shift(cauchy_clean) < 0.5


# --------------------------------------------------------------------------- validation


def _records():
    return [exact_record(team_positions(k), TEAMS["SSA"]) for k in range(2)]


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(measurements=[]), ValueError, "measurements"),
        (dict(measurements=[object()]), TypeError, r"measurements\[0\]"),
        (dict(measurements=None), TypeError, "measurements"),
        (dict(initial_guess=[1.0, 2.0, 3.0]), ValueError, "initial_guess"),
        (dict(initial_guess=[np.nan, 0.0]), ValueError, "initial_guess"),
        (dict(initial_guess="far"), TypeError, "initial_guess"),
        (dict(noise=None), TypeError, "noise"),
        (dict(loss="l1"), ValueError, "loss"),
        (dict(loss_scale=-1.0), ValueError, "loss_scale"),
        (dict(max_iter=-1), ValueError, "max_iter"),
        (dict(max_iter=2.5), TypeError, "max_iter"),
        (dict(xtol=0.0), ValueError, "xtol"),
        (dict(covariance_at=np.zeros((3, 2))), ValueError, "covariance_at"),
        (dict(covariance_at=[np.inf, 0.0]), ValueError, "covariance_at"),
    ],
)
def test_hybrid_mle_rejects_bad_input(kwargs, error, match):
    args = dict(measurements=_records(), initial_guess=EMITTER + 100.0, noise=NOISE)
    args.update(kwargs)
    with pytest.raises(error, match=match):
        hybrid_mle(args.pop("measurements"), args.pop("initial_guess"), args.pop("noise"), **args)


def test_covariance_point_on_a_uav_is_rejected():
    records = _records()
    uav = records[1].uav_positions[0]
    with pytest.raises(ValueError, match="initial_guess"):
        hybrid_mle(records, uav, NOISE)
    with pytest.raises(ValueError, match="covariance_at"):
        hybrid_mle(records, EMITTER, NOISE, covariance_at=[EMITTER, uav])
    with pytest.raises(ValueError, match="emitter"):
        fisher_information(records, uav, NOISE)


def test_incremental_rejects_bad_input():
    with pytest.raises(TypeError, match="noise"):
        HybridMLE("paper", EMITTER)
    with pytest.raises(ValueError, match="initial_guess"):
        HybridMLE(NOISE, [0.0])
    with pytest.raises(ValueError, match="rtol"):
        HybridMLE(NOISE, EMITTER, rtol=-1.0)
    with pytest.raises(ValueError, match="loss"):
        HybridMLE(NOISE, EMITTER, loss="tukey")
    mle = HybridMLE(NOISE, EMITTER + 100.0)
    with pytest.raises(TypeError, match="measurement"):
        mle.add([1.0, 2.0])
    with pytest.raises(ValueError, match="covariance_at"):
        mle.add(_records()[0], covariance_at=[1.0, 2.0, 3.0])
    est = mle.update()  # nothing stored yet: a failure, not an exception
    assert not est.success and est.message == "no measurements"
    assert len(mle) == 0
