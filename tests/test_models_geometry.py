"""Geometric properties of the hybrid FIM and the optimal geometries of docs/paper-notes.md.

The optimal geometries are found by maximising ``log_objective`` over the UAVs' bearings at
one common range, with the models' own exact gradient (chain rule to the bearings).
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq, minimize

from models import hybrid_fim, log_objective, log_objective_gradient
from oracles import (
    GAMMAS,
    paper_noise,
    polar_positions,
    random_scene,
    random_sensors,
    rel_err,
    rotation,
)

# --------------------------------------------------------------------------- properties


def _random_cases(seed, n, *, min_measurements=1):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        K = int(rng.integers(2, 7))
        P, s = random_scene(rng, K)
        yield rng, P, random_sensors(rng, K, min_measurements=min_measurements), s, paper_noise(float(rng.choice(GAMMAS)))


def test_fim_is_symmetric_positive_semidefinite():
    for _, P, kinds, s, noise in _random_cases(1, 60):
        F = hybrid_fim(P, kinds, s, noise)
        assert F.shape == (2, 2)
        assert np.all(np.isfinite(F))
        assert F[0, 1] == F[1, 0]
        eig = np.linalg.eigvalsh(F)
        assert eig.min() >= -1e-12 * eig.max()
        assert eig.max() > 0


@pytest.mark.parametrize("kinds", [("AOA",), ("TDOA", "TDOA"), ("SC", "SC")])
def test_one_measurement_gives_rank_one(kinds):
    rng = np.random.default_rng(2)
    for gamma in GAMMAS:
        P, s = random_scene(rng, len(kinds))
        eig = np.linalg.eigvalsh(hybrid_fim(P, kinds, s, paper_noise(gamma)))
        assert eig.max() > 0
        assert abs(eig.min()) < 1e-12 * eig.max()


def test_one_aoa_rank_one_along_the_bearing_gradient():
    s = np.array([500.0, -300.0])
    P = polar_positions(s, [0.7], [12e3])
    noise = paper_noise()
    F = hybrid_fim(P, ("AOA",), s, noise)
    # the information direction is perpendicular to the line of sight
    los = (s - P[0]) / np.linalg.norm(s - P[0])
    assert abs(los @ F @ los) < 1e-12 * np.trace(F)
    assert np.trace(F) == pytest.approx(1 / (noise.sigma_aoa**2 * 12e3**noise.gamma * 12e3**2), rel=1e-12)


@pytest.mark.parametrize("k", [1e-3, 0.5, 3.0, 1e4])
def test_scaling_sigma_by_k_divides_fim_by_k_squared(k):
    for _, P, kinds, s, noise in _random_cases(3, 15):
        assert rel_err(hybrid_fim(P, kinds, s, noise.scaled(k)), hybrid_fim(P, kinds, s, noise) / k**2) < 1e-12


def test_translating_the_scene_changes_nothing():
    for rng, P, kinds, s, noise in _random_cases(4, 30):
        t = rng.uniform(-1e5, 1e5, 2)
        assert rel_err(hybrid_fim(P + t, kinds, s + t, noise), hybrid_fim(P, kinds, s, noise)) < 1e-9


def test_rotating_the_scene_rotates_the_fim():
    for rng, P, kinds, s, noise in _random_cases(5, 30):
        R = rotation(rng.uniform(-np.pi, np.pi))
        F = hybrid_fim(P, kinds, s, noise)
        assert rel_err(hybrid_fim(P @ R.T, kinds, R @ s, noise), R @ F @ R.T) < 1e-9


@pytest.mark.parametrize("kind, extra_power", [("AOA", 2), ("SC", 2), ("TDOA", 0)])
def test_scaling_ranges_scales_fim_by_power_of_gamma(kind, extra_power):
    """Every range times c: variances scale by c^gamma; g_j (AOA, SC) by 1/c, u_j (TDOA) not at all."""
    rng = np.random.default_rng(6)
    for gamma in GAMMAS:
        noise = paper_noise(gamma)
        for K in (2, 4, 6):
            P, s = random_scene(rng, K)
            c = rng.uniform(0.2, 3.0)
            F = hybrid_fim(P, (kind,) * K, s, noise)
            assert rel_err(hybrid_fim(s + c * (P - s), (kind,) * K, s, noise), F * c ** -(extra_power + gamma)) < 1e-9


def test_adding_a_uav_never_lowers_information():
    """Adding a measurement adds information in the Loewner order: det never drops.

    An AOA UAV can always be added; a TDOA or SC UAV joins a kind already in the team (it
    adds one range difference or one angle), anywhere in the team order.
    """
    for rng, P, kinds, s, noise in _random_cases(7, 60):
        candidates = ["AOA"] + [k for k in ("TDOA", "SC") if k in kinds]
        new_kind = str(rng.choice(candidates))
        where = int(rng.integers(0, len(kinds) + 1))
        p_new = polar_positions(s, [rng.uniform(-np.pi, np.pi)], [rng.uniform(1e3, 4e4)])
        P2 = np.insert(P, where, p_new[0], axis=0)
        kinds2 = kinds[:where] + (new_kind,) + kinds[where:]
        F, F2 = hybrid_fim(P, kinds, s, noise), hybrid_fim(P2, kinds2, s, noise)
        assert np.linalg.eigvalsh(F2 - F).min() >= -1e-9 * np.abs(F).max()
        assert np.linalg.det(F2) >= np.linalg.det(F) - 1e-12 * np.abs(F).max() ** 2
        assert np.trace(F2) > np.trace(F)


# --------------------------------------------------------------------------- optimal geometries

RANGE = 10e3
EMITTER = np.array([300.0, -200.0])
N_STARTS = 8


def _bearings_objective(kinds, noise, clearance=20.0):
    """``-log_objective`` and its gradient in the bearings of UAVs 2..K (UAV 1 fixed at 0 rad)."""

    def f(free):
        phi = np.concatenate([[0.0], free])
        P = polar_positions(EMITTER, phi, RANGE)
        v = log_objective(P, kinds, EMITTER, noise, clearance=clearance)
        g = log_objective_gradient(P, kinds, EMITTER, noise, clearance=clearance)
        # p_j = s + R [cos phi_j, sin phi_j]  =>  d v / d phi_j = R (-sin phi_j, cos phi_j) . g_j
        dphi = RANGE * (-np.sin(phi) * g[:, 0] + np.cos(phi) * g[:, 1])
        return -v, -dphi[1:]

    return f


def _optimise(kinds, noise, seed, clearance=20.0):
    """Maxima of log_objective from seeded random starts.

    Returns the best value and the bearings (deg, in [0, 360)) of every start that reached it.
    Some teams have poorer local maxima too (AOA + SC + SC: an SC pair 90 degrees apart with
    the AOA UAV tucked beside one of them, det 4x lower), so only the best starts are
    checked, and most starts must reach the best.
    """
    rng = np.random.default_rng(seed)
    f = _bearings_objective(kinds, noise, clearance)
    found = []
    for _ in range(N_STARTS):
        res = minimize(f, rng.uniform(-np.pi, np.pi, len(kinds) - 1), jac=True, method="BFGS", options={"gtol": 1e-8})
        assert np.linalg.norm(res.jac) < 1e-6, res.message
        found.append((np.degrees(np.concatenate([[0.0], res.x])) % 360.0, -res.fun))
    best = max(v for _, v in found)
    top = [phi for phi, v in found if v > best - 1e-8]
    assert len(top) >= N_STARTS // 2
    return best, top


def _separation(a, b, period=360.0):
    """Smallest angular distance between bearings in degrees, modulo ``period``."""
    d = (a - b) % period
    return min(d, period - d)


def _sorted_gaps(bearings_deg):
    b = np.sort(np.asarray(bearings_deg) % 360.0)
    return np.diff(np.concatenate([b, [b[0] + 360.0]]))


def _aoa_unit_info(noise):
    """1 / (var r^2) of one AOA UAV at RANGE."""
    return 1.0 / (noise.sigma_aoa**2 * RANGE**noise.gamma * RANGE**2)


def _sc_weight(noise):
    """w = 1 / (omega^2 var) of one SC UAV at RANGE."""
    return 1.0 / (noise.scan_rate**2 * noise.sigma_sc**2 * RANGE**noise.gamma)


@pytest.mark.parametrize("gamma", [0.0, 0.8])
def test_two_aoa_uavs_end_90_degrees_apart(gamma):
    noise = paper_noise(gamma)
    best, top = _optimise(("AOA", "AOA"), noise, seed=10)
    assert len(top) == N_STARTS  # no other local maximum
    for phi in top:
        assert _separation(phi[0], phi[1], 180.0) == pytest.approx(90.0, abs=1e-4)
    # det = a^2 sin^2(90 deg); minus log K of the beta = 0 range force
    assert best == pytest.approx(2 * math.log(_aoa_unit_info(noise)) - math.log(2), abs=1e-9)


def test_three_aoa_uavs_end_60_or_120_degrees_apart():
    """Both the 60 and the 120 degree fans are optimal (doubled bearings equally spaced), same det."""
    noise = paper_noise()
    a = _aoa_unit_info(noise)
    best, top = _optimise(("AOA",) * 3, noise, seed=11)
    assert best == pytest.approx(2 * math.log(a) + math.log(9 / 4) - math.log(3), abs=1e-9)
    for phi in top:
        gaps = np.sort(_sorted_gaps(phi))
        assert np.allclose(gaps, 120.0, atol=1e-3) or np.allclose(gaps, [60.0, 60.0, 240.0], atol=1e-3)
    f = _bearings_objective(("AOA",) * 3, noise)
    for fan in ([60.0, 120.0], [120.0, 240.0]):
        x = np.radians(fan)
        P = polar_positions(EMITTER, np.concatenate([[0.0], x]), RANGE)
        assert np.linalg.det(hybrid_fim(P, ("AOA",) * 3, EMITTER, noise)) == pytest.approx(9 / 4 * a**2, rel=1e-9)
        value, grad = f(x)
        assert -value == pytest.approx(best, abs=1e-9)
        assert np.linalg.norm(grad) < 1e-9  # stationary
        # and a maximum: the Hessian in the two free bearings (differences of the exact
        # gradient) is negative definite
        h = 1e-5
        H = np.column_stack([(f(x + h * e)[1] - f(x - h * e)[1]) / (2 * h) for e in np.eye(2)])
        assert np.linalg.eigvalsh(0.5 * (H + H.T)).min() > 0.1  # of -log_objective


@pytest.mark.parametrize("kind", ["TDOA", "SC"])
def test_three_tdoa_or_sc_uavs_end_120_degrees_apart_only(kind):
    noise = paper_noise()
    best, top = _optimise((kind,) * 3, noise, seed=12)
    assert len(top) == N_STARTS
    for phi in top:
        np.testing.assert_allclose(_sorted_gaps(phi), 120.0, atol=1e-3)
    # the 60 degree fan, optimal for AOA, is 9x worse for TDOA and SC
    det = {
        fan: np.linalg.det(hybrid_fim(polar_positions(EMITTER, np.radians(fan), RANGE), (kind,) * 3, EMITTER, noise))
        for fan in ((0.0, 60.0, 120.0), (0.0, 120.0, 240.0))
    }
    assert det[(0.0, 120.0, 240.0)] / det[(0.0, 60.0, 120.0)] == pytest.approx(9.0, rel=1e-9)
    assert best == pytest.approx(math.log(det[(0.0, 120.0, 240.0)]) - math.log(3), abs=1e-9)


@pytest.mark.parametrize("kinds", [("AOA", "SC", "SC"), ("SC", "AOA", "SC"), ("SC", "SC", "AOA")])
def test_aoa_sc_sc_ends_with_sc_pair_opposite_and_aoa_at_90(kinds):
    noise = paper_noise()
    a = kinds.index("AOA")
    i, j = [k for k in range(3) if kinds[k] == "SC"]
    best, top = _optimise(kinds, noise, seed=13)
    for phi in top:
        assert _separation(phi[i], phi[j]) == pytest.approx(180.0, abs=1e-3)  # emitter between them
        assert _separation(phi[a], phi[i], 180.0) == pytest.approx(90.0, abs=1e-3)
    # Phi = a g_A g_A^T + (w/2)(g_i - g_j)(g_i - g_j)^T with |g_i - g_j| = 2/R, perpendicular
    assert best == pytest.approx(math.log(_aoa_unit_info(noise) * 2 * _sc_weight(noise) / RANGE**2) - math.log(3), abs=1e-9)


def _aoa_offset_beside_tdoa(clearance):
    """Bearing offset delta of the AOA UAV from its TDOA neighbour at the optimum, from first principles.

    TDOA UAVs at bearings 0 and psi, AOA at delta: Phi = a g_A g_A^T + (w/2)(u_1 - u_2)(u_1 - u_2)^T
    gives det ~ sin^2(psi/2) sin^2(psi/2 - delta), maximal at psi = pi + delta (the far TDOA UAV
    exactly opposite the AOA UAV), where det ~ cos^4(delta/2). The collision factor
    log(1 - exp(-c/rho)) with chord c = 2 R sin(delta/2) pushes delta the other way.
    """

    def dvalue(delta):
        c = 2 * RANGE * math.sin(delta / 2)
        return -2 * math.tan(delta / 2) + (RANGE * math.cos(delta / 2) / clearance) / math.expm1(c / clearance)

    return brentq(dvalue, 1e-6, 0.5)


@pytest.mark.parametrize("kinds", [("AOA", "TDOA", "TDOA"), ("TDOA", "AOA", "TDOA")])
@pytest.mark.parametrize("clearance", [20.0, 100.0])
def test_aoa_tdoa_tdoa_ends_with_emitter_between_tdoa_pair_and_aoa_beside_one(kinds, clearance):
    """The AOA UAV on the TDOA line next to one TDOA UAV, the emitter between the TDOA pair.

    Without the collision factor the AOA UAV would share a TDOA UAV's bearing and the TDOA
    pair would be exactly opposite (emitter at its midpoint): the AOA information is then
    perpendicular to the TDOA pair's. The rho clearance holds the AOA UAV off its neighbour
    by a small angle delta (about 1.16 deg at R = 10 km, rho = 20 m); the far TDOA UAV then
    sits exactly opposite the AOA UAV, so the TDOA pair spans 180 - delta degrees.
    """
    noise = paper_noise()
    a = kinds.index("AOA")
    tdoa = [k for k in range(3) if kinds[k] == "TDOA"]
    delta = math.degrees(_aoa_offset_beside_tdoa(clearance))
    assert 0.5 < delta < 10.0
    _, top = _optimise(kinds, noise, seed=14, clearance=clearance)
    for phi in top:
        near, far = sorted(tdoa, key=lambda k: _separation(phi[a], phi[k]))
        assert _separation(phi[a], phi[near]) == pytest.approx(delta, abs=1e-3)
        assert _separation(phi[a], phi[far]) == pytest.approx(180.0, abs=1e-3)
        assert _separation(phi[near], phi[far]) == pytest.approx(180.0 - delta, abs=1e-3)
    # the 90 degree placement that suits SC pairs is the worst here: singular
    P = polar_positions(EMITTER, np.radians([90.0, 0.0, 180.0]), RANGE)
    assert log_objective(P, ("AOA", "TDOA", "TDOA"), EMITTER, noise) == -math.inf
