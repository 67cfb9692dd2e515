"""Faults that fall due: the scenario's events (planner.scenario.events) indexed by step.

:class:`EventSchedule` answers, for index ``k``, which UAVs are lost now, which sensors are
out, which measurements are wild and how noisy every UAV's reported position is
(:class:`Faults`). The loop's other stages read that answer; nothing else looks at events.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models._checks import MIN_UAVS
from models.noise import GAMMA, SCAN_RATE, SIGMA_AOA, SIGMA_SC, SIGMA_TDOA
from models.sensors import BLOCK_ORDER, uav_indices

from ..scenario.events import GpsNoise, MeasurementOutlier, SensorDropout, UavLost


@dataclass(frozen=True)
class Faults:
    """What the events say about index ``k``.

    Attributes
    ----------
    lost : tuple of int
        UAVs lost at ``k`` (scenario-wide indices).
    dropped : dict
        UAV -> the kinds out at ``k`` (``None``: every kind); empty when nothing is out.
    outliers : tuple of (uav, sigmas)
        Measurements of ``k`` that are off by ``sigmas`` standard deviations.
    gps_sigma : (U,) ndarray or None, m
        Standard deviation of each UAV's reported position (``None``: exact).
    reported : (U, 2) ndarray, m
        The positions the planner and the estimator see (the true ones without GPS noise).
    """

    lost: tuple
    dropped: dict
    outliers: tuple
    gps_sigma: np.ndarray | None
    reported: np.ndarray


class EventSchedule:
    """The scenario's events, indexed for cheap per-step look-ups.

    GPS noise draws from ``rng``, a stream of its own, so that injecting it leaves the
    measurement noise of the run as it was.
    """

    def __init__(self, events, n_uavs: int, rng: np.random.Generator | None):
        self.lost: dict[int, list[int]] = {}
        self.outliers: dict[int, list[tuple[int, float]]] = {}
        self.dropouts: list[SensorDropout] = []
        self.gps: list[GpsNoise] = []
        for event in events:
            if isinstance(event, UavLost):
                self.lost.setdefault(event.step, []).append(event.uav)
            elif isinstance(event, MeasurementOutlier):
                self.outliers.setdefault(event.step, []).append((event.uav, event.sigmas))
            elif isinstance(event, SensorDropout):
                self.dropouts.append(event)
            elif isinstance(event, GpsNoise):
                self.gps.append(event)
        self.n_uavs = n_uavs
        self.rng = rng if self.gps else None

    def due(self, k: int, true_positions: np.ndarray) -> Faults:
        """The faults of index ``k``, with the positions the UAVs report."""
        sigma = self.gps_sigma(k) if self.rng is not None else None
        if sigma is None:
            reported = true_positions
        else:
            reported = true_positions + sigma[:, None] * self.rng.standard_normal((self.n_uavs, 2))
        return Faults(
            lost=tuple(self.lost.get(k, ())),
            dropped=self.dropped(k) if self.dropouts else {},
            outliers=tuple(self.outliers.get(k, ())),
            gps_sigma=sigma,
            reported=reported,
        )

    def dropped(self, k: int) -> dict[int, frozenset | None]:
        """UAV -> the kinds out at ``k`` (``None``: every kind)."""
        out: dict[int, frozenset | None] = {}
        for d in self.dropouts:
            if d.active_at(k):
                if d.kind is None or out.get(d.uav, frozenset()) is None:
                    out[d.uav] = None
                else:
                    out[d.uav] = out.get(d.uav, frozenset()) | {d.kind}
        return out

    def gps_sigma(self, k: int) -> np.ndarray | None:
        """(U,) standard deviation of each UAV's reported position at ``k`` (None: exact)."""
        var = None
        for g in self.gps:
            if g.sigma > 0 and g.active_at(k):
                var = np.zeros(self.n_uavs) if var is None else var
                if g.uav is None:
                    var += g.sigma**2
                else:
                    var[g.uav] += g.sigma**2
        return None if var is None else np.sqrt(var)


def outlier_offset(kinds: tuple[str, ...], P: np.ndarray, emitter: np.ndarray, noise_vec: np.ndarray, j: int, sigmas: float) -> np.ndarray:
    """Error of every stacked value when UAV ``j``'s own raw observation is off by ``sigmas`` sigma.

    The raw observations behind the values (``models.sensors``): an AOA bearing with
    variance ``sigma_A^2 r^gamma``; a TDOA arrival time, as a range, with ``sigma_TD^2
    r^gamma`` (the values are differences to the first TDOA UAV); an SC beam-passage time,
    as an angle, with ``omega^2 sigma_S^2 r^gamma`` (the values are differences of
    consecutive SC UAVs).
    """
    r_gamma_half = float(np.hypot(*(P[j] - emitter))) ** (0.5 * noise_vec[GAMMA])
    scale = {
        "AOA": noise_vec[SIGMA_AOA],
        "TDOA": noise_vec[SIGMA_TDOA],
        "SC": noise_vec[SCAN_RATE] * noise_vec[SIGMA_SC],
    }[kinds[j]]
    error = sigmas * scale * r_gamma_half
    blocks = []
    for kind in BLOCK_ORDER:
        members = uav_indices(kinds, kind)
        n = len(members)
        if n < MIN_UAVS[kind]:
            continue
        block = np.zeros(n if kind == "AOA" else n - 1)
        if kind == kinds[j]:
            p = members.index(j)
            if kind == "AOA":
                block[p] = error
            elif kind == "TDOA":
                if p == 0:
                    block[:] = -error  # the reference: every range difference moves
                else:
                    block[p - 1] = error
            else:  # SC: alpha_m = theta_{m+1} - theta_m
                if p >= 1:
                    block[p - 1] += error
                if p <= n - 2:
                    block[p] -= error
        blocks.append(block)
    return np.concatenate(blocks) if blocks else np.zeros(0)

