"""Shared fixtures: the paper's scenarios and small synthetic ones."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from models import NoiseModel

# The horizon planner's default jit="auto" compiles each NLP structure it meets in the
# background: the suite would start dozens of minute-long compilations. Here "auto" is the
# virtual machine; the tests of "auto" itself set UAVPLAN_JIT back (test_jit_auto.py).
os.environ["UAVPLAN_JIT"] = "off"

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"

PAPER_NOISE = NoiseModel(sigma_aoa=2 * math.pi * 1e-5 / 180, sigma_tdoa=0.0015, sigma_sc=1e-7, gamma=0.8, scan_rate=math.pi)


@pytest.fixture(scope="session")
def paper_noise() -> NoiseModel:
    return PAPER_NOISE


@pytest.fixture(scope="session")
def scenario_dir() -> Path:
    return SCENARIOS


def load(name: str):
    from planner import load_scenario

    return load_scenario(SCENARIOS / name)


@pytest.fixture(scope="session")
def fig1a():
    return load("fig1a_sc_sc.toml")


@pytest.fixture(scope="module")
def fig1a_state():
    """A state of fig1a 60 steps in (both teams approaching, some 30 km apart), with some information gathered."""
    import numpy as np

    from planner import simulate

    scenario = load("fig1a_sc_sc.toml")
    r = simulate(scenario, steps=60, seed=0)
    k = 60
    priors = np.stack([np.eye(2) * 1e-6, np.eye(2) * 1e-6])
    return scenario, (r.positions[k], r.headings[k], r.estimates[k], tuple(kk for t in scenario.teams for kk in t.sensors), priors)


@pytest.fixture(scope="session")
def fig1d():
    return load("fig1d_tdoa_aoa.toml")


@pytest.fixture(scope="session")
def fig1e():
    return load("fig1e_mixed.toml")


@pytest.fixture(scope="session")
def fig2():
    return load("fig2_dynamic.toml")
