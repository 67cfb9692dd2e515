"""The open-loop optimum with the emitter known (planner.studies.oracle): a flight the closed loop could fly, its information, its optimality."""

import math

import numpy as np
import pytest

from planner import simulate
from planner.studies.oracle import earliest_time, flight_information, open_loop_optimum

from conftest import load


@pytest.fixture(scope="module")
def bunched():
    return load("lookahead_bunched.toml")


def sc_information(P, s, noise) -> np.ndarray:
    """The SC information of one step, written out: bearing gradients, weights 1/(omega sigma)^2 r^gamma, the common offset removed."""
    d = s - P
    r = np.hypot(d[:, 0], d[:, 1])
    g = np.stack([-d[:, 1], d[:, 0]], axis=1) / r[:, None] ** 2
    w = 1.0 / ((noise.scan_rate * noise.sigma_sc) ** 2 * r**noise.gamma)
    wg = (w[:, None] * g).sum(axis=0)
    return (w[:, None, None] * g[:, :, None] * g[:, None, :]).sum(axis=0) - np.outer(wg, wg) / w.sum()


@pytest.fixture(scope="module")
def flight(bunched):
    return open_loop_optimum(bunched, 0, 100, block=1, spreads_deg=(10.0, 40.0))


def test_the_flight_obeys_the_closed_loops_limits(bunched, flight):
    team = bunched.teams[0]
    P, psi = flight.positions, flight.headings
    assert P.shape == (101, 3, 2) and psi.shape == (101, 3) and flight.turns.shape == (100, 3)
    np.testing.assert_allclose(P[0], team.uav_positions)
    np.testing.assert_allclose(psi[0], team.uav_headings)
    max_turn = math.radians(bunched.turn_rate_deg) * bunched.dt
    assert np.all(np.abs(flight.turns) <= max_turn * (1 + 1e-9))
    np.testing.assert_allclose(np.diff(psi, axis=0), flight.turns, atol=1e-12)
    # turn, then move one step length along the new heading
    moves = np.diff(P, axis=0)
    np.testing.assert_allclose(np.hypot(moves[..., 0], moves[..., 1]), bunched.speed * bunched.dt, rtol=1e-9)
    np.testing.assert_allclose(np.arctan2(moves[..., 1], moves[..., 0]), np.angle(np.exp(1j * psi[1:])), atol=1e-9)
    assert np.all(np.linalg.norm(P - np.asarray(team.emitter), axis=2) >= team.hard_radius * (1 - 1e-6))
    gaps = [np.linalg.norm(P[:, a] - P[:, b], axis=1) for a, b in ((0, 1), (0, 2), (1, 2))]
    assert min(g.min() for g in gaps) >= bunched.min_separation * (1 - 1e-6)


def test_the_information_is_that_of_the_flights_measurements(bunched, flight):
    team = bunched.teams[0]
    s = np.asarray(team.emitter, dtype=float)
    expected = sum(sc_information(flight.positions[k], s, bunched.noise) for k in range(101))
    np.testing.assert_allclose(flight.information, expected, rtol=1e-9)
    np.testing.assert_allclose(flight_information(flight.positions, team.sensors, s, bunched.noise), expected, rtol=1e-9)
    assert flight.area_1sigma == pytest.approx(math.pi / math.sqrt(np.linalg.det(expected)), rel=1e-12)
    assert flight.status == "Solve_Succeeded"


def test_no_worse_than_the_myopic_closed_loop_nor_the_straight_flights(bunched, flight):
    # The myopic closed loop's flight obeys the same limits, so the optimum (every step's turn
    # free: block=1) gathers at least as much at the true emitter over the same steps.
    result = simulate(bunched, steps=100, mode="myopic", seed=0)
    myopic_area = float(np.asarray(result.area_1sigma)[100, 0])
    assert flight.area_1sigma < myopic_area
    team = bunched.teams[0]
    straight = team.uav_positions + np.arange(101)[:, None, None] * bunched.speed * bunched.dt * np.stack(
        [np.cos(team.uav_headings), np.sin(team.uav_headings)], axis=1)
    straight_area = math.pi / math.sqrt(np.linalg.det(flight_information(straight, team.sensors, team.emitter, bunched.noise)))
    assert flight.area_1sigma < 0.9 * straight_area
    # every start reached the same optimum here
    areas = [a for _, a, _ in flight.starts]
    assert max(areas) == pytest.approx(min(areas), rel=1e-4)


def test_earliest_time_is_the_first_block_that_reaches_the_area(bunched):
    level = 0.3
    steps, seen = earliest_time(bunched, 0, level, low=200, high=360, block=20, spreads_deg=(20.0,))
    assert steps is not None and seen[steps] <= level < seen[steps - 20]
    assert all((a <= level) == (n >= steps) for n, a in seen.items())  # the area falls with the flight's length
    never, flown = earliest_time(bunched, 0, 1e-9, low=100, high=200, block=20, spreads_deg=(20.0,))
    assert never is None and list(flown) == [200]  # not even the longest flight reaches it: nothing shorter is tried


def test_bad_requests_are_named(bunched):
    with pytest.raises(ValueError, match="team must be 0..1"):
        open_loop_optimum(bunched, 2, 100)
    with pytest.raises(ValueError, match="steps must be a whole number"):
        open_loop_optimum(bunched, 0, 5, block=10)
    with pytest.raises(ValueError, match="allocates its sensors"):
        open_loop_optimum(load("fig2_dynamic.toml"), 0, 100)
    with pytest.raises(ValueError, match=r"initial_turns must be finite block turns of shape \(10, 3\)"):
        open_loop_optimum(bunched, 0, 100, initial_turns=np.zeros((100, 3)))
    with pytest.raises(ValueError, match="no start"):
        open_loop_optimum(bunched, 0, 100, spreads_deg=())


def test_a_given_start_is_tried_first_and_from_the_optimum_stays_there(bunched, flight):
    again = open_loop_optimum(bunched, 0, 100, block=1, spreads_deg=(), initial_turns=flight.turns)
    assert again.status == "Solve_Succeeded" and len(again.starts) == 1 and math.isnan(again.starts[0][0])
    # From the optimum it stays there: no worse, and better by no more than the tolerance polishes (0.02 % here).
    assert flight.area_1sigma * (1 - 1e-3) <= again.area_1sigma <= flight.area_1sigma * (1 + 1e-9)
    poor = open_loop_optimum(bunched, 0, 100, block=1, spreads_deg=(), initial_turns=flight.turns, max_iter=1)
    assert poor.status == "Maximum_Iterations_Exceeded"
    assert poor.area_1sigma == pytest.approx(flight.area_1sigma, rel=1e-2)  # one iteration from the optimum: still near it
    fans = open_loop_optimum(bunched, 0, 100, block=1, spreads_deg=(10.0,), max_iter=1)
    assert fans.area_1sigma > poor.area_1sigma * 1.05  # one iteration from a fan is far from it: the start is what was used


def test_earliest_time_solves_a_failed_length_again_from_its_nearest_solved_neighbour(bunched, monkeypatch):
    """A length whose fans fail is tried from the neighbour's block turns, cut or continued; the better flight counts."""
    import planner.studies.oracle as oracle

    calls = []

    class Flight:
        def __init__(self, n, status, area, turns):
            self.status, self.area_1sigma, self.turns = status, area, turns

    def fake(scenario, team, n, *, block, initial_turns=None, **options):
        calls.append((n, None if initial_turns is None else np.array(initial_turns)))
        blocks = n // block
        if n == 60 and initial_turns is None:
            raise RuntimeError("no start gave a flight within the limits")
        area = 1.0 / n  # longer flights reach smaller areas
        turns = np.repeat(np.arange(blocks, dtype=float)[:, None], 3, axis=1).repeat(block, axis=0)  # block b turns by b
        return Flight(n, "Solve_Succeeded", area, turns)

    monkeypatch.setattr(oracle, "open_loop_optimum", fake)
    steps, seen = oracle.earliest_time(bunched, 0, 1.0 / 60, low=40, high=80, block=10)
    assert steps == 60 and seen == {80: 1 / 80, 40: 1 / 40, 60: 1 / 60, 50: 1 / 50}
    retry = [turns for n, turns in calls if n == 60 and turns is not None]
    assert len(retry) == 1  # once, from the nearest solved length (40 and 80 are equally near: the first found, 80)
    np.testing.assert_array_equal(retry[0], np.repeat(np.arange(6, dtype=float)[:, None], 3, axis=1))  # 80's first 6 block turns
    np.testing.assert_array_equal(oracle._stretched(np.array([[1.0], [2.0]]), 4), [[1.0], [2.0], [2.0], [2.0]])


def test_a_start_not_solved_in_time_counts_with_its_flight_where_it_keeps_the_limits(bunched, flight):
    short = open_loop_optimum(bunched, 0, 100, block=1, spreads_deg=(10.0,), max_iter=3)
    assert short.status == "Maximum_Iterations_Exceeded"
    team = bunched.teams[0]
    assert np.all(np.abs(short.turns) <= math.radians(bunched.turn_rate_deg) * bunched.dt * (1 + 1e-12))
    assert np.all(np.linalg.norm(short.positions - np.asarray(team.emitter), axis=2) >= team.hard_radius * (1 - 1e-6))
    expected = sum(sc_information(short.positions[k], np.asarray(team.emitter, dtype=float), bunched.noise) for k in range(101))
    assert short.area_1sigma == pytest.approx(math.pi / math.sqrt(np.linalg.det(expected)), rel=1e-9)
    assert short.area_1sigma > flight.area_1sigma  # three iterations: a flight, not the optimum
