"""Sensor allocation (eq. 21, Table I) against brute force over models.hybrid_fim."""

import itertools

import numpy as np
import pytest

from models import hybrid_fim
from planner import TABLE_I, allocate, permissible_combinations
from planner.allocation import is_permissible


def test_table_i_is_the_rule_for_three_uavs():
    by_rule = {c for c in itertools.product(("AOA", "TDOA", "SC"), repeat=3) if is_permissible(c)}
    assert by_rule == set(TABLE_I)
    assert len(TABLE_I) == 9
    assert permissible_combinations(3) == TABLE_I


def test_rule_for_other_team_sizes():
    assert permissible_combinations(2) == (("AOA", "AOA"),)
    four = permissible_combinations(4)
    assert len(set(four)) == len(four)
    for combo in four:
        n_t, n_s = combo.count("TDOA"), combo.count("SC")
        assert n_t != 1 and n_s != 1
    assert ("SC", "SC", "TDOA", "TDOA") in four and ("SC", "SC", "SC", "TDOA") not in four
    with pytest.raises(ValueError, match="cannot localize"):
        permissible_combinations(1)


@pytest.mark.parametrize("seed", range(12))
def test_allocator_equals_brute_force(seed, paper_noise):
    rng = np.random.default_rng(seed)
    K = 3 if seed < 8 else 4
    emitter = rng.normal(size=2) * 1000
    ang = rng.uniform(-np.pi, np.pi, K)
    rng_km = rng.uniform(3, 40, K) * 1000
    uavs = emitter + rng_km[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    noise = paper_noise if seed % 2 else paper_noise.__class__(sigma_aoa=paper_noise.sigma_aoa * 30, sigma_tdoa=0.0015, sigma_sc=5e-8)
    best = max(permissible_combinations(K), key=lambda c: np.linalg.det(hybrid_fim(uavs, c, emitter, noise)))
    assert allocate(uavs, emitter, noise) == best
    # with a prior, the det of the sum is maximised
    prior = np.diag([1.0, 1e-3]) * np.trace(hybrid_fim(uavs, best, emitter, noise))
    best_prior = max(permissible_combinations(K), key=lambda c: np.linalg.det(prior + hybrid_fim(uavs, c, emitter, noise)))
    assert allocate(uavs, emitter, noise, fim_prior=prior) == best_prior


def test_allocator_respects_a_given_candidate_list(paper_noise):
    uavs = np.array([[10000.0, 0.0], [0.0, 12000.0], [-9000.0, -1000.0]])
    only = [("AOA", "AOA", "AOA"), ("TDOA", "TDOA", "AOA")]
    assert allocate(uavs, [0.0, 0.0], paper_noise, combinations=only) in only
    with pytest.raises(ValueError, match="combinations"):
        allocate(uavs, [0.0, 0.0], paper_noise, combinations=[("AOA", "TDOA", "AOA")])
    with pytest.raises(ValueError, match="combinations"):
        allocate(uavs, [0.0, 0.0], paper_noise, combinations=[])
    with pytest.raises(ValueError, match="uav_positions"):
        allocate(uavs, uavs[0], paper_noise)
    with pytest.raises(TypeError, match="noise"):
        allocate(uavs, [0.0, 0.0], "paper")
