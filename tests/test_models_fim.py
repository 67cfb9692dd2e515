"""Hybrid FIM of ``models`` against independent numpy oracles (docs/paper-notes.md closed forms)."""

import math

import numpy as np
import pytest

from models import hybrid_fim
from oracles import (
    GAMMAS,
    KINDS,
    acos_sc_fim,
    acos_sc_jacobian,
    aoa_det,
    aoa_fim,
    closed_form_fim,
    explicit_fim,
    explicit_model,
    line_of_sight,
    paper_noise,
    polar_positions,
    random_scene,
    random_sensors,
    rel_err,
    sc_fim,
    tdoa_fim,
)

RTOL = 1e-9
CLOSED_FORM = {"AOA": aoa_fim, "TDOA": tdoa_fim, "SC": sc_fim}


# --------------------------------------------------------------------------- single kinds


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("gamma", GAMMAS)
def test_single_kind_fim_matches_closed_form(kind, gamma):
    rng = np.random.default_rng([KINDS.index(kind), GAMMAS.index(gamma)])
    noise = paper_noise(gamma)
    for K in range(2, 7):
        for _ in range(4):
            P, s = random_scene(rng, K)
            F = hybrid_fim(P, (kind,) * K, s, noise)
            assert rel_err(F, CLOSED_FORM[kind](P, s, noise)) < RTOL
            assert rel_err(F, explicit_fim(P, (kind,) * K, s, noise)) < RTOL


@pytest.mark.parametrize("gamma", GAMMAS)
def test_aoa_det_matches_pairwise_sine_sum(gamma):
    rng = np.random.default_rng(11)
    noise = paper_noise(gamma)
    for K in range(2, 7):
        for _ in range(5):
            P, s = random_scene(rng, K)
            F = hybrid_fim(P, ("AOA",) * K, s, noise)
            ref = aoa_det(P, s, noise)
            # det of a 2x2 matrix carries round-off ~ eps * ||F||^2
            assert abs(np.linalg.det(F) - ref) <= RTOL * ref + 1e-13 * np.linalg.norm(F) ** 2


def test_explicit_oracle_agrees_with_closed_forms():
    """The two oracles are written differently; they must agree with each other too."""
    rng = np.random.default_rng(12)
    for _ in range(20):
        K = int(rng.integers(2, 7))
        P, s = random_scene(rng, K)
        kinds = random_sensors(rng, K)
        noise = paper_noise(float(rng.choice(GAMMAS)))
        assert rel_err(explicit_fim(P, kinds, s, noise), closed_form_fim(P, kinds, s, noise)) < 1e-10


# --------------------------------------------------------------------------- hybrid mixes


def test_random_mixes_match_sum_of_blocks():
    rng = np.random.default_rng(13)
    seen = set()
    for _ in range(120):
        K = int(rng.integers(2, 7))
        P, s = random_scene(rng, K)
        kinds = random_sensors(rng, K)
        seen.add(frozenset(kinds))
        noise = paper_noise(float(rng.choice(GAMMAS)))
        F = hybrid_fim(P, kinds, s, noise)
        assert rel_err(F, closed_form_fim(P, kinds, s, noise)) < RTOL
        assert rel_err(F, explicit_fim(P, kinds, s, noise)) < RTOL
    assert frozenset(KINDS) in seen  # the draw exercised three-kind teams


def test_hybrid_is_sum_of_the_models_own_blocks():
    """Eq. (9): the FIM of a mixed team equals the sum of the FIMs of its single-kind sub-teams."""
    rng = np.random.default_rng(14)
    noise = paper_noise()
    kinds = ("SC", "AOA", "TDOA", "SC", "TDOA", "AOA")
    for _ in range(10):
        P, s = random_scene(rng, len(kinds))
        total = sum(
            hybrid_fim(P[[j for j, k in enumerate(kinds) if k == kind]], (kind,) * kinds.count(kind), s, noise)
            for kind in KINDS
        )
        assert rel_err(hybrid_fim(P, kinds, s, noise), total) < RTOL


def test_lowercase_kinds_are_accepted():
    rng = np.random.default_rng(15)
    P, s = random_scene(rng, 3)
    noise = paper_noise()
    np.testing.assert_array_equal(hybrid_fim(P, ["aoa", "Sc", "sc"], s, noise), hybrid_fim(P, ("AOA", "SC", "SC"), s, noise))


# --------------------------------------------------------------------------- SC: signed vs acos form


def _sweep_ordered_sc(rng, K, descending=False):
    """K SC UAVs indexed in the order the beam sweeps them: consecutive signed angles in (0, pi)."""
    while True:
        gaps = rng.uniform(0.05, np.pi - 0.05, K - 1)
        if gaps.sum() < 2 * np.pi - 0.05:
            break
    bearings = rng.uniform(-np.pi, np.pi) + np.concatenate([[0.0], np.cumsum(gaps)])
    if descending:
        bearings = -bearings
    s = rng.uniform(-1e3, 1e3, 2)
    return polar_positions(s, bearings, rng.uniform(1e3, 4e4, K)), s


@pytest.mark.parametrize("descending", [False, True])
@pytest.mark.parametrize("gamma", GAMMAS)
def test_signed_sc_equals_acos_form_when_angles_share_a_sign(descending, gamma):
    rng = np.random.default_rng(21 + int(descending))
    noise = paper_noise(gamma)
    for K in range(2, 7):
        for _ in range(4):
            P, s = _sweep_ordered_sc(rng, K, descending)
            signed = np.diff(line_of_sight(P, s)[3])
            signed = np.pi - np.mod(np.pi - signed, 2 * np.pi)
            assert np.all(signed < 0) if descending else np.all(signed > 0)
            assert rel_err(hybrid_fim(P, ("SC",) * K, s, noise), acos_sc_fim(P, s, noise)) < RTOL


def test_signed_sc_differs_from_acos_form_when_signs_mix():
    """With mixed signs eq. (17) is wrong; the model must follow the signed form instead."""
    rng = np.random.default_rng(23)
    noise = paper_noise()
    s = np.zeros(2)
    # bearings 0, 100, 50 deg: signed angles +100, -50
    P = polar_positions(s, np.radians([0.0, 100.0, 50.0]), [8e3, 12e3, 20e3])
    F = hybrid_fim(P, ("SC",) * 3, s, noise)
    assert rel_err(F, sc_fim(P, s, noise)) < RTOL
    assert rel_err(F, acos_sc_fim(P, s, noise)) > 0.1
    for _ in range(10):
        P, s = random_scene(rng, 4)
        signed = np.diff(line_of_sight(P, s)[3])
        signed = np.pi - np.mod(np.pi - signed, 2 * np.pi)
        if np.all(signed > 0) or np.all(signed < 0):
            continue
        assert rel_err(hybrid_fim(P, ("SC",) * 4, s, noise), sc_fim(P, s, noise)) < RTOL


def test_sc_fim_does_not_depend_on_team_order():
    """Consecutive signed angles carry the same information in any order (closed form is order-free)."""
    rng = np.random.default_rng(24)
    noise = paper_noise()
    for K in range(3, 7):
        P, s = random_scene(rng, K)
        F = hybrid_fim(P, ("SC",) * K, s, noise)
        for _ in range(5):
            assert rel_err(hybrid_fim(P[rng.permutation(K)], ("SC",) * K, s, noise), F) < RTOL


@pytest.mark.parametrize("gamma", [0.0, 0.8])
@pytest.mark.parametrize("alpha_deg, ranges", [(0.0, (6e3, 15e3)), (180.0, (10e3, 10e3)), (180.0, (5e3, 30e3))])
def test_sc_pair_collinear_with_emitter_is_finite(alpha_deg, ranges, gamma):
    """alpha = 0 (same side) and pi (opposite sides): the acos form is 0/0 there, the signed form is not."""
    noise = paper_noise(gamma)
    s = np.array([120.0, -340.0])
    phi = 0.3
    sc = polar_positions(s, [phi, phi + math.radians(alpha_deg)], ranges)
    aoa = polar_positions(s, [phi + math.pi / 2], [9e3])
    P = np.vstack([aoa, sc])
    kinds = ("AOA", "SC", "SC")
    F = hybrid_fim(P, kinds, s, noise)
    assert np.all(np.isfinite(F))
    assert np.linalg.det(F) > 0
    assert rel_err(F, closed_form_fim(P, kinds, s, noise)) < RTOL
    F_sc = hybrid_fim(sc, ("SC", "SC"), s, noise)
    assert np.all(np.isfinite(F_sc))
    assert rel_err(F_sc, sc_fim(sc, s, noise)) < RTOL
    # why the signed form exists: the acos Jacobian (17b-c) is 0/0 here
    with np.errstate(invalid="ignore", divide="ignore"):
        J_acos = acos_sc_jacobian(sc, s)
    J_signed = np.diff(line_of_sight(sc, s)[4], axis=0)
    assert not np.all(np.isfinite(J_acos)) or rel_err(np.abs(J_acos), np.abs(J_signed)) > 1e-2


# --------------------------------------------------------------------------- TDOA reference and correlation


def test_tdoa_fim_does_not_depend_on_reference():
    rng = np.random.default_rng(31)
    for gamma in GAMMAS:
        noise = paper_noise(gamma)
        for K in range(2, 7):
            P, s = random_scene(rng, K)
            F = hybrid_fim(P, ("TDOA",) * K, s, noise)
            for _ in range(4):
                assert rel_err(hybrid_fim(P[rng.permutation(K)], ("TDOA",) * K, s, noise), F) < RTOL


def test_mixed_team_fim_does_not_depend_on_team_order():
    rng = np.random.default_rng(32)
    noise = paper_noise()
    for _ in range(20):
        K = int(rng.integers(3, 7))
        P, s = random_scene(rng, K)
        kinds = random_sensors(rng, K)
        perm = rng.permutation(K)
        F = hybrid_fim(P, kinds, s, noise)
        assert rel_err(hybrid_fim(P[perm], tuple(kinds[j] for j in perm), s, noise), F) < RTOL


def _tdoa_fim_ignoring_correlation(P, s, noise):
    _, Sigma, J = explicit_model(P, ("TDOA",) * len(P), s, noise)
    return J.T @ np.linalg.solve(np.diag(np.diag(Sigma)), J)


@pytest.mark.parametrize("gamma", GAMMAS)
def test_dropping_tdoa_correlation_understates_det_by_a_quarter_at_120_degrees(gamma):
    s = np.array([-250.0, 400.0])
    P = polar_positions(s, np.radians([10.0, 130.0, 250.0]), 12e3)
    noise = paper_noise(gamma)
    F = hybrid_fim(P, ("TDOA",) * 3, s, noise)
    ratio = np.linalg.det(_tdoa_fim_ignoring_correlation(P, s, noise)) / np.linalg.det(F)
    assert ratio == pytest.approx(0.75, rel=1e-9)


def test_dropping_tdoa_correlation_changes_the_fim_on_random_teams():
    rng = np.random.default_rng(33)
    noise = paper_noise()
    for K in range(3, 7):
        P, s = random_scene(rng, K)
        assert rel_err(_tdoa_fim_ignoring_correlation(P, s, noise), hybrid_fim(P, ("TDOA",) * K, s, noise)) > 1e-3


# --------------------------------------------------------------------------- kinds as inputs


def _masked_function(K):
    import casadi as ca

    from models.fim import masked_fim_sx
    from models.noise import NOISE_SIZE

    P, s, noise, masks = ca.SX.sym("P", K, 2), ca.SX.sym("s", 2), ca.SX.sym("noise", NOISE_SIZE), ca.SX.sym("masks", K, 3)
    F = masked_fim_sx(P, s, noise, masks)
    entries = ca.vertcat(F[0, 0], F[0, 1], F[1, 1])
    return ca.Function("masked", [P, s, noise, masks], [entries, ca.jacobian(entries, ca.vec(P))])


def test_masked_fim_equals_the_blocks_for_every_combination_and_its_gradient_the_finite_differences():
    """The NLP's kinds-as-parameters FIM: every one of the 3^4 combinations (lone TDOA / SC included, which give
    nothing), against the explicit ``J^T Sigma^-1 J`` oracle; its exact Jacobian in the positions against central
    differences of that oracle."""
    import itertools

    from models.fim import sensor_masks

    K = 4
    f = _masked_function(K)
    rng = np.random.default_rng(21)
    for kinds in itertools.product(KINDS, repeat=K):
        P, s = random_scene(rng, K)
        noise = paper_noise(float(rng.choice(GAMMAS)))
        entries, jac = (np.array(v) for v in f(P, s, noise.as_vector(), sensor_masks(kinds)))
        kept = tuple(k for k in kinds if k == "AOA" or kinds.count(k) >= 2)
        want = explicit_fim(P[[j for j, k in enumerate(kinds) if k in kept]], kept, s, noise) if kept else np.zeros((2, 2))
        assert rel_err(np.array([[entries[0, 0], entries[1, 0]], [entries[1, 0], entries[2, 0]]]), want) < RTOL
        if not kept:
            assert np.all(entries == 0) and np.all(jac == 0)
            continue
        h = 1e-3  # m, at ranges of km
        for col in range(2 * K):
            a, j = divmod(col, K)  # column-major vec(P): x of every UAV, then y
            step = np.zeros_like(P)
            step[j, a] = h
            sub = [i for i, k in enumerate(kinds) if k in kept]
            fd = (explicit_fim((P + step)[sub], kept, s, noise) - explicit_fim((P - step)[sub], kept, s, noise)) / (2 * h)
            fd = np.array([fd[0, 0], fd[0, 1], fd[1, 1]])
            assert np.allclose(jac[:, col], fd, rtol=1e-5, atol=1e-7 * np.abs(want).max())


def test_sensor_masks_name_the_kinds_and_refuse_others():
    from models.fim import sensor_masks

    np.testing.assert_array_equal(sensor_masks(("SC", "AOA", "TDOA")), [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    with pytest.raises(ValueError, match="unknown sensor kinds"):
        sensor_masks(("SC", "RADAR"))
