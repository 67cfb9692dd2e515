"""Writing scenarios: plain dicts in SI units and TOML text that reads back bit for bit."""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from .events import event_to_dict
from .model import Scenario


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The scenario as plain Python data in base SI units (JSON- and TOML-able).

    Keys follow the file format with base-unit keys only (``emitter`` in m, ``uav_headings``
    in rad, ``turn_rate_deg`` in deg/s). Empty names and descriptions are left out, and so
    is ``events`` when there are none (and every event field that is ``None``).
    ``scenario_from_dict(scenario_to_dict(s)) == s``.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    out: dict[str, Any] = {}
    if scenario.name:
        out["name"] = scenario.name
    if scenario.description:
        out["description"] = scenario.description
    out.update(
        speed=scenario.speed,
        dt=scenario.dt,
        turn_rate_deg=scenario.turn_rate_deg,
        clearance=scenario.clearance,
        information=scenario.information,
        min_separation=scenario.min_separation,
    )
    noise = scenario.noise
    out["noise"] = {
        "sigma_aoa": noise.sigma_aoa,
        "sigma_tdoa": noise.sigma_tdoa,
        "sigma_sc": noise.sigma_sc,
        "gamma": noise.gamma,
        "scan_rate": noise.scan_rate,
    }
    teams = []
    for team in scenario.teams:
        entry: dict[str, Any] = {"name": team.name} if team.name else {}
        entry.update(
            emitter=team.emitter.tolist(),
            initial_guess=team.initial_guess.tolist(),
            uav_positions=team.uav_positions.tolist(),
            sensors=team.sensors if team.is_dynamic else list(team.sensors),
            beta=team.beta,
            hard_radius=team.hard_radius,
            uav_headings=team.uav_headings.tolist(),
        )
        teams.append(entry)
    out["teams"] = teams
    out["threats"] = [
        {"center": t.center.tolist(), "kappa": t.kappa, **({"hard_radius": t.hard_radius} if t.hard_radius is not None else {})}
        for t in scenario.threats
    ]
    if scenario.no_fly_zones:
        out["no_fly_zones"] = [{**({"name": z.name} if z.name else {}), "vertices": z.vertices.tolist()} for z in scenario.no_fly_zones]
    if scenario.operating_area is not None:
        out["operating_area"] = {"vertices": scenario.operating_area.tolist()}
    if scenario.events:
        out["events"] = [event_to_dict(e) for e in scenario.events]
    return out


def _toml_string(text: str) -> str:
    escapes = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}
    out = []
    for ch in text:
        if ch in escapes:
            out.append(escapes[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"cannot write a non-finite number {value} to a scenario file")
        return repr(value)  # shortest text that parses back to the same float
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(v, (list, tuple)) for v in value):
            return "[\n" + "".join(f"    {_toml_value(v)},\n" for v in value) + "]"
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} {value!r} to a scenario file")


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_\-]+", key) else _toml_string(key)


def _toml_table(table: Mapping[str, Any]) -> list[str]:
    """``key = value`` lines of one table's plain values (sub-tables are written separately)."""
    return [
        f"{_toml_key(k)} = {_toml_value(v)}"
        for k, v in table.items()
        if not isinstance(v, Mapping) and not (isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v))
    ]


def dump_scenario_toml(scenario: Scenario) -> str:
    """The scenario as TOML text in base SI units; ``load_scenario`` reads it back exactly.

    Floats are written as their shortest round-tripping decimal, so
    ``load(dump(s)) == s`` holds bit for bit.
    """
    data = scenario_to_dict(scenario)
    lines = [
        "# uavplan scenario written by planner.scenario.dump_scenario_toml.",
        "# Base units: m, s, rad (turn_rate_deg in deg/s). Format: docs/scenario-format.md.",
        "",
    ]
    lines += _toml_table(data)
    for key, value in data.items():
        if isinstance(value, Mapping):
            lines += ["", f"[{_toml_key(key)}]", *_toml_table(value)]
        elif isinstance(value, list) and value and all(isinstance(x, Mapping) for x in value):
            for item in value:
                lines += ["", f"[[{_toml_key(key)}]]", *_toml_table(item)]
    return "\n".join(lines) + "\n"


def save_scenario(scenario: Scenario, path: str | os.PathLike) -> None:
    """Write :func:`dump_scenario_toml` output to ``path`` (UTF-8), atomically.

    The text goes to a temporary file next to ``path`` that then replaces it
    (:mod:`planner._atomic`): an interrupted save leaves the old file or the new one whole.
    """
    from .._atomic import atomic_write_text

    atomic_write_text(path, dump_scenario_toml(scenario))

