"""The hard constraints of the horizon NLPs beyond the keep-out circles, as smooth, padded parameters.

No-fly zones and the operating area reach the NLPs as convex pieces (a concave polygon is cut
into convex pieces, :func:`convex_pieces`); hard circles as centres and radii. Everything is
a parameter of the NLP, padded to a fixed capacity with inert pieces (:class:`Geometry`), so
a new geometry of the same capacity never rebuilds a solver.

The smooth forms are conservative: the smooth constraint satisfied implies the exact one.
Being outside a convex piece is ``max_e (n_e . p - o_e) >= margin`` (signed distances to
its edge lines), kept through the smooth lower bound :func:`smooth_max_lower`; being inside
the union of the area's pieces uses the smooth upper bounds :func:`smooth_max_upper` and
:func:`smooth_min_upper`. The NLPs inflate the margins at each node by half the longer of
its two arcs: signed distances are 1-Lipschitz, so a path between two nodes that both clear
by that much cannot cut a corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..scenario.geometry import polygon_area, triangulate

KM = 1000.0
FAR_KM = 1.0e4
"""A coordinate (km) far beyond any scenario: padded edges and pieces sit there."""


def convex_pieces(vertices) -> list[np.ndarray]:
    """A simple polygon cut into convex pieces (counter-clockwise vertex arrays) that tile it.

    Ear-clipping triangles (:func:`planner.scenario.geometry.triangulate`), then neighbours
    merged while the union stays convex (Hertel-Mehlhorn): a convex polygon is one piece, a
    C-shaped one a few.
    """
    V = np.asarray(vertices, dtype=float)
    if polygon_area(V) < 0:
        V = V[::-1]
    if _is_convex(V):
        return [V]
    pieces = [list(map(tuple, t)) for t in triangulate(V)]
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                union = _merge(pieces[i], pieces[j])
                if union is not None and _is_convex(np.array(union)):
                    pieces[i] = union
                    del pieces[j]
                    merged = True
                    break
            if merged:
                break
    return [np.array(p, dtype=float) for p in pieces]


def _is_convex(V: np.ndarray) -> bool:
    d = np.roll(V, -1, axis=0) - V
    cross = d[:, 0] * np.roll(d, -1, axis=0)[:, 1] - d[:, 1] * np.roll(d, -1, axis=0)[:, 0]
    return bool(np.all(cross >= -1e-9) or np.all(cross <= 1e-9))


def _merge(a: list, b: list) -> list | None:
    """Two counter-clockwise polygons that share exactly one edge, as one polygon (or None)."""
    na, nb = len(a), len(b)
    for i in range(na):
        p, q = a[i], a[(i + 1) % na]
        for j in range(nb):
            if b[j] == q and b[(j + 1) % nb] == p:
                # a: ... p q ...; b: ... q p ...: walk a from q to p, then b from p to q
                out = [a[(i + 1 + k) % na] for k in range(na)]  # q ... p
                out += [b[(j + 2 + k) % nb] for k in range(nb - 2)]
                return out
    return None


def convex_halfspaces(vertices) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals ``(E, 2)`` and offsets ``(E,)`` of a convex polygon.

    Parameters
    ----------
    vertices : (E, 2) array, m
        Corners in order (either sense), at least three, not collinear.

    Returns
    -------
    normals : (E, 2) ndarray
    offsets : (E,) ndarray, m
        A point ``p`` is inside where ``normals @ p - offsets <= 0`` for every edge; the
        largest of these signed distances is the polygon's outside distance (a lower bound
        of the Euclidean distance to it, exact off the corners).
    """
    V = np.asarray(vertices, dtype=float)
    if V.ndim != 2 or V.shape[1] != 2 or V.shape[0] < 3:
        raise ValueError(f"vertices must be an (E, 2) array with E >= 3, got shape {V.shape}")
    edge = np.roll(V, -1, axis=0) - V
    area2 = float(np.sum(V[:, 0] * np.roll(V[:, 1], -1) - np.roll(V[:, 0], -1) * V[:, 1]))
    if abs(area2) < 1e-9 * max(1.0, float(np.abs(V).max()) ** 2):
        raise ValueError("vertices are collinear: not a polygon")
    sense = 1.0 if area2 > 0 else -1.0  # counter-clockwise: the outward normal is (dy, -dx)
    normals = sense * np.stack([edge[:, 1], -edge[:, 0]], axis=1)
    length = np.linalg.norm(normals, axis=1)
    if np.any(length == 0):
        raise ValueError("vertices repeat a corner")
    normals /= length[:, None]
    offsets = np.sum(normals * V, axis=1)
    if np.any(normals @ V.T - offsets[:, None] > 1e-6 * max(1.0, float(np.abs(V).max()))):
        raise ValueError("vertices do not form a convex polygon (split it into convex pieces)")
    return normals, offsets


@dataclass(frozen=True, eq=False)
class Geometry:
    """Hard-constraint geometry beyond the keep-out circles, as NLP parameters.

    Parameters
    ----------
    circles : sequence of ((2,) center, radius), m
        Hard circles to stay out of (e.g. threats with their ``hard_radius``).
    no_fly : sequence of (E, 2) vertex arrays, m
        Convex pieces of the no-fly zones (a concave zone is the union of several pieces).
    area : sequence of (E, 2) vertex arrays, m
        Convex pieces whose union is the operating area (empty: unbounded).
    nofly_margin, area_margin : float, m
        Clearance kept from the no-fly pieces and inside the area boundary.
    smoothing : float, m
        Length scale ``tau`` of the smooth max / min (default 50 m).
    """

    circles: tuple = ()
    no_fly: tuple = ()
    area: tuple = ()
    nofly_margin: float = 0.0
    area_margin: float = 0.0
    smoothing: float = 50.0

    def __post_init__(self) -> None:
        circles = []
        for i, item in enumerate(self.circles):
            try:
                center, radius = item
            except (TypeError, ValueError) as exc:
                raise TypeError(f"circles[{i}] must be a (center_xy, radius) pair, got {item!r}") from exc
            center = np.asarray(center, dtype=float).reshape(2)
            if not float(radius) > 0:
                raise ValueError(f"circles[{i}] radius must be > 0, got {radius}")
            circles.append((center, float(radius)))
        object.__setattr__(self, "circles", tuple(circles))
        object.__setattr__(self, "no_fly", tuple(convex_halfspaces(v) for v in self.no_fly))
        object.__setattr__(self, "area", tuple(convex_halfspaces(v) for v in self.area))
        for name in ("nofly_margin", "area_margin"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not float(self.smoothing) > 0:
            raise ValueError(f"smoothing must be > 0, got {self.smoothing}")

    def counts(self) -> dict:
        """The smallest structure that holds this geometry (keyword arguments of :func:`build_stagewise`)."""
        return {
            "n_circles": len(self.circles),
            "n_nofly": len(self.no_fly),
            "nofly_edges": max((len(o) for _, o in self.no_fly), default=0),
            "n_area": len(self.area),
            "area_edges": max((len(o) for _, o in self.area), default=0),
        }

    def parameters(self, n_circles: int, n_nofly: int, nofly_edges: int, n_area: int, area_edges: int) -> np.ndarray:
        """The padded geometry parameters (km) in the order :func:`build_stagewise` reads them."""
        if len(self.circles) > n_circles or len(self.no_fly) > n_nofly or len(self.area) > n_area:
            raise ValueError(f"geometry {self.counts()} does not fit the structure "
                             f"(circles {n_circles}, no-fly {n_nofly}, area {n_area})")
        if any(len(o) > nofly_edges for _, o in self.no_fly) or any(len(o) > area_edges for _, o in self.area):
            raise ValueError(f"geometry {self.counts()} has more edges than the structure "
                             f"(no-fly {nofly_edges}, area {area_edges})")
        # Padded circles: far away and large, so their rows stay O(1) and always hold.
        centers = np.full((n_circles, 2), FAR_KM)
        radii = np.full(n_circles, FAR_KM / 2)
        for i, (c, r) in enumerate(self.circles):
            centers[i], radii[i] = c / KM, r / KM
        # No-fly: padded edges of a piece lie far inside it (never the max); padded pieces
        # are far outside everywhere (always satisfied).
        nf_n = np.zeros((n_nofly, nofly_edges, 2))
        nf_o = np.full((n_nofly, nofly_edges), -FAR_KM)
        for i, (n, o) in enumerate(self.no_fly):
            nf_o[i] = FAR_KM
            nf_n[i, : len(o)], nf_o[i, : len(o)] = n, o / KM
        # Area: padded edges never bind; padded pieces are empty (never the min), unless
        # there is no piece at all, then piece 0 is the whole plane.
        ar_n = np.zeros((n_area, area_edges, 2))
        ar_o = np.full((n_area, area_edges), -FAR_KM)
        for i, (n, o) in enumerate(self.area):
            ar_o[i] = FAR_KM
            ar_n[i, : len(o)], ar_o[i, : len(o)] = n, o / KM
        if n_area and not self.area:
            ar_o[0] = FAR_KM
        parts = [centers, radii, nf_n.reshape(-1, 2), nf_o.reshape(-1), [self.nofly_margin / KM],
                 ar_n.reshape(-1, 2), ar_o.reshape(-1), [self.area_margin / KM], [self.smoothing / KM]]
        return np.concatenate([np.asarray(q, dtype=float).ravel(order="F") for q in parts])


def smooth_max_lower(d, tau):
    """Softmax-weighted mean of ``d``: a smooth lower bound of ``max(d)``.

    ``sum_e w_e d_e`` with ``w = softmax(d / tau)`` is a convex combination, so it never
    exceeds the max; the gap ``sum_e w_e (max - d_e)`` is below ``tau / e`` per competing
    entry (0.28 tau for two), and vanishes where one entry dominates (off the corners) or
    where the entries tie.
    ``logsumexp - tau log E``, the other classical lower bound, loses ``tau log E`` along
    every edge instead. Works on CasADi SX and on numpy arrays (last axis).
    """
    if isinstance(d, (ca.SX, ca.MX, ca.DM)):
        top = d[0]
        for e in range(1, d.numel()):
            top = ca.fmax(top, d[e])
        w = ca.exp((d - top) / tau)
        return ca.dot(w, d) / ca.sum1(w)
    d = np.asarray(d, dtype=float)
    w = np.exp((d - d.max(axis=-1, keepdims=True)) / tau)
    return np.sum(w * d, axis=-1) / np.sum(w, axis=-1)


def smooth_max_upper(d, tau):
    """``tau log sum exp(d / tau)``: a smooth upper bound of ``max(d)`` (gap <= tau log E, ~0 off the corners)."""
    if isinstance(d, (ca.SX, ca.MX, ca.DM)):
        top = d[0]
        for e in range(1, d.numel()):
            top = ca.fmax(top, d[e])
        return top + tau * ca.log(ca.sum1(ca.exp((d - top) / tau)))
    d = np.asarray(d, dtype=float)
    top = d.max(axis=-1)
    return top + tau * np.log(np.sum(np.exp((d - top[..., None]) / tau), axis=-1))


def smooth_min_upper(v, tau):
    """Softmin-weighted mean of ``v``: a smooth upper bound of ``min(v)``."""
    return -smooth_max_lower(-v, tau)


def geometry_of(scenario, *, hard_threats: bool = False, margin: float = 1.0, smoothing: float = 50.0) -> "Geometry":
    """The scenario's hard constraints beyond the keep-out circles, as a :class:`Geometry`.

    Hard circles: every threat's ``hard_radius`` (with ``hard_threats``, at least its kappa).
    No-fly pieces: the convex pieces of every no-fly zone. Area pieces: those of the
    operating area. ``margin`` (m) is kept from all of them.
    """
    circles = []
    for threat in scenario.threats:
        radius = max(threat.hard_radius or 0.0, threat.kappa if hard_threats else 0.0)
        if radius > 0:
            circles.append((threat.center, radius + margin))
    no_fly = tuple(piece for zone in scenario.no_fly_zones for piece in convex_pieces(zone.vertices))
    area = tuple(convex_pieces(scenario.operating_area)) if scenario.operating_area is not None else ()
    return Geometry(circles=tuple(circles), no_fly=no_fly, area=area, nofly_margin=margin, area_margin=margin, smoothing=smoothing)


def geometry_symbols(n_circles: int, n_nofly: int, nofly_edges: int, n_area: int, area_edges: int) -> list:
    """The NLP parameters of a :class:`Geometry` of this capacity, in :meth:`Geometry.parameters` order."""
    return [
        ca.SX.sym("circle_centers_km", n_circles, 2),
        ca.SX.sym("circle_radii_km", n_circles),
        ca.SX.sym("nofly_normals", n_nofly * nofly_edges, 2),
        ca.SX.sym("nofly_offsets_km", n_nofly * nofly_edges),
        ca.SX.sym("nofly_margin_km"),
        ca.SX.sym("area_normals", n_area * area_edges, 2),
        ca.SX.sym("area_offsets_km", n_area * area_edges),
        ca.SX.sym("area_margin_km"),
        ca.SX.sym("smoothing_km"),
    ]


def geometry_rows(X, Y, inflation, symbols: list, counts: dict, nofly_smoothing: str = "softmax") -> list:
    """The node constraints of the geometry for UAV positions ``X, Y`` (km): a list of ``(expr, lo, hi)``.

    Hard circles ``||p - c||^2 / (r + e)^2 >= 1``; no-fly pieces
    ``smooth_max_lower(n . p - o) - e - margin >= 0``; the operating area, one piece:
    ``n . p - o + margin + e <= 0``, several: ``smooth_min_upper(smooth_max_upper(...)) + margin + e <= 0``.
    ``e`` (km) is the node's inflation.
    """
    c_centers, c_radii, nf_n, nf_o, nf_margin, ar_n, ar_o, ar_margin, tau = symbols
    n_circles, n_nofly, nofly_edges = counts["n_circles"], counts["n_nofly"], counts["nofly_edges"]
    n_area, area_edges = counts["n_area"], counts["area_edges"]
    U = X.shape[0]
    e = inflation
    out = []
    if n_circles:
        out.append((ca.vertcat(*[((X[a] - c_centers[c, 0]) ** 2 + (Y[a] - c_centers[c, 1]) ** 2) / (c_radii[c] + e) ** 2
                                 for a in range(U) for c in range(n_circles)]), 1.0, np.inf))
    if n_nofly and nofly_edges:
        rows = []
        for a in range(U):
            for q in range(n_nofly):
                sl = slice(q * nofly_edges, (q + 1) * nofly_edges)
                d = nf_n[sl, 0] * X[a] + nf_n[sl, 1] * Y[a] - nf_o[sl]
                value = smooth_max_lower(d, tau) if nofly_smoothing == "softmax" else smooth_max_upper(d, tau) - tau * np.log(nofly_edges)
                rows.append(value - e - nf_margin)
        out.append((ca.vertcat(*rows), 0.0, np.inf))
    if n_area and area_edges:
        rows = []
        for a in range(U):
            d_all = [ar_n[q * area_edges : (q + 1) * area_edges, 0] * X[a] + ar_n[q * area_edges : (q + 1) * area_edges, 1] * Y[a]
                     - ar_o[q * area_edges : (q + 1) * area_edges] for q in range(n_area)]
            if n_area == 1:
                rows.append(d_all[0] + ar_margin + e)
            else:
                pieces = ca.vertcat(*[smooth_max_upper(d, tau) for d in d_all])
                rows.append(smooth_min_upper(pieces, tau) + ar_margin + e)
        out.append((ca.vertcat(*rows), -np.inf, 0.0))
    return out


def chord_row(d0x, d0y, d1x, d1y, s, eps: float = 1e-9):
    """``>= 1`` keeps a pair ``s`` apart over a step along its chords (see :func:`escape_rows`).

    ``d0``, ``d1``: the pair's offset now and after the step (its distance at both ends at
    least ``s``: the current state and node 1's separation row). CasADi expressions or floats.
    """
    now = ca.fmax(d0x**2 + d0y**2 - s**2, 0.0)
    then = ca.fmax(d1x**2 + d1y**2 - s**2, 0.0)
    return (d0x * d1x + d0y * d1y + 2 * now * then / (now + then + eps)) / s**2


def escape_rows(x, y, psi, sides, x0, y0, step, max_turn, *, pairs, min_sep, keep, keep_centres, keep_radii, symbols, counts) -> list:
    """Rows that make the executed step certifiable: the state after it keeps its escape circles.

    The safety layer (:mod:`planner.steering.safety`) takes a first step only if the state it
    leads to is *safe*: every UAV can commit to a loiter circle (a side) whose disk clears the
    static obstacles, and every pair of committed circles keeps the lockstep bounds. These
    rows ask exactly that of node 1 with the sides ``sides`` (``+1`` left, ``-1`` right; a
    parameter, the sides the current state is committed to), so that a converged plan passes
    certification. Also every pair keeps the separation over the step, both moving along their
    chords as the safety layer takes them (:func:`~planner.steering.escape.chord_separation`):
    with ``d0``, ``d1`` the pair's offsets now and at node 1 and ``s`` the separation, the
    offset at time ``t`` of the step is ``(1 - t) d0 + t d1`` and its squared length
    ``(1 - t)^2 |d0|^2 + t^2 |d1|^2 + 2 t (1 - t) d0 . d1``, at least ``s^2`` for every ``t``
    in [0, 1] exactly where ``a = |d0|^2 - s^2 >= 0`` (the current state), ``b = |d1|^2 - s^2
    >= 0`` (node 1's separation row) and ``d0 . d1 - s^2 + sqrt(a b) >= 0`` (the quadratic
    form ``[[a, c], [c, b]]``, ``c = d0 . d1 - s^2``, copositive). The row asks the last with
    the harmonic mean ``2 a b / (a + b)`` for ``sqrt(a b)``: no larger, so the row is
    sufficient, smooth where ``a + b > 0``, and exact for a pair whose distance does not
    change over the step (two UAVs in lockstep at the limit meet it, where the midpoint's
    distance with a fixed slack of ``L^2 / 4`` did not: docs/horizon.md, *The terminal node's
    weight*).

    All lengths in km; ``x, y, psi`` are node 1's positions and headings, ``x0, y0`` the
    current positions (parameters). Returns ``(expr, lo, hi)`` triples.
    """
    U = x.shape[0]
    R = step / (2 * ca.sin(max_turn / 2))
    eps = 1e-9
    centres, offsets = [], []
    for a in range(U):
        theta = psi[a] + sides[a] * max_turn / 2
        n = ca.vertcat(-ca.sin(theta), ca.cos(theta))
        offset = -sides[a] * R * n
        centres.append(ca.vertcat(x[a], y[a]) - offset)
        offsets.append(offset)
    out = []
    if pairs:
        rows, mids = [], []
        for a, b in pairs:
            w = (1 + sides[a] * sides[b]) / 2  # 1: the same side, 0: opposite sides
            dc = ca.sqrt(ca.sumsqr(centres[a] - centres[b]) + eps)
            da = ca.sqrt(ca.sumsqr(offsets[a] - offsets[b]) + eps)
            rows.append((dc - w * da - (1 - w) * 2 * R) / min_sep)
            mids.append(chord_row(x0[a] - x0[b], y0[a] - y0[b], x[a] - x[b], y[a] - y[b], min_sep))
        out.append((ca.vertcat(*rows), 1.0, np.inf))
        out.append((ca.vertcat(*mids), 1.0, np.inf))
    if keep:
        out.append((ca.vertcat(*[ca.sqrt(ca.sumsqr(centres[a] - keep_centres[a])) / (keep_radii[a] + R) for a in keep]), 1.0, np.inf))
    c_centers, c_radii, nf_n, nf_o, nf_margin, ar_n, ar_o, ar_margin, tau = symbols
    if counts["n_circles"]:
        out.append((ca.vertcat(*[ca.sqrt(ca.sumsqr(centres[a] - c_centers[c, :].T)) / (c_radii[c] + R)
                                 for a in range(U) for c in range(counts["n_circles"])]), 1.0, np.inf))
    E = counts["nofly_edges"]
    if counts["n_nofly"] and E:
        out.append((ca.vertcat(*[smooth_max_lower(nf_n[q * E : (q + 1) * E, 0] * centres[a][0] + nf_n[q * E : (q + 1) * E, 1] * centres[a][1]
                                                  - nf_o[q * E : (q + 1) * E], tau) - nf_margin - R
                                 for a in range(U) for q in range(counts["n_nofly"])]), 0.0, np.inf))
    E = counts["area_edges"]
    if counts["n_area"] and E:
        rows = []
        for a in range(U):
            d_all = [ar_n[q * E : (q + 1) * E, 0] * centres[a][0] + ar_n[q * E : (q + 1) * E, 1] * centres[a][1] - ar_o[q * E : (q + 1) * E]
                     for q in range(counts["n_area"])]
            if counts["n_area"] == 1:
                rows.append(d_all[0] + ar_margin + R)
            else:
                rows.append(smooth_min_upper(ca.vertcat(*[smooth_max_upper(d, tau) for d in d_all]), tau) + ar_margin + R)
        out.append((ca.vertcat(*rows), -np.inf, 0.0))
    return out
