"""Allocation for large teams (issue 14): the greedy search against exhaustive search.

The exhaustive search evaluates every permissible combination with the compiled CasADi
model; the greedy search works on the closed forms of docs/paper-notes.md. The closed forms are checked
against ``models.hybrid_fim`` here, and every quality comparison measures det with
``models.hybrid_fim`` too. No timing: speed is ``benchmarks/bench_allocation.py``'s business.
"""

from __future__ import annotations

import itertools
import math
import tracemalloc

import numpy as np
import pytest

from models import NoiseModel, hybrid_fim
from planner import TABLE_I, Scenario, Team, allocate, permissible_combinations, simulate
from planner.allocation import (
    AUTO_EXHAUSTIVE_MAX_UAVS,
    SENSOR_KINDS,
    NoPermissibleCombination,
    auto_method,
    closed_form_fim,
    first_combination,
    is_permissible,
)
from planner.allocation.greedy import SC, _feasible, _Information, _Search
from planner.events import SensorDropout

SIGMA_AOA = 2 * math.pi * 1e-5 / 180
PAPER = NoiseModel(sigma_aoa=SIGMA_AOA, sigma_tdoa=0.0015, sigma_sc=1e-7)
FIG2 = NoiseModel(sigma_aoa=SIGMA_AOA, sigma_tdoa=0.0015, sigma_sc=5e-8)


def scattered(rng, K: int):
    """An emitter near the origin and K UAVs at random bearings, 3-40 km out."""
    emitter = rng.normal(size=2) * 1000
    bearing = rng.uniform(-np.pi, np.pi, K)
    distance = rng.uniform(3, 40, K) * 1000
    return emitter + distance[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=1), emitter


def clustered(rng, K: int):
    """K UAVs within a 6 km square 10-40 km from the emitter (a team flying in)."""
    emitter = rng.normal(size=2) * 1000
    bearing = rng.uniform(-np.pi, np.pi)
    centre = emitter + rng.uniform(10, 40) * 1000 * np.array([np.cos(bearing), np.sin(bearing)])
    return centre + rng.uniform(-3000, 3000, (K, 2)), emitter


def det_of(P, sensors, emitter, noise, prior=None) -> float:
    F = hybrid_fim(P, sensors, emitter, noise)
    return float(np.linalg.det(F if prior is None else prior + F))


# ---- the closed forms the greedy search evaluates


@pytest.mark.parametrize("seed", range(6))
def test_closed_forms_equal_the_casadi_model(seed):
    rng = np.random.default_rng(seed)
    for _ in range(15):
        K = int(rng.integers(2, 9))
        P, s = (scattered if rng.random() < 0.5 else clustered)(rng, K)
        noise = NoiseModel(sigma_aoa=SIGMA_AOA * rng.uniform(0.1, 10), sigma_tdoa=0.0015 * rng.uniform(0.1, 10),
                           sigma_sc=1e-7 * rng.uniform(0.1, 10), gamma=rng.uniform(0, 1.9))
        while True:
            kinds = tuple(rng.choice(SENSOR_KINDS, K))
            if is_permissible(kinds):
                break
        want = hybrid_fim(P, kinds, s, noise)
        np.testing.assert_allclose(closed_form_fim(P, kinds, s, noise), want, rtol=0, atol=1e-10 * np.abs(want).max())


def test_sc_and_tdoa_information_is_the_same_in_any_team_order():
    """SC angles join consecutive SC UAVs, TDOA differences share the first TDOA UAV: the
    information of a set of UAVs is the same whatever their team order (docs/paper-notes.md), so the
    search may treat each kind as a set."""
    rng = np.random.default_rng(4)
    P, s = scattered(rng, 7)
    kinds = ("SC", "TDOA", "AOA", "SC", "TDOA", "SC", "TDOA")
    F = hybrid_fim(P, kinds, s, PAPER)
    for _ in range(5):
        order = rng.permutation(7)
        np.testing.assert_allclose(hybrid_fim(P[order], tuple(kinds[j] for j in order), s, PAPER), F, rtol=1e-9)


# ---- exact where cheap


def test_three_uavs_are_table_i_searched_exhaustively():
    assert auto_method(3) == "exhaustive" and auto_method(AUTO_EXHAUSTIVE_MAX_UAVS + 1) == "greedy"
    rng = np.random.default_rng(0)
    for _ in range(10):
        P, s = scattered(rng, 3)
        best = max(TABLE_I, key=lambda c: det_of(P, c, s, FIG2))
        assert allocate(P, s, FIG2) == best == allocate(P, s, FIG2, method="exhaustive")
        assert allocate(P, s, FIG2, method="greedy") == best


def test_first_combination_is_the_first_listed():
    for K in range(2, 8):
        assert first_combination(K) == permissible_combinations(K)[0]


# ---- near-optimal beyond


@pytest.mark.parametrize("K", [4, 5, 6, 7])
@pytest.mark.parametrize("noise", [PAPER, FIG2], ids=["paper", "sigma_S=5e-8"])
def test_greedy_is_near_exhaustive_on_random_geometries(K, noise):
    rng = np.random.default_rng(100 + K)
    ratios = []
    for n in range(24):
        P, s = (scattered if n % 2 else clustered)(rng, K)
        prior = None
        if n % 3 == 0:  # cumulative mode: information gathered so far, strong along one axis
            scale = np.trace(hybrid_fim(P, ("AOA",) * K, s, noise))
            prior = np.diag([1.0, 1e-3]) * scale * rng.uniform(0.1, 10)
        best = allocate(P, s, noise, method="exhaustive", fim_prior=prior)
        found = allocate(P, s, noise, method="greedy", fim_prior=prior)
        assert is_permissible(found)
        ratios.append(det_of(P, found, s, noise, prior) / det_of(P, best, s, noise, prior))
    ratios = np.array(ratios)
    assert ratios.max() <= 1 + 1e-9  # exhaustive is the optimum
    assert ratios.min() >= 0.90 and np.mean(ratios >= 0.98) >= 0.95, ratios


def test_greedy_moves_pairs_where_single_changes_cannot():
    """From all AOA no single change is permissible (a lone SC or TDOA UAV measures nothing):
    only a pair move reaches the optimum, a TDOA pair here, an SC pair with poorer TDOA."""
    # The TDOA pair 40 km apart with the emitter between them, the AOA UAVs close by.
    P = np.array([[20e3, 0], [-20e3, 0], [0, 4e3], [3e3, 3e3], [-3e3, 3e3]])
    # The SC pair collinear with the emitter on opposite sides, the AOA UAVs at 90 degrees
    # (docs/paper-notes.md), and the pair not next to each other in team order.
    Q = np.array([[10e3, 0], [300, 20e3], [0, 21e3], [-10e3, 0], [-300, 20e3]])
    poor_tdoa = NoiseModel(sigma_aoa=SIGMA_AOA, sigma_tdoa=0.015, sigma_sc=1e-7)
    for X, noise, want in ((P, PAPER, ("TDOA", "TDOA", "AOA", "AOA", "AOA")), (Q, poor_tdoa, ("SC", "AOA", "AOA", "SC", "AOA"))):
        assert allocate(X, [0, 0], noise, method="exhaustive") == want
        assert allocate(X, [0, 0], noise, method="greedy") == want
        search = _Search(_Information(X, np.zeros(2), noise.as_vector()), np.zeros((2, 2)), None)
        aoa = np.zeros(5, dtype=int)
        assert search.best_single(aoa, *search.state(aoa))[0] == -np.inf
        kinds, _ = search.improve(aoa)
        assert tuple(SENSOR_KINDS[k] for k in kinds) == want


def test_iterated_local_search_escapes_where_local_search_stops(monkeypatch):
    """Two geometries (sigma_S = 5e-8) where the SC / TDOA split found by the local search
    is 25 % and 18 % below the optimum: the kicks from the local optimum find the optimum."""
    cases = [
        ([[9390, -3750], [7630, -15690], [-16690, -10060], [16900, -20140], [-4250, -1870], [-26860, -15910]], [-920, 40],
         ("TDOA", "SC", "TDOA", "SC", "SC", "TDOA")),
        ([[18200, 15930], [16450, 4390], [1060, 6850], [9720, 4750], [5250, -3720], [21060, 21110], [4200, -1300]], [1010, 800],
         ("SC", "SC", "TDOA", "SC", "TDOA", "SC", "SC")),
    ]
    for P, s, want in cases:
        P = np.array(P, dtype=float)
        assert allocate(P, s, FIG2, method="exhaustive") == want
        assert allocate(P, s, FIG2, method="greedy") == want
        with monkeypatch.context() as m:
            m.setattr("planner.allocation.greedy._KICKS", 0)
            stuck = allocate(P, s, FIG2, method="greedy")
        assert det_of(P, stuck, s, FIG2) < 0.85 * det_of(P, want, s, FIG2)


# ---- allowed kinds


def random_allowed(rng, K: int) -> list:
    out = []
    for _ in range(K):
        if rng.random() < 0.4:
            out.append(None)
        else:
            size = int(rng.integers(1, 3))
            out.append(set(rng.choice(SENSOR_KINDS, size, replace=False)))
    return out


def brute_force_exists(allowed) -> bool:
    choices = [SENSOR_KINDS if a is None else sorted(a) for a in allowed]
    return any(is_permissible(c) for c in itertools.product(*choices))


@pytest.mark.parametrize("seed", range(4))
def test_results_are_permissible_and_within_allowed(seed):
    rng = np.random.default_rng(seed)
    raised = 0
    for n in range(30):
        K = int(rng.integers(2, 9)) if n % 3 else int(rng.integers(9, 16))
        P, s = scattered(rng, K)
        allowed = random_allowed(rng, K)
        noise = PAPER if n % 2 else FIG2
        try:
            found = allocate(P, s, noise, method="greedy", allowed=allowed)
        except NoPermissibleCombination as exc:
            raised += 1
            assert "allowed" in str(exc)
            assert K > 8 or not brute_force_exists(allowed)
            continue
        assert is_permissible(found)
        assert all(a is None or kind in a for kind, a in zip(found, allowed))
        if K <= 6:
            best = allocate(P, s, noise, method="exhaustive", allowed=allowed)
            assert all(a is None or kind in a for kind, a in zip(best, allowed))
            assert det_of(P, found, s, noise) >= 0.9 * det_of(P, best, s, noise)
    assert raised < 30


def test_a_permissible_start_is_found_whenever_one_exists():
    rng = np.random.default_rng(5)
    for _ in range(300):
        K = int(rng.integers(2, 7))
        allowed = random_allowed(rng, K)
        mask = np.array([[a is None or k in a for k in SENSOR_KINDS] for a in allowed])
        exists = brute_force_exists(allowed)
        choices = [SENSOR_KINDS if a is None else sorted(a) for a in allowed]
        for prefer in range(3):
            start = _feasible(mask, prefer)
            assert (start is not None) == exists
            if start is not None:
                kinds = tuple(SENSOR_KINDS[k] for k in start)
                assert is_permissible(kinds) and mask[np.arange(K), start].all()
                # as many UAVs of the preferred kind as any permissible combination within allowed
                most = max(c.count(SENSOR_KINDS[prefer]) for c in itertools.product(*choices) if is_permissible(c))
                assert kinds.count(SENSOR_KINDS[prefer]) == most
    assert tuple(_feasible(np.ones((5, 3), dtype=bool), SC)) == (SC,) * 5


def test_exhaustive_within_allowed_is_the_best_allowed_candidate():
    rng = np.random.default_rng(9)
    for K in (3, 4):
        for _ in range(6):
            P, s = scattered(rng, K)
            allowed = [{"AOA", "SC"}] + [None] * (K - 1)
            candidates = [c for c in permissible_combinations(K) if c[0] != "TDOA"]
            assert allocate(P, s, FIG2, allowed=allowed) == allocate(P, s, FIG2, combinations=candidates)


def test_no_permissible_combination_within_allowed_is_said_clearly():
    P = np.array([[10e3, 0], [0, 12e3], [-9e3, -1e3]])
    # One TDOA UAV alone and an SC pair: the lone TDOA measures nothing.
    allowed = [{"TDOA"}, {"SC"}, "sc"]
    for method in ("exhaustive", "greedy"):
        with pytest.raises(NoPermissibleCombination, match=r"allowed = \[\{TDOA\}, \{SC\}, \{SC\}\] leaves no permissible"):
            allocate(P, [0, 0], PAPER, method=method, allowed=allowed)
    with pytest.raises(ValueError, match="allowed"):  # a ValueError, as the loop expects
        allocate(P, [0, 0], PAPER, allowed=[set(), None, None])
    with pytest.raises(NoPermissibleCombination, match="among the combinations given"):
        allocate(P, [0, 0], PAPER, combinations=[("TDOA", "TDOA", "AOA")], allowed=[{"AOA"}, None, None])


# ---- memory


def test_twenty_uavs_build_nothing_of_size_3_to_the_k():
    rng = np.random.default_rng(2)
    P, s = clustered(rng, 20)
    allocate(P, s, FIG2)  # imports and first-call work outside the measurement
    tracemalloc.start()
    try:
        found = allocate(P, s, FIG2, fim_prior=np.eye(2) * 1e-6)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert is_permissible(found) and len(found) == 20
    # 3^20 combinations would take gigabytes; the search holds a few arrays of 20 x 3 x 20 x 3.
    assert peak < 8e6, peak
    with pytest.raises(ValueError, match="n_uavs"):
        permissible_combinations(20)
    with pytest.raises(ValueError, match="method"):
        allocate(P, s, FIG2, method="exhaustive")


# ---- argument checks


def test_bad_method_and_allowed_are_named():
    P = np.array([[10e3, 0], [0, 12e3], [-9e3, -1e3]])
    with pytest.raises(ValueError, match="method"):
        allocate(P, [0, 0], PAPER, method="fastest")
    with pytest.raises(TypeError, match="method"):
        allocate(P, [0, 0], PAPER, method=None)
    with pytest.raises(ValueError, match="method"):
        allocate(P, [0, 0], PAPER, combinations=TABLE_I, method="greedy")
    with pytest.raises(TypeError, match="allowed"):
        allocate(P, [0, 0], PAPER, allowed="AOA")
    with pytest.raises(ValueError, match=r"allowed must hold one entry per UAV \(3\), got 2"):
        allocate(P, [0, 0], PAPER, allowed=[None, None])
    with pytest.raises(ValueError, match=r"allowed\[1\]"):
        allocate(P, [0, 0], PAPER, allowed=[None, {"AOA", "RADAR"}, None])
    with pytest.raises(TypeError, match=r"allowed\[2\]"):
        allocate(P, [0, 0], PAPER, allowed=[None, None, 3])
    assert allocate(P, [0, 0], PAPER, allowed=[None, ["aoa", "SC"], None]) == allocate(P, [0, 0], PAPER, allowed=[None, {"AOA", "SC"}, None])


# ---- the closed loop


def large_dynamic_team(K: int, events=()) -> Scenario:
    columns = 4
    grid = np.array([[36e3 + 600 * (j % columns), 18.5e3 + 600 * (j // columns)] for j in range(K)])
    team = Team(emitter=[0, 0], initial_guess=[2e3, -2.5e3], uav_positions=grid, sensors="dynamic", beta=5, hard_radius=5e3)
    return Scenario(teams=(team,), threats=(), noise=FIG2, events=events)


def test_closed_loop_of_a_large_dynamic_team_reports_its_allocation_time():
    r = simulate(large_dynamic_team(9, events=(SensorDropout(uav=2, start=3, stop=8, kind="SC"),)), steps=10, seed=0)
    assert r.allocation_time.shape == (11,) and np.all(r.allocation_time > 0)
    assert all(is_permissible(tuple(row)) for row in r.sensors)
    assert "SC" not in r.sensors[3:8, 2].tolist()
    # Each step's sensors are eq. (21) at the positions measured from, with the estimate before.
    for k in (1, 9):
        assert tuple(r.sensors[k]) == allocate(r.positions[k], r.estimates[k - 1, 0], FIG2)


def test_fixed_teams_spend_no_allocation_time(fig1e):
    r = simulate(fig1e, steps=3, seed=0)
    np.testing.assert_array_equal(r.allocation_time, np.zeros(4))


def test_compiled_functions_per_combination_are_bounded():
    """A dynamic team meets many combinations: no builder keyed on one keeps more than COMPILED_CACHE_SIZE."""
    import itertools

    from models._checks import COMPILED_CACHE_SIZE
    from models.fim import build_fim
    from models.measure import build_measurement_model
    from planner import _kernel
    from planner.closed_loop import stages
    from planner.estimation import kernels

    combos = list(itertools.islice(itertools.product(("AOA", "TDOA", "SC"), repeat=4), COMPILED_CACHE_SIZE + 8))
    for combo in combos:
        build_fim(combo)
        build_measurement_model(combo)
        kernels._single_kernels(combo)
        stages._measure_kernel(combo)
    assert build_fim.cache_info().currsize <= COMPILED_CACHE_SIZE == build_fim.cache_info().maxsize
    assert build_measurement_model.cache_info().currsize <= COMPILED_CACHE_SIZE
    assert kernels._build_taylor_terms.cache_info().currsize <= COMPILED_CACHE_SIZE
    assert {name: len(kept) for name, kept in _kernel._THREAD.caches.items()} == {"mle": COMPILED_CACHE_SIZE, "measure": COMPILED_CACHE_SIZE}
    assert combos[0] not in _kernel._THREAD.caches["measure"] and combos[-1] in _kernel._THREAD.caches["measure"]  # oldest out
    # an evicted combination is simply built again
    assert build_fim(combos[0]).name() == "hybrid_fim"
