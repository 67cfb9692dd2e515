"""Restricted airspace: no-fly zones and the operating area, as validated simple polygons.

A :class:`NoFlyZone` is a simple polygon (convex or not) that no UAV may enter; the
scenario's ``operating_area`` is a simple polygon every UAV must stay inside. Both are
checked when built: at least three finite vertices, no two edges crossing or touching
(other than neighbours at their shared vertex), a non-zero area.

>>> NoFlyZone(vertices=[(0, 0), (1000, 0), (0, 1000)], name="R-101").name
'R-101'
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models._checks import check_extent

from .geometry import points_in_polygon, polygon_area, self_intersection

__all__ = ["NoFlyZone", "as_polygon", "check_start_positions"]


def as_polygon(name: str, value) -> np.ndarray:
    """``value`` as a read-only ``(n, 2)`` array of a simple polygon's vertices, or raise naming ``name``."""
    try:
        V = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} vertices must be an (n, 2) array of numbers (m), got {type(value).__name__} {value!r}") from exc
    if V.ndim != 2 or V.shape[1] != 2:
        raise ValueError(f"{name} vertices must be an (n, 2) array of [x, y] points (m), got shape {V.shape}")
    if V.shape[0] < 3:
        raise ValueError(f"{name} vertices must hold at least 3 points to bound an area, got {V.shape[0]}")
    if not np.all(np.isfinite(V)):
        raise ValueError(f"{name} vertices must be finite numbers (m), got {V.tolist()}")
    check_extent(name, V)  # larger coordinates cannot give finite distances
    if np.allclose(V[0], V[-1]) and V.shape[0] > 3:
        V = V[:-1]  # a closing vertex repeated at the end is the same polygon
    hit = self_intersection(V)
    if hit is not None:
        i, j = hit
        n = V.shape[0]
        raise ValueError(
            f"{name} vertices do not form a simple polygon: edge {i} ({V[i].tolist()} to {V[(i + 1) % n].tolist()}) and "
            f"edge {j} ({V[j].tolist()} to {V[(j + 1) % n].tolist()}) intersect"
        )
    if abs(polygon_area(V)) <= 1e-6:
        raise ValueError(f"{name} vertices enclose no area (all on one line)")
    V.setflags(write=False)
    return V


@dataclass(frozen=True, eq=False)
class NoFlyZone:
    """Airspace no UAV may enter: a simple polygon, convex or not.

    Parameters
    ----------
    vertices : (n, 2) array, m
        The polygon's corners in order (either orientation), ``n >= 3``; the closing edge
        back to the first is implied.
    name : str, optional
        How messages, plots and exports call the zone (e.g. ``"R-101"``).
    """

    vertices: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a string, got {type(self.name).__name__} {self.name!r}")
        label = f"no-fly zone {self.name!r}" if self.name else "no-fly zone"
        object.__setattr__(self, "vertices", as_polygon(label, self.vertices))

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self.name == other.name and np.array_equal(self.vertices, other.vertices)

    def __hash__(self) -> int:
        return hash((self.name, self.vertices.tobytes()))

    def label(self, index: int) -> str:
        """``'no_fly_zones[2] ("R-101")'``: how errors name this zone."""
        return f'no_fly_zones[{index}] ("{self.name}")' if self.name else f"no_fly_zones[{index}]"


def check_start_positions(points: np.ndarray, labels: list[str], zones, threats, operating_area, min_separation: float) -> None:
    """Refuse start positions inside a zone or a hard threat circle, outside the area, or too close together."""
    for z, zone in enumerate(zones):
        inside = np.flatnonzero(points_in_polygon(points, zone.vertices))
        if inside.size:
            a = int(inside[0])
            raise ValueError(f"{labels[a]} = {points[a].tolist()} starts inside {zone.label(z)}: a UAV must start outside every no-fly zone")
    for l, threat in enumerate(threats):
        if threat.hard_radius:
            d = np.hypot(*(points - threat.center).T)
            inside = np.flatnonzero(d < threat.hard_radius)
            if inside.size:
                a = int(inside[0])
                raise ValueError(
                    f"{labels[a]} = {points[a].tolist()} starts {d[a]:.1f} m from threats[{l}].center, inside its "
                    f"hard_radius = {threat.hard_radius} m"
                )
    if operating_area is not None:
        outside = np.flatnonzero(~points_in_polygon(points, operating_area))
        if outside.size:
            a = int(outside[0])
            raise ValueError(f"{labels[a]} = {points[a].tolist()} starts outside the operating_area")
    if min_separation > 0 and len(points) > 1:
        D = np.hypot(*(points[:, None, :] - points[None, :, :]).transpose(2, 0, 1))
        D[np.tril_indices(len(points))] = np.inf
        a, b = np.unravel_index(np.argmin(D), D.shape)
        if D[a, b] < min_separation:
            raise ValueError(
                f"{labels[a]} and {labels[b]} start {D[a, b]:.1f} m apart, closer than min_separation = {min_separation} m "
                f"(set min_separation = 0 for the paper's soft collision factor alone)"
            )
