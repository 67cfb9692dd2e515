"""Turn-limited constant-speed moves and the keep-out rule, against closed forms and invariants."""

import numpy as np
import pytest

from planner.kinematics import (
    advance,
    keep_out_step,
    limit_turn,
    safety_slack,
    turn_centres,
    turn_radius,
    wrap_angle,
)

L = 30.0
PHI = np.deg2rad(5.0)


def test_turn_radius_is_circumradius_of_the_limit_turn_polygon():
    # 72 steps of 5 degrees close a regular 72-gon of side L: its circumradius is L / (2 sin(pi/72)).
    p, h = np.zeros((1, 2)), np.zeros(1)
    pts = []
    for _ in range(72):
        h = h + PHI
        p = advance(p, h, L)
        pts.append(p[0])
    pts = np.array(pts)
    centre = pts.mean(axis=0)
    radii = np.linalg.norm(pts - centre, axis=1)
    assert np.allclose(radii, L / (2 * np.sin(np.pi / 72)), rtol=1e-12)
    assert turn_radius(L, PHI) == pytest.approx(radii.mean(), rel=1e-12)
    assert np.allclose(pts[-1], 0.0, atol=1e-9)  # the polygon closes


@pytest.mark.parametrize("side", [+1, -1])
def test_turn_centre_is_invariant_under_limit_turns(side):
    rng = np.random.default_rng(3)
    p = rng.normal(size=(5, 2)) * 1000
    h = rng.uniform(-np.pi, np.pi, 5)
    R = turn_radius(L, PHI)
    left0, right0 = turn_centres(p, h, R, PHI)
    for _ in range(40):
        h = h + side * PHI
        p = advance(p, h, L)
    left, right = turn_centres(p, h, R, PHI)
    assert np.allclose(left if side > 0 else right, left0 if side > 0 else right0, atol=1e-8)


def test_limit_turn_clips_and_wraps():
    h = np.array([0.0, 3.1, -3.1])
    desired = np.array([1.0, -3.1, 3.1])  # the last two are 0.083 rad away across +-pi
    out = limit_turn(h, desired, PHI)
    assert out[0] == pytest.approx(PHI)
    assert abs(wrap_angle(out[1] - h[1])) <= PHI + 1e-15
    assert wrap_angle(out[1] - h[1]) > 0  # turned the short way, through pi
    assert wrap_angle(out[2] - h[2]) < 0


def test_keep_out_step_never_enters_and_keeps_speed_and_turn_limits():
    """Random safe starts, adversarial desired headings (straight at the centre, random): never inside."""
    rng = np.random.default_rng(7)
    n = 200
    radius = 5000.0
    margin = L
    centre = np.zeros((n, 2))
    ang = rng.uniform(-np.pi, np.pi, n)
    dist = rng.uniform(radius + 2 * turn_radius(L, PHI) + margin + 1, radius + 3000, n)
    p = dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    h = rng.uniform(-np.pi, np.pi, n)
    assert np.all(safety_slack(p, h, centre, np.full(n, radius), L, PHI, margin) >= 0)
    for k in range(600):
        if k % 2:
            desired = np.arctan2(-p[:, 1], -p[:, 0])  # straight at the emitter
        else:
            desired = rng.uniform(-np.pi, np.pi, n)
        new_p, new_h, _ = keep_out_step(p, h, desired, centre, np.full(n, radius), step_length=L, max_turn=PHI, margin=margin)
        assert np.allclose(np.linalg.norm(new_p - p, axis=1), L, rtol=1e-12)
        assert np.all(np.abs(wrap_angle(new_h - h)) <= PHI + 1e-12)
        assert np.all(np.linalg.norm(new_p, axis=1) >= radius)
        p, h = new_p, new_h


def test_keep_out_step_is_transparent_far_away():
    p = np.array([[50000.0, 0.0]])
    h = np.array([np.pi])
    new_p, new_h, constrained = keep_out_step(p, h, np.array([np.pi - 0.02]), np.zeros((1, 2)), np.array([5000.0]), step_length=L, max_turn=PHI, margin=L)
    assert not constrained[0]
    assert new_h[0] == pytest.approx(np.pi - 0.02)


def test_keep_out_step_circles_when_pulled_inwards():
    """A UAV always pulled to the centre ends up flying around the keep-out circle near its radius."""
    radius = 5000.0
    p = np.array([[9000.0, 0.0]])
    h = np.array([np.pi])
    ranges = []
    for _ in range(3000):
        desired = np.arctan2(-p[:, 1], -p[:, 0])
        p, h, _ = keep_out_step(p, h, desired, np.zeros((1, 2)), np.array([radius]), step_length=L, max_turn=PHI, margin=L)
        ranges.append(np.linalg.norm(p[0]))
    ranges = np.array(ranges[1000:])
    assert ranges.min() >= radius
    assert ranges.max() <= radius + L + 2 * turn_radius(L, PHI)
