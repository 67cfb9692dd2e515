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

import itertools
import math
from collections.abc import Sequence
from functools import lru_cache

import casadi as ca
import numpy as np

from models._checks import MIN_UAVS, SENSOR_KINDS, _short, as_fim, as_point, as_points, as_sensors, check_ranges
from models.fim import hybrid_fim_sx
from models.noise import GAMMA, NOISE_SIZE, SCAN_RATE, SIGMA_AOA, SIGMA_SC, SIGMA_TDOA, NoiseModel
from models.sensors import measurement_size

# Table I of the paper, in its order (combination C = 1..9).
TABLE_I = (
    ("SC", "SC", "SC"),
    ("AOA", "AOA", "AOA"),
    ("TDOA", "TDOA", "TDOA"),
    ("SC", "SC", "AOA"),
    ("SC", "AOA", "SC"),
    ("AOA", "SC", "SC"),
    ("TDOA", "TDOA", "AOA"),
    ("TDOA", "AOA", "TDOA"),
    ("AOA", "TDOA", "TDOA"),
)

METHODS = ("auto", "exhaustive", "greedy")
# "auto" searches exhaustively up to this team size (first call 0.15 s for 5 UAVs, then
# about 0.1 ms a call), greedily beyond.
AUTO_EXHAUSTIVE_MAX_UAVS = 5
# Exhaustive search compiles every permissible combination into one function: 3^K of them.
EXHAUSTIVE_MAX_UAVS = 8
# permissible_combinations lists at most 3^10 = 59049 combinations.
LIST_MAX_UAVS = 10


class NoPermissibleCombination(ValueError):
    """No permissible sensor combination respects the kinds ``allowed`` (or the candidates given)."""


def is_permissible(sensors: tuple[str, ...]) -> bool:
    """Every kind used contributes information and the step yields at least 2 measurements (docs/paper-notes.md)."""
    for kind in SENSOR_KINDS:
        if 0 < sensors.count(kind) < MIN_UAVS[kind]:
            return False
    return measurement_size(sensors) >= 2


def _check_n_uavs(n_uavs) -> int:
    if isinstance(n_uavs, bool) or not isinstance(n_uavs, (int, np.integer)):
        raise TypeError(f"n_uavs must be a whole number, got {type(n_uavs).__name__} {n_uavs!r}")
    if n_uavs < 2:
        raise ValueError(f"n_uavs must be >= 2: a team of {n_uavs} UAV cannot localize an emitter with any sensor combination")
    return int(n_uavs)


def permissible_combinations(n_uavs: int) -> tuple[tuple[str, ...], ...]:
    """Permissible sensor combinations of a team of ``n_uavs``.

    Table I for three UAVs; for other sizes every assignment that :func:`is_permissible`
    accepts, in a fixed order (all one kind first: SC, AOA, TDOA; then by product order).

    Raises
    ------
    ValueError
        For ``n_uavs < 2`` (no combination localizes), and for ``n_uavs >``
        :data:`LIST_MAX_UAVS`: the list would hold about ``3^n_uavs`` combinations.
        ``allocate(..., method="greedy")`` searches a large team without listing them.
    """
    n_uavs = _check_n_uavs(n_uavs)
    if n_uavs > LIST_MAX_UAVS:
        raise ValueError(
            f"n_uavs must be <= {LIST_MAX_UAVS} to list the permissible combinations, got {n_uavs} "
            f"(about 3^{n_uavs} = {3.0**n_uavs:.2g} of them); allocate(..., method='greedy') searches a team "
            "this large without listing them"
        )
    return _combinations(n_uavs)


@lru_cache(maxsize=4)
def _combinations(n_uavs: int) -> tuple[tuple[str, ...], ...]:
    if n_uavs == 3:
        return TABLE_I
    order = ("SC", "AOA", "TDOA")
    uniform = [tuple([k] * n_uavs) for k in order]
    rest = [c for c in itertools.product(order, repeat=n_uavs) if c not in uniform]
    return tuple(c for c in uniform + rest if is_permissible(c))


def auto_method(n_uavs: int) -> str:
    """The search ``allocate(method="auto")`` makes for a team of ``n_uavs``.

    ``"exhaustive"`` up to :data:`AUTO_EXHAUSTIVE_MAX_UAVS` UAVs, ``"greedy"`` beyond.
    """
    return "exhaustive" if _check_n_uavs(n_uavs) <= AUTO_EXHAUSTIVE_MAX_UAVS else "greedy"


def first_combination(n_uavs: int) -> tuple[str, ...]:
    """``permissible_combinations(n_uavs)[0]`` without listing them: two AOA, or all SC from 3 UAVs on."""
    n_uavs = _check_n_uavs(n_uavs)
    return ("AOA", "AOA") if n_uavs == 2 else ("SC",) * n_uavs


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


def _describe_allowed(mask: np.ndarray) -> str:
    return "[" + ", ".join("any" if row.all() else "{" + ", ".join(k for k, ok in zip(SENSOR_KINDS, row) if ok) + "}" for row in mask) + "]"


def _no_combination(mask: np.ndarray, what: str) -> NoPermissibleCombination:
    return NoPermissibleCombination(
        f"allowed = {_describe_allowed(mask)} leaves no permissible sensor combination {what}: every kind used "
        "needs enough UAVs (AOA >= 1, TDOA >= 2, SC >= 2) and a step at least 2 measurements"
    )


# --------------------------------------------------------------------------------------------
# the public call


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
    P = as_points("uav_positions", uav_positions)
    s = as_point("emitter", emitter)
    check_ranges(P, s)
    K = P.shape[0]
    if K < 2:
        raise ValueError(f"uav_positions must hold at least 2 UAVs to localize an emitter, got {K}")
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


# --------------------------------------------------------------------------------------------
# closed-form information and the greedy search

AOA, TDOA, SC = (SENSOR_KINDS.index(k) for k in ("AOA", "TDOA", "SC"))
_MIN = np.array([MIN_UAVS[k] for k in SENSOR_KINDS])
# TDOA and SC information is centred (M - m m^T / W); AOA's is not.
_CENTRED = np.array([k != "AOA" for k in SENSOR_KINDS])
_EYE = np.eye(len(SENSOR_KINDS), dtype=int)
# Relative det gain a move must bring (round-off must not make the search cycle).
_GAIN = 1e-12
# Regularisation of the greedy construction, as a fraction of the information scale.
_EPS = 1e-9
# Pair changes tried to escape the best local optimum (iterated local search).
_KICKS = 48


def _information(sums: np.ndarray) -> np.ndarray:
    """``[F_xx, F_xy, F_yy]`` of each kind's UAVs from their sums, kinds on the first axis.

    ``sums`` is ``(3, ..., 7)``, each row ``[n, W, m_x, m_y, M_xx, M_xy, M_yy]``; the result
    ``(3, ..., 3)``: ``M`` for AOA, ``M - m m^T / W`` for TDOA and SC, and nothing from a lone
    TDOA or SC UAV.
    """
    shape = (3,) + (1,) * (sums.ndim - 2)
    ok = sums[..., 0] >= _MIN.reshape(shape)
    inv = (ok & _CENTRED.reshape(shape)) / np.where(ok, sums[..., 1], 1.0)
    outer = sums[..., (2, 2, 3)] * sums[..., (2, 3, 3)]  # m_x m_x, m_x m_y, m_y m_y
    return (sums[..., 4:7] - outer * inv[..., None]) * ok[..., None]


def _moves_permissible(counts: np.ndarray, n_moves: int) -> np.ndarray:
    """Whether moving UAVs between kinds keeps a combination of kind ``counts`` (3,) permissible.

    ``n_moves = 1``: (from, to) of one UAV, ``(3, 3)``; ``2``: (from, to, from, to) of two
    UAVs, ``(3, 3, 3, 3)``. Staying in one's kind is no move (False).
    """
    return _moves_table(int(counts[0]), int(counts[1]), int(counts[2]), n_moves)


@lru_cache(maxsize=4096)  # a few hundred bytes each
def _moves_table(n_aoa: int, n_tdoa: int, n_sc: int, n_moves: int) -> np.ndarray:
    counts = np.array([n_aoa, n_tdoa, n_sc])
    step = _EYE[None, :, :] - _EYE[:, None, :]  # (from, to, kind): the change of the counts
    moved = ~np.eye(3, dtype=bool)
    if n_moves == 1:
        return _permissible_counts(counts + step) & moved
    both = counts + step[:, :, None, None, :] + step[None, None, :, :, :]
    return _permissible_counts(both) & moved[:, :, None, None] & moved[None, None, :, :]


def _det(F: np.ndarray) -> np.ndarray:
    det = F[..., 0] * F[..., 2] - F[..., 1] * F[..., 1]
    return np.where(np.isfinite(det), det, -np.inf)


def _permissible_counts(n: np.ndarray) -> np.ndarray:
    """:func:`is_permissible` on kind counts ``(..., 3)`` (:data:`SENSOR_KINDS` order)."""
    nA, nT, nS = n[..., AOA], n[..., TDOA], n[..., SC]
    used_ok = ((nT == 0) | (nT >= _MIN[TDOA])) & ((nS == 0) | (nS >= _MIN[SC]))
    return used_ok & (nA + np.maximum(nT - 1, 0) + np.maximum(nS - 1, 0) >= 2)


class _Information:
    """Each UAV's contribution to each kind's sums, ``terms`` (3, K, 7): ``[1, w, w v, w v v^T]``.

    ``v`` is the bearing gradient ``g_j`` for AOA and SC, the line-of-sight unit vector
    ``u_j`` for TDOA; ``w_j`` the inverse variance of the UAV's raw observation (docs/paper-notes.md).
    """

    def __init__(self, P: np.ndarray, s: np.ndarray, noise_vector: np.ndarray):
        d = s - P
        r = np.hypot(d[:, 0], d[:, 1])
        u = d / r[:, None]
        g = np.stack([-u[:, 1], u[:, 0]], axis=1) / r[:, None]
        rg = r ** noise_vector[GAMMA]
        weights = {
            AOA: 1.0 / (noise_vector[SIGMA_AOA] ** 2 * rg),
            TDOA: 1.0 / (noise_vector[SIGMA_TDOA] ** 2 * rg),
            SC: 1.0 / ((noise_vector[SCAN_RATE] * noise_vector[SIGMA_SC]) ** 2 * rg),
        }
        vectors = {AOA: g, TDOA: u, SC: g}
        K = P.shape[0]
        self.K = K
        self.terms = np.empty((3, K, 7))
        for k, w in weights.items():
            v = vectors[k]
            self.terms[k] = np.column_stack([np.ones(K), w, w * v[:, 0], w * v[:, 1], w * v[:, 0] ** 2, w * v[:, 0] * v[:, 1], w * v[:, 1] ** 2])
        # The scale of the information, for the greedy construction's regularisation.
        self.scale = float(np.sum(self.terms[:, :, 4] + self.terms[:, :, 6])) / K

    def sums(self, kinds: np.ndarray) -> np.ndarray:
        """(3, 7) sums of every kind over the UAVs assigned to it (``kinds[j] = -1``: none)."""
        onehot = (kinds[None, :] == np.arange(3)[:, None]).astype(float)
        return np.einsum("kj,kjc->kc", onehot, self.terms)

    def fim(self, kinds: np.ndarray, prior: np.ndarray) -> np.ndarray:
        """``[F_xx, F_xy, F_yy]`` of ``prior`` (2, 2) plus the information of ``kinds``."""
        return np.array([prior[0, 0], prior[0, 1], prior[1, 1]]) + _information(self.sums(kinds)).sum(axis=0)


def closed_form_fim(uav_positions, sensors, emitter, noise: NoiseModel) -> np.ndarray:
    """The hybrid FIM from the closed forms of ``docs/paper-notes.md`` (what the greedy search evaluates), (2, 2), 1/m^2.

    Equal to :func:`models.hybrid_fim` (tested); no symbolic work.
    """
    if not isinstance(noise, NoiseModel):
        raise TypeError(f"noise must be a NoiseModel, got {type(noise).__name__}")
    P = as_points("uav_positions", uav_positions)
    s = as_point("emitter", emitter)
    kinds = as_sensors(sensors, P.shape[0])
    check_ranges(P, s)
    F = _Information(P, s, noise.as_vector()).fim(np.array([SENSOR_KINDS.index(k) for k in kinds]), np.zeros((2, 2)))
    return np.array([[F[0], F[1]], [F[1], F[2]]])


class _Search:
    """Greedy construction and local search over the kinds of one team (kinds as indices 0-2)."""

    def __init__(self, info: _Information, prior: np.ndarray, mask: np.ndarray | None):
        self.info = info
        self.prior = np.array([prior[0, 0], prior[0, 1], prior[1, 1]])
        K = info.K
        self.allowed = np.ones((K, 3), dtype=bool) if mask is None else mask
        self.upper = np.triu(np.ones((K, K), dtype=bool), 1)
        self.visited: set[bytes] = set()  # states the local searches went through
        self._signed = np.concatenate([-info.terms, info.terms], axis=1)  # (3, 2K, 7): leave, join
        self._uavs = np.arange(K)
        self._moving = np.repeat(self._uavs, 2)  # the UAV of each of the 2K changes of one UAV's kind

    def state(self, kinds: np.ndarray):
        """(sums (3, 7), information of each kind (3, 3), F (3,), counts (3,)) of an assignment."""
        sums = self.info.sums(kinds)
        parts = _information(sums)
        return sums, parts, self.prior + parts.sum(axis=0), sums[:, 0].round().astype(int)

    # ---- greedy construction

    def greedy(self) -> np.ndarray | None:
        """Add UAVs (or pairs) one step at a time by largest ``det(F + eps I)``; None if it gets stuck."""
        K, terms, allowed = self.info.K, self.info.terms, self.allowed
        eps = _EPS * max(self.info.scale, float(self.prior[0] + self.prior[2]))
        pair_info = _information(terms[:, :, None, :] + terms[:, None, :, :])  # (3, K, K, 3): a new pair
        kinds = np.full(K, -1)
        while (kinds < 0).any():
            sums, parts, F, counts = self.state(kinds)
            free = kinds < 0
            single = F + _information(sums[:, None, :] + terms) - parts[:, None, :]  # (3, K, 3)
            # A UAV may join AOA, or a TDOA or SC that already measures; a new pair is below.
            joinable = (counts >= _MIN) | (np.arange(3) == AOA)
            joins = joinable[:, None] & free[None, :] & allowed.T
            score = np.where(joins, (single[..., 0] + eps) * (single[..., 2] + eps) - single[..., 1] ** 2, -np.inf)
            k, j = np.unravel_index(int(np.argmax(score)), score.shape)
            best, move = score[k, j], ((int(j),), int(k))
            for k in (TDOA, SC):
                if counts[k] == 0:
                    cand = free & allowed[:, k]
                    pairs = self.upper & cand[:, None] & cand[None, :]
                    if pairs.any():
                        Fn = F + pair_info[k]
                        pair_score = np.where(pairs, (Fn[..., 0] + eps) * (Fn[..., 2] + eps) - Fn[..., 1] ** 2, -np.inf)
                        i, j = np.unravel_index(int(np.argmax(pair_score)), pair_score.shape)
                        if pair_score[i, j] > best:
                            best, move = pair_score[i, j], ((int(i), int(j)), k)
            if not np.isfinite(best):
                return None
            kinds[list(move[0])] = move[1]
        return kinds if _permissible_counts(self.state(kinds)[3]) else None

    # ---- local search

    def best_single(self, kinds, sums, parts, F, counts):
        """The best change of one UAV's kind: (det, ((j, kind),))."""
        K = self.info.K
        # [:, :K]: UAV j leaves kind k; [:, K:]: UAV j joins kind b (the change of each kind's information).
        change = _information(sums[:, None, :] + self._signed) - parts[:, None, :]
        dets = _det(F + change[kinds, self._uavs][None] + change[:, K:])
        ok = self.allowed.T & _moves_permissible(counts, 1)[kinds].T  # (b, j)
        dets = np.where(ok, dets, -np.inf)
        b, j = np.unravel_index(int(np.argmax(dets)), dets.shape)
        return float(dets[b, j]), ((int(j), int(b)),)

    def pair_dets(self, kinds, sums, parts, F, counts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """det after each change of two UAVs' kinds (new pairs, dropped pairs, swaps).

        Returns ``(dets (2K, 2K), uav (2K,), to (2K,))``: change ``u`` moves UAV ``uav[u]`` to
        kind ``to[u]`` (each UAV has two); ``dets[u, v]`` is det after changes ``u`` and ``v``,
        ``-inf`` unless ``uav[u] < uav[v]`` and the pair is permissible and allowed.
        """
        terms, uav = self.info.terms, self._moving
        frm = kinds[uav]
        to = (frm + np.tile([1, 2], self.info.K)) % 3
        n = uav.size
        delta = np.zeros((3, n, 7))  # the change of each kind's sums
        delta[to, np.arange(n)] += terms[to, uav]
        delta[frm, np.arange(n)] -= terms[frm, uav]
        new = sums[:, None, None, :] + delta[:, :, None, :] + delta[:, None, :, :]
        dets = _det(self.prior + _information(new).sum(axis=0))
        table = _moves_permissible(counts, 2)[frm[:, None], to[:, None], frm[None, :], to[None, :]]
        allowed = self.allowed[uav, to]
        ok = (uav[:, None] < uav[None, :]) & allowed[:, None] & allowed[None, :] & table
        return np.where(ok, dets, -np.inf), uav, to

    def best_pair(self, kinds, sums, parts, F, counts):
        """The best change of two UAVs' kinds: (det, ((i, b), (j, c)))."""
        dets, uav, to = self.pair_dets(kinds, sums, parts, F, counts)
        u, v = np.unravel_index(int(np.argmax(dets)), dets.shape)
        return float(dets[u, v]), ((int(uav[u]), int(to[u])), (int(uav[v]), int(to[v])))

    def improve(self, kinds: np.ndarray, *, pairs: bool = True, resume: bool = False) -> tuple[np.ndarray, float] | None:
        """Local search from a permissible, allowed ``kinds``: single changes, then (``pairs``) pair changes.

        Returns the local optimum and its det, or None when the search reaches a state an
        earlier search went through (the rest of the way, and its end, are the same).
        ``resume``: ``kinds`` itself may have been visited (carry on from it).
        """
        kinds = kinds.copy()
        sums, parts, F, counts = self.state(kinds)
        det = float(_det(F))
        searches = (self.best_single, self.best_pair) if pairs else (self.best_single,)
        for n in range(8 * self.info.K + 8):  # each move raises det: this bound is never met in practice
            key = kinds.tobytes()
            if key in self.visited and not (resume and n == 0):
                return None
            self.visited.add(key)
            better = False
            for search in searches:
                value, move = search(kinds, sums, parts, F, counts)
                if value > det + _GAIN * abs(det):
                    for j, b in move:
                        kinds[j] = b
                    sums, parts, F, counts = self.state(kinds)
                    det = float(_det(F))
                    better = True
                    break
            if not better:
                break
        return kinds, det

    def batch_state(self, kinds: np.ndarray):
        """:meth:`state` of ``m`` assignments ``(m, K)``: sums (3, m, 7), parts (3, m, 3), F (m, 3), counts (m, 3)."""
        onehot = (kinds[None, :, :] == np.arange(3)[:, None, None]).astype(float)
        sums = np.einsum("kmj,kjc->kmc", onehot, self.info.terms)
        parts = _information(sums)
        return sums, parts, self.prior + parts.sum(axis=0), np.rint(sums[..., 0]).astype(int).T

    def descend(self, kinds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Best-change descent by single changes of ``m`` assignments ``(m, K)`` at once: (kinds, dets)."""
        K, m = self.info.K, kinds.shape[0]
        kinds = kinds.copy()
        rows = np.arange(m)
        sums, parts, F, counts = self.batch_state(kinds)
        det = _det(F)
        active = np.ones(m, dtype=bool)
        for _ in range(8 * K + 8):
            change = _information(sums[:, :, None, :] + self._signed[:, None, :, :]) - parts[:, :, None, :]  # (3, m, 2K, 3)
            leave = change[kinds, rows[:, None], self._uavs[None, :]]  # (m, K, 3)
            dets = _det(F[:, None, None, :] + leave[:, None, :, :] + change[:, :, K:].transpose(1, 0, 2, 3))  # (m, b, j)
            tables = np.stack([_moves_permissible(c, 1) for c in counts])  # (m, from, to)
            ok = tables[rows[:, None], kinds].transpose(0, 2, 1) & self.allowed.T[None]  # (m, b, j)
            dets = np.where(ok, dets, -np.inf).reshape(m, -1)
            best = np.argmax(dets, axis=1)
            value = dets[rows, best]
            better = active & (value > det + _GAIN * np.abs(det))
            if not better.any():
                break
            b, j = np.divmod(best[better], K)
            kinds[rows[better], j] = b
            active = better
            sums, parts, F, counts = self.batch_state(kinds)
            det = _det(F)
        return kinds, det

    def kick(self, kinds: np.ndarray, det: float) -> tuple[np.ndarray, float]:
        """Escape a local optimum (iterated local search): apply each of its :data:`_KICKS` best
        pair changes (each lowers det), descend from all of them by single changes, and carry
        on from the best state found if it beats ``det``."""
        while True:
            dets, uav, to = self.pair_dets(kinds, *self.state(kinds))
            dets = dets.ravel()
            order = np.argsort(-dets, kind="stable")[:_KICKS]
            order = order[np.isfinite(dets[order])]
            if not order.size:
                return kinds, det
            u, v = np.divmod(order, uav.size)
            starts = np.repeat(kinds[None, :], order.size, axis=0)
            starts[np.arange(order.size), uav[u]] = to[u]
            starts[np.arange(order.size), uav[v]] = to[v]
            ends, values = self.descend(starts)
            n = int(np.argmax(values))
            if not values[n] > det + _GAIN * abs(det):
                return kinds, det
            found = self.improve(ends[n], resume=True)
            if found is None:  # an earlier search went that way and ended lower
                return kinds, det
            kinds, det = found


def _feasible(mask: np.ndarray, prefer: int = AOA) -> np.ndarray | None:
    """A permissible assignment within ``mask`` (K, 3) with as many UAVs of kind ``prefer`` as
    can be, or None if there is none.

    Dynamic programming over the UAVs on the reachable counts ``(n_TDOA, n_SC)``, then a
    walk back; exact, ``O(K^3)`` booleans. Without restrictions it is the uniform combination
    of ``prefer`` when that is permissible.
    """
    K = mask.shape[0]
    reach = [np.zeros((K + 1, K + 1), dtype=bool)]
    reach[0][0, 0] = True
    for j in range(K):
        prev, nxt = reach[-1], np.zeros_like(reach[-1])
        if mask[j, AOA]:
            nxt |= prev
        if mask[j, TDOA]:
            nxt[1:, :] |= prev[:-1, :]
        if mask[j, SC]:
            nxt[:, 1:] |= prev[:, :-1]
        reach.append(nxt)
    nT, nS = np.nonzero(reach[-1])
    counts = np.stack([K - nT - nS, nT, nS], axis=1)
    good = np.flatnonzero(_permissible_counts(counts))
    if not good.size:
        return None
    target = good[int(np.argmax(counts[good, prefer]))]
    t, c = int(nT[target]), int(nS[target])
    order = (prefer,) + tuple(k for k in (AOA, TDOA, SC) if k != prefer)
    kinds = np.empty(K, dtype=int)
    for j in range(K - 1, -1, -1):
        for k in order:
            dt, dc = int(k == TDOA), int(k == SC)
            if mask[j, k] and t >= dt and c >= dc and reach[j][t - dt, c - dc]:
                kinds[j], t, c = k, t - dt, c - dc
                break
    return kinds


def _greedy(info: _Information, prior: np.ndarray, mask: np.ndarray | None) -> tuple[str, ...]:
    search = _Search(info, prior, mask)
    K = info.K
    starts = []
    first = search.greedy()
    if first is not None:
        starts.append(first)
    # As uniform as allowed: all AOA, all TDOA, all SC, or the nearest permissible
    # combinations within `allowed`.
    for k in (AOA, TDOA, SC):
        if mask is None:
            if _permissible_counts(_EYE[k] * K):
                starts.append(np.full(K, k))
        else:
            start = _feasible(mask, prefer=k)
            if start is None:
                raise _no_combination(mask, f"of {K} UAVs")
            starts.append(start)
    best_kinds, best_det = None, -math.inf
    for start in starts:
        found = search.improve(start)
        if found is not None and (found[1] > best_det or best_kinds is None):
            best_kinds, best_det = found
    best_kinds, best_det = search.kick(best_kinds, best_det)
    return tuple(SENSOR_KINDS[k] for k in best_kinds)
