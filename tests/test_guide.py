"""The mission guide (planner/steering/guide.py): far-out fixed teams flown by a coarse plan of their whole approach.

Its block function is checked against the numpy hybrid FIM and eq. (19) written out; its
plan against the flight its turns give (the objective it reports, the limits it keeps) and
against its own start; its fan against crossing paths; the handover on the distances it is
defined by; and a short closed loop against the safety layer's guarantees.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import load
from safety_oracles import check_run

from models.fim import hybrid_fim
from planner import RecedingHorizonPlanner, simulate
import planner.steering.guide as guide_module
from planner.steering.guide import (
    FLOOR,
    GuideUnsupported,
    HANDOVER_M,
    INFORMATION_SCALE,
    SEPARATION_FACTOR,
    TeamGuide,
    block_function,
    checkpoints,
    fan_turns,
    unsupported,
)


@pytest.fixture(scope="module")
def bunched():
    return load("lookahead_bunched.toml")


def fly(P0, psi0, per_step, step):
    """Positions (n + 1, K, 2) of per-step turns (n, K): turn, then move one step along the new heading."""
    psi = psi0 + np.concatenate([np.zeros((1, len(psi0))), np.cumsum(per_step, axis=0)])
    moves = step * np.stack([np.cos(psi[1:]), np.sin(psi[1:])], axis=-1)
    return P0 + np.concatenate([np.zeros((1,) + P0.shape), np.cumsum(moves, axis=0)]), psi


def flight_objective(P, sensors, s, noise, prior, sample, ends):
    """The mean over the steps ``ends`` of the log det of the scaled information gathered by then: the prior plus every
    ``sample``-th step's, each counted ``sample`` times (no threats)."""
    def by(end):
        return FLOOR * np.eye(2) + INFORMATION_SCALE * (prior + sum(sample * hybrid_fim(P[k], sensors, s, noise) for k in range(sample, end + 1, sample)))
    return float(np.mean([math.log(np.linalg.det(by(end))) for end in ends]))


def test_the_block_is_the_sampled_hybrid_information_and_threat_term(fig1e):
    rng = np.random.default_rng(3)
    team = fig1e.teams[0]
    sensors = tuple(team.sensors)
    K, block, sample = len(sensors), 10, 5
    P0 = np.asarray(team.uav_positions, dtype=float)
    psi0 = rng.uniform(-np.pi, np.pi, K)
    u = rng.uniform(-0.08, 0.08, K)
    s = np.array([1500.0, -2500.0])
    threats = np.array([[*(P0[0] + [2000.0, 1000.0]), 3000.0], [*(P0[2] - [500.0, 1500.0]), 1500.0]])  # near: the term is not ~0
    f = block_function(sensors, block, sample, 2)
    z0 = np.concatenate([[psi0[j], *P0[j]] for j in range(K)])
    z_next, entries, soft, at = (np.asarray(v) for v in f(z0, u, s, fig1e.noise.as_vector(), fig1e.step_length, threats))
    P, psi = fly(P0, psi0, np.repeat(u[None], block, axis=0), fig1e.step_length)
    np.testing.assert_allclose(z_next.ravel(), np.concatenate([[psi[-1, j], *P[-1, j]] for j in range(K)]), rtol=1e-12, atol=1e-9)
    info = sum(sample * hybrid_fim(P[k], sensors, s, fig1e.noise) for k in (5, 10))
    np.testing.assert_allclose(entries.ravel(), INFORMATION_SCALE * info[[0, 0, 1], [0, 1, 1]], rtol=1e-9)
    expected = sum(sample * math.log(1 - math.exp(-np.linalg.norm(P[k, j] - t[:2]) / t[2])) for k in (5, 10) for j in range(K) for t in threats)
    assert expected < -1.0 and soft.item() == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(at.T.reshape(2, K, 2), P[[5, 10]], rtol=1e-12)


def test_checkpoints_are_evenly_spaced_block_ends_with_the_last():
    assert checkpoints(48) == (12, 24, 36, 48)
    assert checkpoints(6) == (1, 3, 4, 6)
    assert checkpoints(2) == (1, 2) and checkpoints(1) == (1,)


def abreast(order):
    """Three UAVs abreast, 150 m apart, heading +x towards an emitter 40 km ahead; ``order`` their y offsets."""
    return np.array([[0.0, y] for y in order]), np.zeros(3), np.array([40000.0, 0.0])


@pytest.mark.parametrize("order", [(-150.0, 0.0, 150.0), (150.0, 0.0, -150.0), (0.0, 150.0, -150.0)])
def test_the_lateral_fan_never_closes_up_and_the_index_fan_can(order):
    P0, psi0, s = abreast(order)
    max_turn, step, block, N = math.radians(5.0), 30.0, 25, 40

    def closest(lateral):
        turns = fan_turns(P0, psi0, s, 20.0, N, block, max_turn, lateral=lateral)
        P, _ = fly(P0, psi0, np.repeat(turns, block, axis=0), step)
        return min(np.linalg.norm(P[:, a] - P[:, b], axis=1).min() for a, b in ((0, 1), (0, 2), (1, 2)))

    assert closest(True) == pytest.approx(150.0)  # the UAVs only move apart
    if order[0] > order[2]:  # the index order fans the UAV on the left to the right: paths cross
        assert closest(False) < 50.0


@pytest.mark.parametrize("tol", [None, 1e-6])
def test_the_guides_plan_is_the_flight_its_turns_give_within_the_limits_and_no_worse_than_its_start(bunched, monkeypatch, tol):
    """The guide's options (``tol = 1e-4``) stop its first solve near the fan it starts from, no worse than it; solved to
    1e-6 the same NLP finds a plan better than the fan by more than 0.1 in its objective (the mean log det)."""
    if tol is not None:
        monkeypatch.setattr(guide_module, "GUIDE_IPOPT", {**guide_module.GUIDE_IPOPT, "tol": tol})
    team = bunched.teams[0]
    guide = TeamGuide(team, bunched, window_s=600.0)
    assert guide.N == 24 and guide.block == 25 and guide.checkpoints == (6, 12, 18, 24)
    ends = [25 * n for n in guide.checkpoints]  # steps: a quarter, half, three quarters of the window, its end
    P0, psi0 = np.asarray(team.uav_positions, dtype=float), np.asarray(team.uav_headings, dtype=float)
    s = np.asarray(team.initial_guess, dtype=float)
    prior = hybrid_fim(P0, team.sensors, s, bunched.noise)
    start = guide.start(P0, psi0, s, 0)
    turns, status, iterations, seconds, objective = guide.solve(P0, psi0, s, prior)
    assert status in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and iterations > 0 and seconds > 0
    assert turns.shape == (24, 3) and np.all(np.abs(turns) <= bunched.max_turn * (1 + 1e-12))
    P, _ = fly(P0, psi0, np.repeat(turns, 25, axis=0), bunched.step_length)
    assert objective == pytest.approx(flight_objective(P, team.sensors, s, bunched.noise, prior, 5, ends), rel=1e-6)
    P_start, _ = fly(P0, psi0, np.repeat(start, 25, axis=0), bunched.step_length)
    assert objective > flight_objective(P_start, team.sensors, s, bunched.noise, prior, 5, ends) + (0.1 if tol else 0.0)
    assert np.all(np.linalg.norm(P[25::25] - s, axis=2) >= team.hard_radius * (1 - 1e-6))
    sampled = P[5::5]
    gaps = min(np.linalg.norm(sampled[:, a] - sampled[:, b], axis=1).min() for a, b in ((0, 1), (0, 2), (1, 2)))
    assert gaps >= SEPARATION_FACTOR * bunched.min_separation * (1 - 1e-6)
    # the next solve starts from this plan shifted by one block, the last block repeated
    np.testing.assert_array_equal(guide.start(P0, psi0, s, 1), np.vstack([turns[1:], turns[-1:]]))


def test_what_the_guide_refuses(bunched):
    assert unsupported(bunched) == []
    concave = load("zones_concave.toml")
    assert "no-fly zones" in unsupported(concave)
    with pytest.raises(GuideUnsupported, match="no-fly zones"):
        RecedingHorizonPlanner(concave, guide=True)
    with pytest.raises(GuideUnsupported, match="hard_threats=True"):
        RecedingHorizonPlanner(bunched, guide=True, hard_threats=True)
    with pytest.raises(GuideUnsupported, match="split_teams=True"):
        RecedingHorizonPlanner(bunched, guide=True, split_teams=False)
    with pytest.raises((TypeError, ValueError), match="guide"):
        RecedingHorizonPlanner(bunched, guide="yes")


def test_dynamic_teams_are_never_guided(fig2):
    assert not RecedingHorizonPlanner(fig2, guide=True)._guide.active


def test_a_team_is_handed_over_within_the_handover_distance_for_good(bunched):
    planner = RecedingHorizonPlanner(bunched, guide=True)
    guide = planner._guide
    S = np.array([t.initial_guess for t in bunched.teams], dtype=float)
    P = np.concatenate([t.uav_positions for t in bunched.teams]).astype(float)
    assert guide.update(P, S) and guide.guided.tolist() == [True, True]
    near = bunched.teams[0].hard_radius + HANDOVER_M - 1.0
    P[1] = S[0] + [near, 0.0]  # one UAV of team 1 just inside the handover distance
    assert guide.update(P, S) and guide.guided.tolist() == [False, True]
    P[1] = S[0] + [near + 1e4, 0.0]  # and farther out again: handed over stays
    assert guide.update(P, S) and guide.guided.tolist() == [False, True]
    P[4] = S[1] + [0.0, bunched.teams[1].hard_radius + HANDOVER_M - 1.0]
    assert not guide.update(P, S) and not guide.active and planner._previous is None


@pytest.fixture(scope="module")
def guided_run(bunched):
    planner = RecedingHorizonPlanner(bunched, guide=True)
    return simulate(bunched, steps=60, mode="horizon", seed=0, planner=planner)


def test_a_guided_closed_loop_keeps_every_guarantee_and_fans_out(bunched, guided_run):
    r = guided_run
    status = [str(s) for s in np.asarray(r.solver_status)]
    solved = [k for k, s in enumerate(status) if "guide: " in s]
    assert solved[0] == 0 and "guide: " not in status[1]  # solved on the first step, flown on the next
    assert {0, 25, 50} <= set(solved)  # re-solved every block
    # a guided step the safety layer refuses is that team's myopic step, and the guide re-plans from where it is
    refused = np.flatnonzero(r.fallback)
    for k in refused:
        assert "failed certification, team" in status[k]
        assert k + 1 in solved or k + 1 == len(status)
    assert len(refused) < 20
    check_run(r, bunched)
    P = np.asarray(r.positions)
    moves = np.linalg.norm(np.diff(P, axis=0), axis=2)
    np.testing.assert_allclose(moves, bunched.step_length, rtol=1e-9)
    turns = np.abs((np.diff(np.asarray(r.headings), axis=0) + np.pi) % (2 * np.pi) - np.pi)
    assert np.all(turns <= bunched.max_turn * (1 + 1e-9))
    # the bunched UAVs spread: each team's closest pair is well over the 150 m it started at (and would keep flying straight)
    for sl in (slice(0, 3), slice(3, 6)):
        end = P[-1, sl]
        assert min(np.linalg.norm(end[a] - end[b]) for a, b in ((0, 1), (0, 2), (1, 2))) > 250.0


def test_the_command_line_flies_the_guide_and_refuses_what_it_does_not_plan(tmp_path, capsys, scenario_dir):
    from planner.cli import main
    from planner.results import SimulationResult

    args = ["run", str(scenario_dir / "lookahead_bunched.toml"), "--mode", "horizon", "--steps", "3", "--horizon", "4", "-q", "--no-figures"]
    assert main([*args, "--guide", "--out", str(tmp_path / "g")]) == 0
    result = SimulationResult.load(tmp_path / "g")
    assert result.metadata["guide"] is True and "guide: " in str(result.solver_status[0])
    assert main([*args, "--out", str(tmp_path / "plain")]) == 0
    assert SimulationResult.load(tmp_path / "plain").metadata["guide"] is False
    capsys.readouterr()
    assert main([*args, "--guide", "--joint", "--out", str(tmp_path / "j")]) == 2
    assert "--joint" in capsys.readouterr().err
    zones = ["run", str(scenario_dir / "zones_concave.toml"), "--mode", "horizon", "--steps", "2", "--guide", "--out", str(tmp_path / "z")]
    assert main(zones) == 2
    err = capsys.readouterr().err
    assert "--guide" in err and "no-fly zones" in err
