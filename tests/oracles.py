"""Independent numpy oracles for the tests of ``models``.

Nothing here imports CasADi or calls into ``models`` beyond :class:`models.NoiseModel` (a
plain record of five numbers). The formulas are those of ``docs/paper-notes.md``:

* ``d_j = s - p_j``, ``r_j = ||d_j||``, ``theta_j = atan2(d_j)``, ``u_j = d_j / r_j``,
  ``g_j = [-sin theta_j, cos theta_j] / r_j``;
* variances ``sigma^2 r_j^gamma``;
* closed forms of Phi_A, Phi_TD, Phi_S, and the explicit ``J^T Sigma^-1 J`` with eq. (15)
  and the tridiagonal TAES 2012 eq. (17) covariance;
* the paper's ``acos`` SC Jacobian (eqs. 17b-c).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import block_diag

from models import NoiseModel

KINDS = ("AOA", "TDOA", "SC")

# Section VI of the paper.
PAPER_SIGMAS = dict(sigma_aoa=2 * math.pi * 1e-5 / 180, sigma_tdoa=0.0015, sigma_sc=1e-7)
GAMMAS = (0.0, 0.8, 1.5, 1.99)


def paper_noise(gamma: float = 0.8, scan_rate: float = math.pi) -> NoiseModel:
    return NoiseModel(**PAPER_SIGMAS, gamma=gamma, scan_rate=scan_rate)


def wrap(x):
    """Wrap into (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(x, dtype=float), 2 * np.pi)


# --------------------------------------------------------------------------- geometry


def line_of_sight(P, s):
    """``(d, r, u, theta, g)`` for UAV rows ``P`` and emitter ``s``."""
    P = np.asarray(P, dtype=float)
    d = np.asarray(s, dtype=float) - P
    r = np.hypot(d[:, 0], d[:, 1])
    u = d / r[:, None]
    theta = np.arctan2(d[:, 1], d[:, 0])
    g = np.column_stack([-np.sin(theta), np.cos(theta)]) / r[:, None]
    return d, r, u, theta, g


def polar_positions(s, bearings, ranges):
    """UAVs at ``ranges`` (m) and ``bearings`` (rad, seen from the emitter) around ``s``."""
    bearings = np.asarray(bearings, dtype=float)
    ranges = np.broadcast_to(np.asarray(ranges, dtype=float), bearings.shape)
    return np.asarray(s, dtype=float) + ranges[:, None] * np.column_stack([np.cos(bearings), np.sin(bearings)])


def random_scene(rng: np.random.Generator, K: int, *, r_min: float = 1e3, r_max: float = 4e4):
    """Emitter within 1 km of the origin, K UAVs at 1-40 km in random directions."""
    s = rng.uniform(-1e3, 1e3, size=2)
    P = polar_positions(s, rng.uniform(-np.pi, np.pi, K), rng.uniform(r_min, r_max, K))
    return P, s


def measurement_count(kinds) -> int:
    return kinds.count("AOA") + max(kinds.count("TDOA") - 1, 0) + max(kinds.count("SC") - 1, 0)


def random_sensors(rng: np.random.Generator, K: int, *, min_measurements: int = 1) -> tuple[str, ...]:
    """A random mix of K kinds in which every kind used can measure (TDOA, SC need 2 UAVs).

    ``min_measurements=2`` also excludes the rank-1 teams (one AOA, one TDOA or SC pair).
    """
    while True:
        kinds = tuple(str(k) for k in rng.choice(KINDS, size=K))
        if all(kinds.count(k) != 1 for k in ("TDOA", "SC")) and measurement_count(kinds) >= min_measurements:
            return kinds


def rotation(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


# --------------------------------------------------------------------------- closed forms


def _select(P, sensors, kind):
    idx = [j for j, k in enumerate(sensors) if k == kind]
    return np.asarray(P, dtype=float)[idx]


def aoa_fim(P, s, noise: NoiseModel) -> np.ndarray:
    """``Phi_A = sum_j g_j g_j^T / (sigma_A^2 r_j^gamma)``."""
    _, r, _, _, g = line_of_sight(P, s)
    var = noise.sigma_aoa**2 * r**noise.gamma
    return np.einsum("j,ja,jb->ab", 1.0 / var, g, g)


def aoa_det(P, s, noise: NoiseModel) -> float:
    """``det Phi_A = sum_{i<j} sin^2(theta_i - theta_j) / (var_i var_j r_i^2 r_j^2)``."""
    _, r, _, theta, _ = line_of_sight(P, s)
    var = noise.sigma_aoa**2 * r**noise.gamma
    total = 0.0
    for i in range(len(r)):
        for j in range(i + 1, len(r)):
            total += math.sin(theta[i] - theta[j]) ** 2 / (var[i] * var[j] * r[i] ** 2 * r[j] ** 2)
    return total


def tdoa_fim(P, s, noise: NoiseModel) -> np.ndarray:
    """``Phi_TD = sum_j w_j (u_j - ubar)(u_j - ubar)^T``, ``ubar = sum w_j u_j / sum w_j``."""
    _, r, u, _, _ = line_of_sight(P, s)
    w = 1.0 / (noise.sigma_tdoa**2 * r**noise.gamma)
    ubar = w @ u / w.sum()
    e = u - ubar
    return np.einsum("j,ja,jb->ab", w, e, e)


def sc_fim(P, s, noise: NoiseModel) -> np.ndarray:
    """``Phi_S = G^T (W - w w^T / sum w) G`` with ``w_j = 1/(omega^2 sigma_S^2 r_j^gamma)``."""
    _, r, _, _, G = line_of_sight(P, s)
    w = 1.0 / (noise.scan_rate**2 * noise.sigma_sc**2 * r**noise.gamma)
    return G.T @ (np.diag(w) - np.outer(w, w) / w.sum()) @ G


def closed_form_fim(P, sensors, s, noise: NoiseModel) -> np.ndarray:
    """Hybrid FIM as the sum of the closed-form blocks (eq. 9)."""
    F = np.zeros((2, 2))
    for kind, fn, need in (("AOA", aoa_fim, 1), ("TDOA", tdoa_fim, 2), ("SC", sc_fim, 2)):
        Q = _select(P, sensors, kind)
        if len(Q) >= need:
            F += fn(Q, s, noise)
    return F


# --------------------------------------------------------------------------- explicit J, Sigma


def explicit_model(P, sensors, s, noise: NoiseModel):
    """``(values, Sigma, J)`` stacked AOA, TDOA, SC, built term by term from the paper.

    AOA: ``theta_j``, rows ``g_j``, ``Sigma_A = sigma_A^2 diag(r^gamma)`` (eqs. 11-12).
    TDOA: ``r_j - r_1``, rows ``(u_j - u_1)^T``, eq. (15).
    SC: ``wrap(theta_{m+1} - theta_m)``, rows ``g_{m+1} - g_m``, tridiagonal TAES eq. (17).
    """
    vals, covs, jacs = [], [], []
    gam = noise.gamma
    Q = _select(P, sensors, "AOA")
    if len(Q):
        _, r, _, theta, g = line_of_sight(Q, s)
        vals.append(theta)
        jacs.append(g)
        covs.append(np.diag(noise.sigma_aoa**2 * r**gam))
    Q = _select(P, sensors, "TDOA")
    if len(Q) >= 2:
        _, r, u, _, _ = line_of_sight(Q, s)
        vals.append(r[1:] - r[0])
        jacs.append(u[1:] - u[0])
        n = len(r) - 1
        covs.append(noise.sigma_tdoa**2 * (r[0] ** gam * np.ones((n, n)) + np.diag(r[1:] ** gam)))
    Q = _select(P, sensors, "SC")
    if len(Q) >= 2:
        _, r, _, theta, g = line_of_sight(Q, s)
        vals.append(wrap(np.diff(theta)))
        jacs.append(np.diff(g, axis=0))
        covs.append(sc_covariance(r, noise))
    return np.concatenate(vals), block_diag(*covs), np.vstack(jacs)


def sc_covariance(r, noise: NoiseModel) -> np.ndarray:
    """``omega^2 sigma_S^2`` times the tridiagonal matrix of TAES 2012 eq. (17)."""
    rg = np.asarray(r, dtype=float) ** noise.gamma
    n = len(rg) - 1
    C = np.zeros((n, n))
    for m in range(n):
        C[m, m] = rg[m] + rg[m + 1]
        if m + 1 < n:
            C[m, m + 1] = C[m + 1, m] = -rg[m + 1]
    return noise.scan_rate**2 * noise.sigma_sc**2 * C


def explicit_fim(P, sensors, s, noise: NoiseModel) -> np.ndarray:
    """``J^T Sigma^-1 J`` of the explicit model."""
    _, Sigma, J = explicit_model(P, sensors, s, noise)
    return J.T @ np.linalg.solve(Sigma, J)


def acos_sc_jacobian(P, s) -> np.ndarray:
    """The paper's eq. (17b-c) rows for ``e_mn = alpha_mn - acos(h_mn)``, consecutive SC UAVs.

    ``d e/d s = 1/(delta sqrt(1 - h^2)) ((d_m + d_n) - eta (d_m/|d_m|^2 + d_n/|d_n|^2))``.
    """
    d, r, _, _, _ = line_of_sight(P, s)
    rows = []
    for m in range(len(r) - 1):
        dm, dn = d[m], d[m + 1]
        eta = dm @ dn
        delta = r[m] * r[m + 1]
        h = eta / delta
        rows.append(((dm + dn) - eta * (dm / r[m] ** 2 + dn / r[m + 1] ** 2)) / (delta * np.sqrt(1 - h**2)))
    return np.array(rows)


def acos_sc_fim(P, s, noise: NoiseModel) -> np.ndarray:
    """SC FIM of the paper's acos form: eq. (17b-c) Jacobian with the tridiagonal covariance."""
    J = acos_sc_jacobian(P, s)
    _, r, _, _, _ = line_of_sight(P, s)
    return J.T @ np.linalg.solve(sc_covariance(r, noise), J)


# --------------------------------------------------------------------------- objective


def log_clear(distance, scale):
    return np.log(-np.expm1(-np.asarray(distance, dtype=float) / scale))


def log_objective_oracle(P, sensors, s, noise, *, beta=0.0, threats=(), other_uavs=(), clearance=20.0, fim_prior=None):
    """The steering objective written out term by term with the closed-form FIM."""
    P = np.asarray(P, dtype=float)
    F = closed_form_fim(P, sensors, s, noise)
    if fim_prior is not None:
        F = F + np.asarray(fim_prior, dtype=float)
    value = math.log(np.linalg.det(F))
    r = np.hypot(*(P - s).T)
    value -= math.log(np.sum(r**beta))
    for center, kappa in threats:
        value += log_clear(np.hypot(*(P - np.asarray(center)).T), kappa).sum()
    K = len(P)
    for j in range(K):
        for m in range(j + 1, K):
            value += float(log_clear(np.hypot(*(P[j] - P[m])), clearance))
    for o in np.reshape(np.asarray(other_uavs, dtype=float), (-1, 2)):
        value += log_clear(np.hypot(*(P - o).T), clearance).sum()
    return value


def rel_err(a, b) -> float:
    """Relative error of ``a`` against reference ``b`` in the Frobenius norm."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))
