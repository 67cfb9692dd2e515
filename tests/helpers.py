"""Small synthetic scenarios shared by the planner tests."""

import numpy as np

from models import NoiseModel
import math

PAPER_NOISE = NoiseModel(sigma_aoa=2 * math.pi * 1e-5 / 180, sigma_tdoa=0.0015, sigma_sc=1e-7, gamma=0.8, scan_rate=math.pi)


def close_scenario(sensors=("SC", "SC", "SC"), *, distance=7000.0, hard_radius=5000.0, beta=5.0, information="instantaneous", threats=()):
    """One team a few km from its emitter, so the keep-out matters within a few hundred steps."""
    from planner import Scenario, Team, Threat

    angles = np.deg2rad([80.0, 95.0, 110.0])[: len(sensors)]
    uavs = distance * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    team = Team(
        emitter=[0.0, 0.0],
        initial_guess=[300.0, -200.0],
        uav_positions=uavs,
        sensors=sensors,
        beta=beta,
        hard_radius=hard_radius,
    )
    return Scenario(teams=(team,), threats=tuple(Threat(c, k) for c, k in threats), noise=PAPER_NOISE, information=information)
