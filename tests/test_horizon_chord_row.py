"""Node 1's pair row over the executed step (``nlp_geometry.chord_row``) against the closest approach on the chords.

The safety layer keeps a pair ``s`` apart at every instant of a step, both moving along
their chords. The reference here is ``safety_oracles.closest_approach_linear``, the closest
approach of two linear motions computed apart from the layer's code (and checked against
samples). The NLP's row must never let through a step whose
closest approach is below ``s`` (sufficient), and must let through a pair whose distance does
not change, however close to ``s`` (a pair flying in lockstep at the limit, which the
midpoint rule with a fixed ``L^2 / 4`` slack refused).
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.steering.nlp_geometry import chord_row

from safety_oracles import closest_approach_linear

S = 100.0  # m
L = 30.0  # m: one step at 30 m/s


def _samples(n: int, seed: int):
    """Pair offsets now (|d0| in [s, 3 s]) and their relative moves over a step (up to 2 L, both flying L)."""
    rng = np.random.default_rng(seed)
    r0 = S * (1.0 + 2.0 * rng.random(n) ** 2)
    a0 = rng.uniform(-np.pi, np.pi, n)
    d0 = np.stack([r0 * np.cos(a0), r0 * np.sin(a0)], axis=1)
    hu, hv = rng.uniform(-np.pi, np.pi, (2, n))
    move = L * (np.stack([np.cos(hu), np.sin(hu)], axis=1) - np.stack([np.cos(hv), np.sin(hv)], axis=1))
    return d0, d0 + move


def _closest(d0, d1) -> float:
    """Closest approach over the step of a pair whose offset goes from ``d0`` to ``d1`` (the second UAV kept at the origin)."""
    return closest_approach_linear(d0, d1, (0.0, 0.0), (0.0, 0.0))


def _row(d0, d1) -> np.ndarray:
    return np.array([chord_row(a[0], a[1], b[0], b[1], S) for a, b in zip(d0, d1)])


def test_the_row_never_passes_a_step_whose_chords_come_closer_than_the_separation():
    d0, d1 = _samples(20000, seed=3)
    closest = np.array([_closest(a, b) for a, b in zip(d0, d1)])
    ends_ok = np.linalg.norm(d1, axis=1) >= S
    passed = (_row(d0, d1) >= 1.0) & ends_ok
    assert passed.sum() > 10000  # most of these steps are safe and pass
    assert closest[passed].min() >= S * (1.0 - 1e-9)
    # and the samples do include unsafe steps with both ends outside s, which it refuses
    unsafe = ends_ok & (closest < S)
    assert unsafe.sum() > 50 and not passed[unsafe].any()


def test_the_row_is_exact_for_a_pair_whose_distance_holds_over_the_step():
    rng = np.random.default_rng(5)
    for r in (S, 100.9, 101.1, 150.0):
        a = rng.uniform(-np.pi, np.pi)
        d0 = np.array([r * np.cos(a), r * np.sin(a)])
        for turn in (0.0, 0.004, -0.01):  # both translate, or the offset turns a little (lockstep turns)
            c, s_ = np.cos(turn), np.sin(turn)
            d1 = np.array([c * d0[0] - s_ * d0[1], s_ * d0[0] + c * d0[1]])
            closest = _closest(d0, d1)
            assert (chord_row(*d0, *d1, S) >= 1.0 - 1e-12) == (closest >= S - 1e-9), (r, turn)
    # the state that stalled lookahead_threat (docs/horizon.md): 100.9 m apart, in lockstep
    d0 = np.array([34.0, 95.0]) * 100.9 / np.hypot(34.0, 95.0)
    assert chord_row(*d0, *d0, S) == pytest.approx((2 * 100.9**2 - S**2) / S**2)
    assert np.hypot(*d0) ** 2 < S**2 + L**2 / 4  # the midpoint rule's slack: it refused this pair


def test_the_row_on_pairs_that_close_in_or_pass_abreast():
    d0, d1 = np.array([0.0, 120.0]), np.array([0.0, 101.0])  # closing in, both ends outside s: safe
    assert _closest(d0, d1) > S and chord_row(*d0, *d1, S) >= 1.0
    d0, d1 = np.array([-150.0, 99.0]), np.array([150.0, 99.0])  # passing abreast 99 m apart: ends 180 m
    assert _closest(d0, d1) < S and chord_row(*d0, *d1, S) < 1.0
    d0, d1 = np.array([-150.0, 101.0]), np.array([150.0, 101.0])  # 101 m abreast: safe, the harmonic mean passes it
    assert _closest(d0, d1) > S and chord_row(*d0, *d1, S) >= 1.0
