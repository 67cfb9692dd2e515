"""Sensor allocation (paper eq. 21, Table I): one sensor per UAV per step, by largest det of the FIM.

Two searches answer the same question, which permissible combination maximises
``det(fim_prior + Phi_H)``:

``"exhaustive"``
    Every permissible combination, each det from the compiled CasADi model
    (:func:`models.fim.hybrid_fim_sx`). Exact, and the reference; its cost grows as ``3^K``
    (one compiled function per team size, built on the first call: 0.15 s for 5 UAVs, 2.7 s
    for 7), so it refuses teams of more than :data:`EXHAUSTIVE_MAX_UAVS`.
``"greedy"``
    A greedy construction on det, then local search with single and pair changes from
    several starts and an iterated local search, on the closed forms of ``docs/paper-notes.md`` (no
    symbolic work, nothing built per combination). Near-optimal (optimal on every geometry
    of the benchmark), a few milliseconds for 12-20 UAVs, memory quadratic in the team size
    (the pair changes), never ``3^K``.

``"auto"`` is exhaustive up to :data:`AUTO_EXHAUSTIVE_MAX_UAVS` UAVs (the paper's teams of 3
get exactly Table I, as before) and greedy beyond.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import casadi as ca
import numpy as np

from models._checks import SENSOR_KINDS, _short, as_fim, as_point, as_points, as_sensors, check_ranges
from models.fim import hybrid_fim_sx
from models.noise import NOISE_SIZE, NoiseModel

from .greedy import _greedy, _Information, closed_form_fim
from .rules import (
    AUTO_EXHAUSTIVE_MAX_UAVS,
    EXHAUSTIVE_MAX_UAVS,
    LIST_MAX_UAVS,
    METHODS,
    TABLE_I,
    NoPermissibleCombination,
    _no_combination,
    auto_method,
    first_combination,
    is_permissible,
    permissible_combinations,
)


__all__ = [
    "AUTO_EXHAUSTIVE_MAX_UAVS",
    "EXHAUSTIVE_MAX_UAVS",
    "LIST_MAX_UAVS",
    "METHODS",
    "SENSOR_KINDS",
    "TABLE_I",
    "NoPermissibleCombination",
    "allocate",
    "allocate_avoiding",
    "out_of",
    "allocation_dets",
    "auto_method",
    "build_allocation",
    "closed_form_fim",
    "first_combination",
    "is_permissible",
    "permissible_combinations",
]

@lru_cache(maxsize=16)
def build_allocation(combinations: tuple[tuple[str, ...], ...]) -> ca.Function:
    """Compiled ``allocation_dets(uav_positions, emitter, noise, fim_prior) -> dets`` of every combination."""
    K = len(combinations[0])
    P = ca.SX.sym("uav_positions", K, 2)
    s = ca.SX.sym("emitter", 2)
    noise = ca.SX.sym("noise", NOISE_SIZE)
    prior = ca.SX.sym("fim_prior", 2, 2)
    dets = []
    for combo in combinations:
        F = prior + hybrid_fim_sx(P, s, noise, combo)
        dets.append(F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0])
    return ca.Function(
        "allocation_dets", [P, s, noise, prior], [ca.vertcat(*dets)], ["uav_positions", "emitter", "noise", "fim_prior"], ["dets"]
    )


def allocation_dets(uav_positions, emitter, noise: NoiseModel, combinations, fim_prior=None) -> np.ndarray:
    """det of ``fim_prior`` plus the hybrid FIM of each combination, ``(C,)``."""
    f = build_allocation(tuple(combinations))
    return np.array(f(uav_positions, emitter, noise.as_vector(), as_fim("fim_prior", fim_prior))).ravel()


# --------------------------------------------------------------------------------------------
# argument checks


def _check_method(method) -> str:
    if not isinstance(method, str):
        raise TypeError(f"method must be one of {METHODS}, got {type(method).__name__} {_short(method)}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    return method


def _as_allowed(allowed, n_uavs: int) -> np.ndarray | None:
    """``allowed`` as a (K, 3) bool mask in :data:`SENSOR_KINDS` order, or None when nothing is restricted."""
    if allowed is None:
        return None
    if isinstance(allowed, (str, bytes)) or not isinstance(allowed, (Sequence, np.ndarray)):
        raise TypeError(
            f"allowed must be a sequence with one entry per UAV (a set of kinds from {SENSOR_KINDS}, or None for any), "
            f"got {type(allowed).__name__} {_short(allowed)}"
        )
    if len(allowed) != n_uavs:
        raise ValueError(f"allowed must hold one entry per UAV ({n_uavs}), got {len(allowed)}")
    mask = np.ones((n_uavs, len(SENSOR_KINDS)), dtype=bool)
    for j, entry in enumerate(allowed):
        if entry is None:
            continue
        kinds = (entry,) if isinstance(entry, str) else entry
        if not hasattr(kinds, "__iter__") or isinstance(kinds, bytes):
            raise TypeError(f"allowed[{j}] must be a set of sensor kinds from {SENSOR_KINDS} or None, got {type(entry).__name__} {_short(entry)}")
        mask[j] = False
        for kind in kinds:
            name = kind.upper() if isinstance(kind, str) else kind
            if not isinstance(name, str) or name not in SENSOR_KINDS:
                raise ValueError(f"allowed[{j}] must name sensor kinds from {SENSOR_KINDS}, got {_short(entry)}")
            mask[j, SENSOR_KINDS.index(name)] = True
    return None if mask.all() else mask


# --------------------------------------------------------------------------------------------
# the public call



def _team_points(uav_positions, emitter) -> tuple[np.ndarray, np.ndarray, int]:
    """``(P (K, 2), s (2,), K)`` of one team's positions and its emitter, checked (at least 2 UAVs, ranges); raises naming the argument."""
    P = as_points("uav_positions", uav_positions)
    s = as_point("emitter", emitter)
    check_ranges(P, s)
    K = P.shape[0]
    if K < 2:
        raise ValueError(f"uav_positions must hold at least 2 UAVs to localize an emitter, got {K}")
    return P, s, K


def allocate(
    uav_positions,
    emitter,
    noise: NoiseModel,
    combinations=None,
    *,
    fim_prior=None,
    method: str = "auto",
    allowed=None,
) -> tuple[str, ...]:
    """The permissible sensor combination with the largest det of the hybrid FIM.

    Parameters
    ----------
    uav_positions : (K, 2) array, m
        Where the UAVs will measure, in team order.
    emitter : (2,) array, m
        The current emitter estimate.
    noise : NoiseModel
    combinations : sequence of sensor tuples, optional
        Candidates, searched exhaustively; default every permissible combination of the team
        (Table I for 3 UAVs), never listed for a large team.
    fim_prior : (2, 2) array, 1/m^2, optional
        Information already gathered (cumulative mode): the det of the sum is maximised.
    method : {"auto", "exhaustive", "greedy"}
        ``"exhaustive"``: every permissible combination through the compiled CasADi model;
        exact; refused for more than :data:`EXHAUSTIVE_MAX_UAVS` UAVs. ``"greedy"``: greedy
        construction and local search on the closed-form information (see Notes);
        near-optimal, milliseconds for 20 UAVs. ``"auto"`` (default): exhaustive for
        ``K <=`` :data:`AUTO_EXHAUSTIVE_MAX_UAVS` (5) UAVs or when ``combinations`` is given,
        greedy beyond.
    allowed : sequence of (set of str or None), length K, optional
        The kinds each UAV may be given (for instance ``{"AOA", "SC"}`` while its TDOA
        receiver is out); None, for the sequence or an entry, allows every kind.

    Returns
    -------
    tuple of str
        The sensor of each UAV: always permissible (:func:`is_permissible`) and within
        ``allowed``. Exhaustive ties go to the first candidate.

    Raises
    ------
    NoPermissibleCombination
        (a ``ValueError``) when no permissible combination (or no candidate of
        ``combinations``) respects ``allowed``. The closed loop then allocates without
        ``allowed``: the UAVs whose kind is out simply yield nothing.
    ValueError, TypeError
        Bad arguments, naming the argument.

    Notes
    -----
    Paper eq. (21). The greedy method uses the closed forms of ``docs/paper-notes.md`` with
    ``w_j = 1 / var_j``: AOA a sum of rank-one terms ``w_j g_j g_j^T``; TDOA
    ``sum_j w_j u_j u_j^T - m m^T / W`` with ``m = sum_j w_j u_j``, ``W = sum_j w_j`` (which
    does not depend on the reference UAV); SC the same with the bearing gradients ``g_j``
    (the angles of consecutive SC UAVs carry the information of all bearings but their
    common offset, in any team order). Each kind is held as the sums ``(n, W, m, M)`` of its
    UAVs, so a candidate change costs a few flops and every candidate of a step is evaluated
    at once. A lone TDOA or SC UAV adds nothing and is never permissible, so the search also
    moves UAVs in pairs:

    1. greedy: starting from no UAV, add the single UAV and kind (or, for an unused TDOA or
       SC, the pair of UAVs) that most increases ``det(F + eps I)`` (``eps`` a 1e-9 fraction
       of the information scale, so that the first, rank-one, steps follow the trace);
    2. local search from the greedy result and from all AOA, all TDOA and all SC (within
       ``allowed``: the permissible combinations with the most UAVs of each kind, by dynamic
       programming on the kind counts): apply the best change of one UAV's kind while det
       increases; when none does, the best change of two UAVs' kinds (new pairs, dropped
       pairs, swaps); stop when neither does. A search that reaches a state an earlier one
       went through stops there (its end is known);
    3. iterated local search from the best local optimum: its :data:`_KICKS` (48) best pair
       changes, each followed by single-change descent (all at once, vectorised); carry on
       from any state better than the optimum, until none is.

    Every state visited is permissible and within ``allowed``. Against exhaustive search on
    seeded random geometries of 4-8 UAVs, with and without priors and ``allowed``, the
    result was the optimum on all of them (2000 in ``benchmarks/bench_allocation.py``,
    about 30 000 more while tuning; ``tests/test_allocation_scaling.py`` holds bounds);
    without step 3, 0.1-0.3 % of the geometries with sigma_S = 5e-8 came out up to 25 %
    below it.

    Examples
    --------
    >>> import math
    >>> from models import NoiseModel
    >>> noise = NoiseModel(sigma_aoa=2 * math.pi * 1e-5 / 180, sigma_tdoa=0.0015, sigma_sc=1e-7)
    >>> allocate([[30e3, 0], [0, 30e3], [-30e3, 0]], [0, 0], noise)
    ('TDOA', 'TDOA', 'TDOA')
    >>> grid = [[30e3 + 600 * (j % 4), 600 * (j // 4)] for j in range(12)]
    >>> allocate(grid, [0, 0], noise, allowed=[{"TDOA", "SC"}] * 2 + [None] * 10)
    ('SC', 'SC', 'AOA', 'AOA', 'AOA', 'AOA', 'AOA', 'AOA', 'SC', 'AOA', 'AOA', 'AOA')
    """
    if not isinstance(noise, NoiseModel):
        raise TypeError(f"noise must be a NoiseModel, got {type(noise).__name__}")
    method = _check_method(method)
    P, s, K = _team_points(uav_positions, emitter)
    mask = _as_allowed(allowed, K)
    prior = as_fim("fim_prior", fim_prior)
    if combinations is not None:
        if method == "greedy":
            raise ValueError("method must be 'auto' or 'exhaustive' when combinations are given (they are searched one by one), got 'greedy'")
        if isinstance(combinations, (str, bytes)) or not hasattr(combinations, "__iter__"):
            raise TypeError(f"combinations must be a sequence of sensor combinations, got {type(combinations).__name__} {combinations!r}")
        combos = tuple(as_sensors(c, K, name=f"combinations[{n}]") for n, c in enumerate(combinations))
        if not combos:
            raise ValueError("combinations must hold at least one sensor combination, got none")
        return _exhaustive(P, s, noise, combos, prior, mask, "among the combinations given")
    if method == "auto":
        method = auto_method(K)
    if method == "exhaustive":
        if K > EXHAUSTIVE_MAX_UAVS:
            raise ValueError(
                f"method='exhaustive' evaluates all of the about 3^K permissible combinations and is limited to "
                f"{EXHAUSTIVE_MAX_UAVS} UAVs, got {K}; use method='greedy' or 'auto'"
            )
        return _exhaustive(P, s, noise, permissible_combinations(K), prior, mask, f"of {K} UAVs")
    return _greedy(_Information(P, s, noise.as_vector()), prior, mask)


def _exhaustive(P, s, noise, combos, prior, mask, what: str) -> tuple[str, ...]:
    # allocation_dets without checking the (checked) prior again.
    dets = np.array(build_allocation(combos)(P, s, noise.as_vector(), prior)).ravel()
    dets = np.where(np.isfinite(dets), dets, -np.inf)
    if mask is not None:
        codes = _codes(combos)
        keep = mask[np.arange(mask.shape[0]), codes].all(axis=1)
        if not keep.any():
            raise _no_combination(mask, what)
        if not np.isfinite(dets[keep]).any():
            return combos[int(np.flatnonzero(keep)[0])]
        dets = np.where(keep, dets, -np.inf)
    return combos[int(np.argmax(dets))]


@lru_cache(maxsize=16)
def _codes(combos: tuple[tuple[str, ...], ...]) -> np.ndarray:
    """(C, K) kind indices (:data:`SENSOR_KINDS` order) of a candidate list."""
    index = {k: i for i, k in enumerate(SENSOR_KINDS)}
    return np.array([[index[k] for k in c] for c in combos], dtype=np.int8)


def out_of(out: dict, uavs) -> dict:
    """``out`` (UAV -> the kinds it cannot report, None: all) of the UAVs ``uavs``, keyed by their index among them."""
    return {j: out[int(u)] for j, u in enumerate(uavs) if int(u) in out}


def allocate_avoiding(uav_positions, emitter, noise: NoiseModel, out=None, *, fim_prior=None) -> tuple[str, ...]:
    """:func:`allocate`, avoiding the kinds that are out unless no permissible combination does.

    ``out``: UAV (its index in the team) -> the kinds it cannot report (a set; None: every
    kind), as :func:`out_of` gives; a UAV absent: none. A UAV with every sensor out is left
    free (whatever it is given, it yields nothing). Where no permissible combination avoids
    them, the allocation without ``allowed`` (the UAVs whose kind is out yield nothing), as
    the closed loop allocates. Raises ``ValueError`` as :func:`allocate` does (a UAV on the
    estimate: nothing to choose by).
    """
    out = out or {}
    allowed = [frozenset(SENSOR_KINDS) - frozenset(out[j]) if out.get(j) else None for j in range(np.shape(uav_positions)[0])]
    if all(a is None for a in allowed):
        return allocate(uav_positions, emitter, noise, fim_prior=fim_prior)
    try:
        return allocate(uav_positions, emitter, noise, fim_prior=fim_prior, allowed=allowed)
    except NoPermissibleCombination:
        return allocate(uav_positions, emitter, noise, fim_prior=fim_prior)
