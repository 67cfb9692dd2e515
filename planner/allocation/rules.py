"""The allocation's rules: Table I, which combinations are permissible, the limits of each search."""

from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np

from models._checks import MIN_UAVS, SENSOR_KINDS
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


def _describe_allowed(mask: np.ndarray) -> str:
    return "[" + ", ".join("any" if row.all() else "{" + ", ".join(k for k, ok in zip(SENSOR_KINDS, row) if ok) + "}" for row in mask) + "]"


def _no_combination(mask: np.ndarray, what: str) -> NoPermissibleCombination:
    return NoPermissibleCombination(
        f"allowed = {_describe_allowed(mask)} leaves no permissible sensor combination {what}: every kind used "
        "needs enough UAVs (AOA >= 1, TDOA >= 2, SC >= 2) and a step at least 2 measurements"
    )
