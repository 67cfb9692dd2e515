"""Every validation branch of the public ``models`` functions, and singular geometries.

Bad input is an exception naming the argument; a singular geometry is never NaN: the
objective is ``-inf`` and its gradient refuses with a reason.
"""

import math
import warnings

import numpy as np
import pytest

from models import NoiseModel, hybrid_fim, log_objective, log_objective_gradient, measure, predict
from oracles import PAPER_SIGMAS, paper_noise, polar_positions

S = np.array([100.0, -50.0])
P3 = polar_positions(S, [0.3, 1.5, 2.9], [8e3, 1e4, 3e4])
AAA = ("AOA", "AOA", "AOA")
NOISE = paper_noise()


def _all_entry_points(P, sensors, s, noise=NOISE):
    """Call each public function; yields a zero-argument callable per entry point."""
    yield lambda: hybrid_fim(P, sensors, s, noise)
    yield lambda: log_objective(P, sensors, s, noise)
    yield lambda: log_objective_gradient(P, sensors, s, noise)
    yield lambda: predict(P, sensors, s, noise)
    yield lambda: measure(P, sensors, s, noise, np.random.default_rng(0))


def _nan_at(P, j, a, value=np.nan):
    Q = np.array(P, dtype=float)
    Q[j, a] = value
    return Q


BAD_INPUTS = [
    # (uav_positions, sensors, emitter, exception, match)
    (P3, ("AOA", "RADAR", "AOA"), S, ValueError, r"sensors\[1\] must be one of \('AOA', 'TDOA', 'SC'\), got 'RADAR'"),
    (P3, ("AOA", 3, "AOA"), S, ValueError, r"sensors\[1\] must be one of"),
    (P3, "AOA", S, TypeError, r"sensors must be a sequence"),
    (P3, None, S, TypeError, r"sensors must be a sequence"),
    (P3, ("AOA", "AOA"), S, ValueError, r"sensors must name one sensor kind per UAV \(3\), got 2"),
    (P3[0], ("AOA",), S, ValueError, r"uav_positions must have shape \(n, 2\), got shape \(2,\)"),
    (np.zeros((3, 3)) + 1e4, AAA, S, ValueError, r"uav_positions must have shape \(n, 2\), got shape \(3, 3\)"),
    (np.zeros((0, 2)), (), S, ValueError, r"uav_positions must hold at least one point"),
    ([["a", "b"]] * 3, AAA, S, TypeError, r"uav_positions must be an \(n, 2\) array"),
    (P3, AAA, [0.0, 0.0, 0.0], ValueError, r"emitter must have shape \(2,\), got shape \(3,\)"),
    (P3, AAA, "xy", TypeError, r"emitter must be a point"),
    (_nan_at(P3, 1, 0), AAA, S, ValueError, r"uav_positions must be finite, got nan at index \(1, 0\)"),
    (_nan_at(P3, 2, 1, np.inf), AAA, S, ValueError, r"uav_positions must be finite, got inf at index \(2, 1\)"),
    (P3, AAA, [np.nan, 0.0], ValueError, r"emitter must be finite"),
    (P3, AAA, [0.0, -np.inf], ValueError, r"emitter must be finite"),
    (np.vstack([P3[:2], S]), AAA, S, ValueError, r"uav_positions\[2\] = .* coincides with the emitter"),
    (P3, ("AOA", "TDOA", "AOA"), S, ValueError, r"single TDOA UAV measures nothing \(TDOA needs at least 2 UAVs\)"),
    (P3, ("SC", "AOA", "AOA"), S, ValueError, r"single SC UAV measures nothing \(SC needs at least 2 UAVs\)"),
    (P3[:1], ("TDOA",), S, ValueError, r"single TDOA UAV"),
    (P3[:1], ("SC",), S, ValueError, r"single SC UAV"),
]


@pytest.mark.parametrize("P, sensors, s, exc, match", BAD_INPUTS)
def test_bad_input_is_refused_by_every_entry_point(P, sensors, s, exc, match):
    for call in _all_entry_points(P, sensors, s):
        with pytest.raises(exc, match=match):
            call()


def test_noise_must_be_a_noise_model():
    for call in _all_entry_points(P3, AAA, S, noise={"sigma_aoa": 1e-6}):
        with pytest.raises(TypeError, match="noise must be a NoiseModel, got dict"):
            call()


def test_rng_must_be_a_generator():
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator, got int"):
        measure(P3, AAA, S, NOISE, 42)


@pytest.mark.parametrize(
    "field, value, exc, match",
    [
        ("sigma_aoa", 0.0, ValueError, r"sigma_aoa must be > 0, got 0.0"),
        ("sigma_aoa", -1e-6, ValueError, r"sigma_aoa must be > 0"),
        ("sigma_tdoa", -0.0015, ValueError, r"sigma_tdoa must be > 0, got -0.0015"),
        ("sigma_tdoa", np.inf, ValueError, r"sigma_tdoa must be finite"),
        ("sigma_sc", 0, ValueError, r"sigma_sc must be > 0"),
        ("sigma_sc", np.nan, ValueError, r"sigma_sc must be finite"),
        ("sigma_sc", "1e-7", TypeError, r"sigma_sc must be a real number"),
        ("gamma", 2.0, ValueError, r"gamma must satisfy 0 <= gamma < 2, got 2.0"),
        ("gamma", -0.1, ValueError, r"gamma must satisfy 0 <= gamma < 2, got -0.1"),
        ("gamma", np.nan, ValueError, r"gamma must be finite"),
        ("gamma", True, TypeError, r"gamma must be a real number, got bool"),
        ("scan_rate", 0.0, ValueError, r"scan_rate must be > 0, got 0.0"),
        ("scan_rate", -math.pi, ValueError, r"scan_rate must be > 0"),
        ("scan_rate", None, TypeError, r"scan_rate must be a real number"),
    ],
)
def test_bad_noise_model_fields(field, value, exc, match):
    kwargs = dict(PAPER_SIGMAS, gamma=0.8, scan_rate=math.pi)
    kwargs[field] = value
    with pytest.raises(exc, match=match):
        NoiseModel(**kwargs)


def test_noise_model_accepts_the_edges_and_is_frozen():
    noise = NoiseModel(**PAPER_SIGMAS, gamma=0, scan_rate=1)
    assert noise.gamma == 0.0 and isinstance(noise.gamma, float)
    assert NoiseModel(**PAPER_SIGMAS, gamma=1.999).gamma == 1.999
    with pytest.raises(AttributeError):
        noise.gamma = 1.0
    with pytest.raises(ValueError, match="factor must be > 0"):
        noise.scaled(0.0)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(fim_prior=np.eye(3)), ValueError, r"fim_prior must have shape \(2, 2\), got shape \(3, 3\)"),
        (dict(fim_prior=[1.0, 0.0]), ValueError, r"fim_prior must have shape \(2, 2\)"),
        (dict(fim_prior=[[1.0, 2.0], [0.0, 1.0]]), ValueError, r"fim_prior must be symmetric"),
        (dict(fim_prior=[[1.0, 0.0], [0.0, -1.0]]), ValueError, r"fim_prior must be positive semi-definite"),
        (dict(fim_prior=[[1.0, 0.0], [0.0, np.nan]]), ValueError, r"fim_prior must be finite"),
        (dict(beta=-1.0), ValueError, r"beta must be >= 0, got -1.0"),
        (dict(beta=np.nan), ValueError, r"beta must be finite"),
        (dict(clearance=0.0), ValueError, r"clearance must be > 0, got 0.0"),
        (dict(threats=[((0.0, 0.0), 0.0)]), ValueError, r"threats\[0\] kappa must be > 0"),
        (dict(threats=[((0.0, 0.0), 500.0), ((0.0, 0.0, 1.0), 500.0)]), ValueError, r"threats\[1\] center must have shape \(2,\)"),
        (dict(threats=[(0.0, 0.0, 500.0)]), TypeError, r"threats\[0\] must be a \(center_xy, kappa\) pair"),
        (dict(threats=[((np.nan, 0.0), 500.0)]), ValueError, r"threats\[0\] center must be finite"),
        (dict(other_uavs=[1.0, 2.0, 3.0]), ValueError, r"other_uavs must have shape \(n, 2\)"),
        (dict(other_uavs=[[1.0, np.inf]]), ValueError, r"other_uavs must be finite"),
    ],
)
def test_bad_objective_options(kwargs, exc, match):
    for fn in (log_objective, log_objective_gradient):
        with pytest.raises(exc, match=match):
            fn(P3, AAA, S, NOISE, **kwargs)


def test_objective_accepts_empty_options_and_threat_objects():
    class Threat:
        center = (5e3, 5e3)
        kappa = 500.0

    v = log_objective(P3, AAA, S, NOISE, threats=[Threat()], other_uavs=np.zeros((0, 2)), fim_prior=np.zeros((2, 2)))
    assert v == log_objective(P3, AAA, S, NOISE, threats=[((5e3, 5e3), 500.0)])
    assert v < log_objective(P3, AAA, S, NOISE)


# --------------------------------------------------------------------------- singular geometries

SINGULAR = {
    "single AOA": (polar_positions(S, [0.4], [9e3]), ("AOA",)),
    "AOA collinear, same side": (polar_positions(S, [0.4, 0.4, 0.4], [5e3, 9e3, 3e4]), AAA),
    "AOA collinear, both sides": (polar_positions(S, [0.4, 0.4 + math.pi, 0.4], [5e3, 9e3, 3e4]), AAA),
    "AOA collinear, axis-aligned": (np.array([[S[0] + 5e3, S[1]], [S[0] - 7e3, S[1]]]), ("AOA", "AOA")),
    "TDOA pair": (polar_positions(S, [0.4, 2.0], [5e3, 9e3]), ("TDOA", "TDOA")),
    "SC pair": (polar_positions(S, [0.4, 2.0], [5e3, 9e3]), ("SC", "SC")),
    "AOA + TDOA pair, AOA at 90 deg": (polar_positions(S, [0.4 + math.pi / 2, 0.4, 0.4 + math.pi], 1e4), ("AOA", "TDOA", "TDOA")),
}


@pytest.mark.parametrize("case", list(SINGULAR))
def test_singular_geometry_gives_minus_inf_never_nan(case):
    P, kinds = SINGULAR[case]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        F = hybrid_fim(P, kinds, S, NOISE)
        assert np.all(np.isfinite(F))
        eig = np.linalg.eigvalsh(F)
        assert abs(eig.min()) <= 1e-12 * eig.max()
        assert log_objective(P, kinds, S, NOISE) == -math.inf
        assert log_objective(P, kinds, S, NOISE, beta=5.0, threats=[((3e4, 3e4), 500.0)]) == -math.inf
        with pytest.raises(ValueError, match=r"singular .* log det is -inf and has no gradient"):
            log_objective_gradient(P, kinds, S, NOISE)
        # a prior makes the information regular again
        prior = 1e-3 * np.trace(F) * np.eye(2)
        assert math.isfinite(log_objective(P, kinds, S, NOISE, fim_prior=prior))
        assert np.all(np.isfinite(log_objective_gradient(P, kinds, S, NOISE, fim_prior=prior)))


def test_nearly_singular_geometry_is_still_regular():
    """A 0.01 degree spread is ill-conditioned but not singular: the objective stays finite."""
    P = polar_positions(S, np.radians([20.0, 20.01]), [5e3, 9e3])
    v = log_objective(P, ("AOA", "AOA"), S, NOISE)
    assert math.isfinite(v)
    assert np.all(np.isfinite(log_objective_gradient(P, ("AOA", "AOA"), S, NOISE)))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(threats=[(P3[1], 500.0)]),
        dict(other_uavs=[P3[2]]),
    ],
)
def test_uav_on_a_threat_or_another_uav_gives_minus_inf(kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert log_objective(P3, AAA, S, NOISE, **kwargs) == -math.inf
        with pytest.raises(ValueError, match="sits on a threat centre or on another UAV"):
            log_objective_gradient(P3, AAA, S, NOISE, **kwargs)


def test_two_team_uavs_in_one_place_give_minus_inf():
    P = np.vstack([P3[:2], P3[1]])
    assert log_objective(P, AAA, S, NOISE) == -math.inf
    with pytest.raises(ValueError, match="sits on a threat centre or on another UAV"):
        log_objective_gradient(P, AAA, S, NOISE)
