"""Scenarios: UAV teams, their emitters, ground threats and noise, validated; TOML files.

A :class:`Scenario` is the complete, validated input of a simulation: one or more
:class:`Team` objects (each hunting one emitter), the ground :class:`Threat` circles every UAV
keeps away from, the :class:`models.NoiseModel` and the flight limits. All three are frozen
dataclasses checked in ``__post_init__``; their arrays are read-only numpy arrays and they
compare by value, so ``load_scenario(p) == load_scenario(p)``.

Scenario files are TOML (``docs/scenario-format.md`` documents the format). They are read with
:mod:`tomllib` only, so loading never executes code. Quantities are stored in SI units
(metres, seconds, radians); a file may also write a quantity in kilometres or degrees by
adding a unit suffix to its key (``emitter_km``, ``uav_headings_deg``, ...).

Examples
--------
>>> from models import NoiseModel
>>> team = Team(emitter=[0, 0], initial_guess=[1000, -500], uav_positions=[[30e3, 0], [30e3, 2e3]],
...             sensors=("AOA", "AOA"), beta=5, hard_radius=5e3)
>>> scenario = Scenario(teams=(team,), threats=(Threat([15e3, 3e3], 500),),
...                     noise=NoiseModel(sigma_aoa=1e-6, sigma_tdoa=1e-3, sigma_sc=1e-7))
>>> scenario.n_uavs, scenario.step_length
(2, 30.0)
>>> scenario_from_dict(scenario_to_dict(scenario)) == scenario
True
"""

from .errors import ScenarioError, ScenarioTypeError
from .model import DYNAMIC, INFORMATION_MODES, Scenario, Team, Threat, n_measurements
from .reader import load_scenario, scenario_from_dict
from .zones import NoFlyZone
from .writer import dump_scenario_toml, save_scenario, scenario_to_dict

__all__ = [
    "DYNAMIC",
    "INFORMATION_MODES",
    "Team",
    "Threat",
    "NoFlyZone",
    "Scenario",
    "ScenarioError",
    "ScenarioTypeError",
    "n_measurements",
    "load_scenario",
    "save_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "dump_scenario_toml",
]
