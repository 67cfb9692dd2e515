"""The greedy allocation search on the closed-form information (``allocate(method="greedy")``).

A greedy construction on det, then local search with single and pair changes from several
starts and an iterated local search, on the closed forms of ``docs/paper-notes.md``: nothing
symbolic, nothing built per combination, memory quadratic in the team size.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from models._checks import MIN_UAVS, SENSOR_KINDS
from models._inputs import team_inputs
from models.noise import GAMMA, SCAN_RATE, SIGMA_AOA, SIGMA_SC, SIGMA_TDOA, NoiseModel

from .rules import _no_combination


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
    P, s, kinds, noise_vector = team_inputs(uav_positions, sensors, emitter, noise)
    F = _Information(P, s, noise_vector).fim(np.array([SENSOR_KINDS.index(k) for k in kinds]), np.zeros((2, 2)))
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
