"""Numeric planning algorithms of uavplan: scenario, steering, allocation, estimation, simulation.

>>> from planner import load_scenario, simulate          # doctest: +SKIP
>>> result = simulate(load_scenario("examples/scenarios/fig1a_sc_sc.toml"), steps=500)  # doctest: +SKIP
"""

from .allocation import TABLE_I, allocate, permissible_combinations
from .estimation import LOSSES, EmitterEstimate, HybridMLE, fisher_information, hybrid_mle
from .horizon import HorizonPlan, RecedingHorizonPlanner
from .montecarlo import MonteCarloSummary, montecarlo
from .myopic import MyopicPlan, MyopicPlanner
from .scenario import Scenario, ScenarioError, Team, Threat, dump_scenario_toml, load_scenario, scenario_from_dict, scenario_to_dict
from .simulation import SimulationResult, simulate

__all__ = [
    "Team",
    "Threat",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "dump_scenario_toml",
    "simulate",
    "SimulationResult",
    "allocate",
    "permissible_combinations",
    "TABLE_I",
    "hybrid_mle",
    "HybridMLE",
    "EmitterEstimate",
    "fisher_information",
    "LOSSES",
    "MyopicPlanner",
    "MyopicPlan",
    "RecedingHorizonPlanner",
    "HorizonPlan",
    "montecarlo",
    "MonteCarloSummary",
]
