"""Plain-numpy reference of the paper's myopic step (eqs. 5-8, 19), for the benchmarks.

Nothing here uses CasADi or the project's models: the hybrid FIM comes from the closed
forms of ``docs/paper-notes.md`` (w_j = 1/var_j, var_j = sigma^2 r_j^gamma):

* AOA   ``Phi_A  = sum_j w_j g_j g_j^T``, ``g_j = [-sin theta_j, cos theta_j] / r_j``
* TDOA  ``Phi_TD = sum_j w_j (u_j - ubar)(u_j - ubar)^T``, ``ubar = sum w_j u_j / sum w_j``
* SC    ``Phi_S  = G^T (W - w w^T / sum w) G``, rows of G the g_j, ``w_j = 1/(omega^2 var_j)``

and the objective is the paper's ``J_C`` itself (not its log):

``J_C = det(prior + Phi_H) / sum_j r_j^beta * prod (1 - exp(-d / kappa))``

over the team's threat distances, intra-team and inter-team (other teams' current
positions) UAV distances (scale rho). The step is eq. (7): forward differences of ``J_C``
with ``Delta`` (paper: 1 m), one coordinate of one UAV at a time, then eq. (6): each UAV
moves ``v T`` along its normalised gradient, its heading turned at most ``turn_rate T``.
No keep-out rule: the benchmark uses it only where the planner's keep-out rule is idle.

Two versions:

* :func:`fd_step` -- the straightforward implementation (a loop over teams, UAVs and
  axes, one ``J_C`` evaluation each): baseline (b) of the benchmark;
* :func:`fd_step_batched` -- the same numbers with all ``1 + 2K`` perturbed copies of a team
  evaluated in one vectorised numpy pass (a stronger numpy baseline, reported alongside).
"""

from __future__ import annotations

import numpy as np


class Problem:
    """The fixed numbers of a scenario as plain arrays (sensor kinds per team may change per call)."""

    def __init__(self, scenario):
        self.noise = scenario.noise.as_vector()  # sigma_aoa, sigma_tdoa, sigma_sc, gamma, omega
        self.team_sizes = [t.n_uavs for t in scenario.teams]
        bounds = np.concatenate([[0], np.cumsum(self.team_sizes)])
        self.slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        self.betas = np.array([float(t.beta) for t in scenario.teams])
        self.centers = np.array([t.center for t in scenario.threats], dtype=float).reshape(-1, 2)
        self.kappas = np.array([t.kappa for t in scenario.threats], dtype=float)
        self.rho = float(scenario.clearance)
        self.step = float(scenario.speed) * float(scenario.dt)
        self.max_turn = np.deg2rad(float(scenario.turn_rate_deg)) * float(scenario.dt)


def wrap(x):
    return np.pi - np.mod(np.pi - x, 2 * np.pi)


# --------------------------------------------------------------------------- straightforward


def hybrid_fim(P, s, kinds, noise):
    """(2, 2) hybrid FIM of one team from the closed forms; ``kinds`` a tuple of str."""
    sa, st, ss, gamma, omega = noise
    d = s - P
    r = np.hypot(d[:, 0], d[:, 1])
    theta = np.arctan2(d[:, 1], d[:, 0])
    g = np.stack([-np.sin(theta), np.cos(theta)], axis=1) / r[:, None]
    rg = r**gamma
    kinds = np.asarray(kinds)
    F = np.zeros((2, 2))
    a = kinds == "AOA"
    if a.any():
        w = 1.0 / (sa**2 * rg[a])
        F += (g[a] * w[:, None]).T @ g[a]
    t = kinds == "TDOA"
    if t.sum() >= 2:
        u = d[t] / r[t, None]
        w = 1.0 / (st**2 * rg[t])
        D = u - (w @ u) / w.sum()
        F += (D * w[:, None]).T @ D
    c = kinds == "SC"
    if c.sum() >= 2:
        G = g[c]
        w = 1.0 / (omega**2 * ss**2 * rg[c])
        M = np.diag(w) - np.outer(w, w) / w.sum()
        F += G.T @ M @ G
    return F


def _clear(dist, scale):
    return np.prod(-np.expm1(-dist / scale))


def j_c(P, s, kinds, noise, beta, centers, kappas, others, rho, prior):
    """The paper's ``J_C`` (eq. 8 with the eq. 19 factors) of one team at positions ``P`` (K, 2)."""
    F = prior + hybrid_fim(P, s, kinds, noise)
    det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    r = np.hypot(*(P - s).T)
    value = det / np.sum(r**beta)
    if centers.shape[0]:
        value *= _clear(np.hypot(*(P[:, None, :] - centers[None, :, :]).transpose(2, 0, 1)), kappas[None, :])
    K = P.shape[0]
    iu = np.triu_indices(K, 1)
    pair = np.hypot(*(P[:, None, :] - P[None, :, :]).transpose(2, 0, 1))[iu]
    value *= _clear(pair, rho)
    if others.shape[0]:
        value *= _clear(np.hypot(*(P[:, None, :] - others[None, :, :]).transpose(2, 0, 1)), rho)
    return value


def fd_gradient(prob: Problem, P, S, team_sensors, priors, delta=1.0):
    """Eq. (7): forward differences of each team's ``J_C``, one coordinate at a time."""
    grad = np.zeros_like(P)
    for i, sl in enumerate(prob.slices):
        Pi = P[sl]
        others = np.concatenate([P[: sl.start], P[sl.stop :]])
        args = (S[i], team_sensors[i], prob.noise, prob.betas[i], prob.centers, prob.kappas, others, prob.rho, priors[i])
        base = j_c(Pi, *args)
        for j in range(Pi.shape[0]):
            for axis in range(2):
                moved = Pi.copy()
                moved[j, axis] += delta
                grad[sl.start + j, axis] = (j_c(moved, *args) - base) / delta
    return grad


def steer(prob: Problem, P, headings, grad):
    """Eq. (6) with the turn limit: ``v T`` along the normalised gradient, heading change clamped."""
    desired = np.arctan2(grad[:, 1], grad[:, 0])
    turn = np.clip(wrap(desired - headings), -prob.max_turn, prob.max_turn)
    new_h = wrap(headings + turn)
    return P + prob.step * np.stack([np.cos(new_h), np.sin(new_h)], axis=1), new_h


def fd_step(prob: Problem, P, headings, S, team_sensors, priors, delta=1.0):
    """Baseline (b): the straightforward numpy step. Returns ``(positions, headings, gradient)``."""
    grad = fd_gradient(prob, P, S, team_sensors, priors, delta)
    new_p, new_h = steer(prob, P, headings, grad)
    return new_p, new_h, grad


# --------------------------------------------------------------------------- batched


def _hybrid_fim_batch(P, s, kinds, noise):
    """(B, 2, 2) FIMs of B copies ``P`` (B, K, 2) of one team."""
    sa, st, ss, gamma, omega = noise
    d = s[None, None, :] - P
    r = np.hypot(d[..., 0], d[..., 1])
    theta = np.arctan2(d[..., 1], d[..., 0])
    g = np.stack([-np.sin(theta), np.cos(theta)], axis=-1) / r[..., None]
    rg = r**gamma
    kinds = np.asarray(kinds)
    F = np.zeros(P.shape[:1] + (2, 2))
    a = kinds == "AOA"
    if a.any():
        w = 1.0 / (sa**2 * rg[:, a])
        F += np.einsum("bk,bki,bkj->bij", w, g[:, a], g[:, a])
    t = kinds == "TDOA"
    if t.sum() >= 2:
        u = d[:, t] / r[:, t, None]
        w = 1.0 / (st**2 * rg[:, t])
        D = u - np.einsum("bk,bki->bi", w, u)[:, None, :] / w.sum(1)[:, None, None]
        F += np.einsum("bk,bki,bkj->bij", w, D, D)
    c = kinds == "SC"
    if c.sum() >= 2:
        G = g[:, c]
        w = 1.0 / (omega**2 * ss**2 * rg[:, c])
        Gw = np.einsum("bk,bki->bi", w, G)
        F += np.einsum("bk,bki,bkj->bij", w, G, G) - np.einsum("bi,bj->bij", Gw, Gw) / w.sum(1)[:, None, None]
    return F


def _j_c_batch(P, s, kinds, noise, beta, centers, kappas, others, rho, prior):
    F = prior[None] + _hybrid_fim_batch(P, s, kinds, noise)
    det = F[:, 0, 0] * F[:, 1, 1] - F[:, 0, 1] * F[:, 1, 0]
    r = np.linalg.norm(P - s[None, None, :], axis=-1)
    value = det / np.sum(r**beta, axis=1)
    if centers.shape[0]:
        dist = np.linalg.norm(P[:, :, None, :] - centers[None, None], axis=-1)
        value *= np.prod(-np.expm1(-dist / kappas), axis=(1, 2))
    K = P.shape[1]
    iu = np.triu_indices(K, 1)
    pair = np.linalg.norm(P[:, :, None, :] - P[:, None, :, :], axis=-1)[:, iu[0], iu[1]]
    value *= np.prod(-np.expm1(-pair / rho), axis=1)
    if others.shape[0]:
        dist = np.linalg.norm(P[:, :, None, :] - others[None, None], axis=-1)
        value *= np.prod(-np.expm1(-dist / rho), axis=(1, 2))
    return value


def fd_step_batched(prob: Problem, P, headings, S, team_sensors, priors, delta=1.0):
    """The same step as :func:`fd_step`, each team's 1 + 2K evaluations in one vectorised pass."""
    grad = np.zeros_like(P)
    for i, sl in enumerate(prob.slices):
        Pi = P[sl]
        K = Pi.shape[0]
        others = np.concatenate([P[: sl.start], P[sl.stop :]])
        copies = np.repeat(Pi[None], 1 + 2 * K, axis=0)
        idx = np.arange(2 * K)
        copies[1 + idx, idx // 2, idx % 2] += delta
        values = _j_c_batch(copies, S[i], team_sensors[i], prob.noise, prob.betas[i], prob.centers, prob.kappas, others, prob.rho, priors[i])
        grad[sl] = ((values[1:] - values[0]) / delta).reshape(K, 2)
    new_p, new_h = steer(prob, P, headings, grad)
    return new_p, new_h, grad
