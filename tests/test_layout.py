"""The package layout: layers that import only downwards, no import circles, old paths still working.

The layers (README, "Module map")::

    models -> utilities -> scenario -> steering | estimation | allocation -> results
           -> closed_loop -> plotting -> studies -> cli

Every import is counted, also the ones inside functions: a lazy import that goes upwards or
closes a circle is still a circle.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

LAYERS = [
    ("models",),
    ("planner._atomic", "planner._kernel", "planner.data"),
    ("planner.scenario",),
    ("planner.steering", "planner.estimation", "planner.allocation"),
    ("planner.results",),
    ("planner.closed_loop",),
    ("planner.plotting",),
    ("planner.studies",),
    ("planner.cli", "planner.__main__"),
]
FACADE = {"planner", "planner._legacy"}  # the package itself re-exports every layer


def _modules() -> dict[str, Path]:
    out = {}
    for top in ("models", "planner"):
        for path in sorted((ROOT / top).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _package_of(name: str) -> str:
    path = MODULES[name]
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _imports(name: str) -> set[str]:
    """Every module of models/ and planner/ that ``name`` imports (anywhere in its body)."""
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package_of(name).split(".")
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # "from package import submodule" imports the submodule (and the package's __init__,
            # which is what importing any of its submodules does anyway); other names, the module.
            subs = [f"{module}.{alias.name}" for alias in node.names if f"{module}.{alias.name}" in MODULES]
            targets = subs if len(subs) == len(node.names) else [module] + subs
        else:
            continue
        for target in targets:
            while target and target not in MODULES:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _layer(name: str) -> int | None:
    for rank, prefixes in enumerate(LAYERS):
        if any(name == p or name.startswith(p + ".") for p in prefixes):
            return rank
    return None


def test_every_module_has_a_layer():
    assert [m for m in MODULES if m not in FACADE and _layer(m) is None] == []


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m not in FACADE))
def test_modules_import_only_their_own_layer_or_below(name):
    upward = sorted(t for t in _imports(name) if t in FACADE or (_layer(t) or 0) > _layer(name))
    assert upward == [], f"{name} (layer {_layer(name)}) imports {upward}"


def test_models_never_import_planner():
    for name in MODULES:
        if name.startswith("models"):
            assert not any(t.startswith("planner") for t in _imports(name)), name


def test_there_are_no_import_circles():
    graph = {name: _imports(name) for name in MODULES if name not in FACADE}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt in FACADE:
                continue
            if state.get(nxt) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(nxt):] + [nxt]))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_the_checker_sees_a_circle_and_an_upward_import():
    # The two rules above must be able to fail: a lazy import inside a function counts.
    assert "planner.results.simulation_result" in _imports("planner.results")
    assert _layer("planner.cli.commands") > _layer("planner.closed_loop.simulate")
    assert any(t.startswith("planner.closed_loop") for t in _imports("planner.cli.common"))  # a function-level import


OLD_PATHS = {
    "planner.scenario": ["Team", "Threat", "Scenario", "ScenarioError", "load_scenario", "dump_scenario_toml", "scenario_from_dict", "scenario_to_dict"],
    "planner.events": ["UavLost", "SensorDropout", "MeasurementOutlier", "GpsNoise", "event_from_dict", "event_to_dict", "EVENT_TYPES"],
    "planner.kinematics": ["keep_out_step", "turn_radius", "limit_turn", "safety_slack", "wrap_angle"],
    "planner.myopic": ["MyopicPlanner", "MyopicPlan", "build_steering", "GRADIENTS"],
    "planner.horizon": ["RecedingHorizonPlanner", "HorizonPlan", "default_blocks", "DEFAULT_IPOPT"],
    "planner.estimation": ["hybrid_mle", "HybridMLE", "EmitterEstimate", "fisher_information", "LOSSES"],
    "planner.simulation": ["simulate", "SimulationResult", "MODES"],
    "planner.results_io": ["save_result", "load_result", "save_result_file", "load_result_file", "result_summary", "to_json_value", "from_json_value"],
    "planner.export": ["export", "parse_origin", "local_to_geodetic", "waypoint_indices"],
    "planner.comparison": ["compare_results", "format_table", "DEFAULT_TARGET_AREA", "time_to_target"],
    "planner.montecarlo": ["montecarlo", "MonteCarloSummary", "CampaignMismatchError", "run_seed"],
    "planner.plotting": ["plot_trajectories", "plot_metrics", "plot_allocation", "plot_comparison", "animate_trajectories", "save_figure", "cumulative_fim", "error_ellipse", "angular_separations", "closest_approach"],
    "planner.allocation": ["allocate", "permissible_combinations", "TABLE_I", "is_permissible"],
    "planner.cli": ["main", "build_parser", "demo_scenario_path"],
}


@pytest.mark.parametrize("path", sorted(OLD_PATHS))
def test_old_import_paths_of_public_names_keep_working(path):
    module = importlib.import_module(path)
    missing = [name for name in OLD_PATHS[path] if not hasattr(module, name)]
    assert missing == []
    exec(f"from {path} import {', '.join(OLD_PATHS[path])}", {})  # the statement form too
