"""``jit="auto"``, the horizon planner's default: compiled callbacks where the cache has them, else the
virtual machine while they compile in the background, then the compiled ones, the numbers unchanged.

The suite runs with ``UAVPLAN_JIT=off`` (conftest); these tests set it back, each with its own
empty cache, and compile small NLPs (3 UAVs, 3 nodes: about a second each).
"""

import os
import time

import numpy as np
import pytest

from planner import RecedingHorizonPlanner, simulate
from planner.scenario.layout import check_plan_inputs
from planner.steering import jit as jit_module
from planner.steering import stagewise_jit as sj
from planner.steering import stagewise_nlp as sw

from helpers import close_scenario

pytestmark = pytest.mark.skipif(jit_module.compiler_available() is None, reason="no C compiler")

HORIZON = 3
STEPS = 12


@pytest.fixture
def auto(monkeypatch, tmp_path):
    """``jit="auto"`` enabled, an empty cache in ``tmp_path``, solvers polling for libraries at every call."""
    monkeypatch.delenv("UAVPLAN_JIT", raising=False)
    monkeypatch.setenv("UAVPLAN_JIT_CACHE", str(tmp_path))
    monkeypatch.setattr(sj, "BUILD_POLL", 0.0)
    sw.build_stagewise.cache_clear()  # problems of other tests hold other caches' libraries
    yield tmp_path
    sw.build_stagewise.cache_clear()


def _scenario():
    return close_scenario(("SC", "SC", "AOA"), distance=5600.0)


def _wait_for_libraries(cache, timeout=120.0):
    """Until no background build is under way in ``cache``; the libraries built."""
    t0 = time.monotonic()
    while any(p.suffix == ".building" for p in cache.iterdir()):
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"background build not done after {timeout} s: {sorted(p.name for p in cache.iterdir())}")
        time.sleep(0.1)
    return sorted(p for p in cache.iterdir() if p.suffix == ".so")


def _positions(planner_kwargs):
    scenario = _scenario()
    planner = RecedingHorizonPlanner(scenario, horizon=HORIZON, **planner_kwargs)
    result = simulate(scenario, steps=STEPS, mode="horizon", seed=0, planner=planner)
    return result, planner


def test_auto_is_the_default_and_compiles_in_the_background(auto):
    scenario = _scenario()
    planner = RecedingHorizonPlanner(scenario, horizon=HORIZON)
    assert planner.jit == "auto"
    P = scenario.uav_positions
    H = scenario.uav_headings
    S = np.array([t.initial_guess for t in scenario.teams])
    sensors = tuple(k for t in scenario.teams for k in t.sensors)
    first = planner.plan(P, H, S, sensors)  # cold (IPOPT); the fatrop solver is created with the next
    second = planner.plan(first.positions, first.headings, S, sensors)
    assert second.warm_started and second.solver == "fatrop"
    assert not second.jit  # the library was not there: the virtual machine, with no wait
    assert list(auto.glob("*.building")), "a background build is under way"
    libraries = _wait_for_libraries(auto)
    assert len(libraries) == 1 and not list(auto.glob("*.failed"))
    assert [p for p in auto.iterdir() if p.is_dir()] == []  # its sources removed
    third = planner.plan(second.positions, second.headings, S, sensors)
    assert third.solver == "fatrop" and third.jit and planner.jit_used  # switched to the library


def test_a_run_that_switches_mid_way_flies_what_the_virtual_machine_flies(auto):
    """The compiled callbacks compute the VM's numbers to the last bit, so switching changes nothing.

    The first run starts on an empty cache (the VM, then the library once built); the second finds
    the library and runs compiled throughout. Both fly the waypoints of a VM-only run exactly.
    """
    vm, vm_planner = _positions({"jit": False})
    assert vm.metadata["jit"] is False and vm.metadata["jit_steps"] == 0
    first, _ = _positions({})
    _wait_for_libraries(auto)
    second, _ = _positions({})
    # The second run's fatrop plans are all compiled (its IPOPT solves and fallbacks never are).
    assert 0 < second.metadata["jit_steps"] and second.metadata["jit"] is True
    assert first.metadata["jit_steps"] < second.metadata["jit_steps"]
    np.testing.assert_array_equal(first.positions, vm.positions)
    np.testing.assert_array_equal(second.positions, vm.positions)
    np.testing.assert_array_equal(second.solver_iterations, vm.solver_iterations)


def test_a_failed_build_keeps_the_virtual_machine_and_is_not_retried(auto, monkeypatch, tmp_path_factory):
    fake = tmp_path_factory.mktemp("bin") / "cc"
    fake.write_text("#!/bin/sh\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    result, planner = _positions({})
    _wait_for_libraries(auto)
    assert list(auto.glob("*.failed")) and not list(auto.glob("*.so"))
    assert result.metadata["jit_steps"] == 0
    again, _ = _positions({})
    assert again.metadata["jit_steps"] == 0 and not list(auto.glob("*.building"))  # no second build
    np.testing.assert_array_equal(again.positions, result.positions)


def test_auto_is_off_where_it_cannot_apply(auto, monkeypatch):
    scenario = _scenario()
    assert RecedingHorizonPlanner(scenario, solver="ipopt").jit is False  # IPOPT runs the VM: "auto" is no error
    monkeypatch.setenv("UAVPLAN_JIT", "off")
    assert RecedingHorizonPlanner(scenario).jit is False
    monkeypatch.delenv("UAVPLAN_JIT")
    monkeypatch.setattr(jit_module, "compiler_available", lambda: None)
    assert RecedingHorizonPlanner(scenario).jit is False
    with pytest.raises(ValueError, match="jit applies to solver='fatrop'"):
        RecedingHorizonPlanner(scenario, solver="ipopt", jit=True)
    with pytest.raises(TypeError, match="jit must be True, False or 'auto'"):
        RecedingHorizonPlanner(scenario, jit="on")


def test_a_lock_left_by_a_build_that_died_is_taken_over(auto):
    """A ``.building`` lock older than STALE_BUILD is from a build that died: a new build starts; a fresh one is left alone."""
    scenario = _scenario()
    planner = RecedingHorizonPlanner(scenario, horizon=HORIZON)
    P, H, S, ts, priors = check_plan_inputs(planner.layout, scenario.uav_positions, scenario.uav_headings,
                                            np.array([t.initial_guess for t in scenario.teams]),
                                            tuple(k for t in scenario.teams for k in t.sensors), None)
    problem = planner.problem(ts)
    source = sw.weighted_nlp(problem.nlp, problem.control_index)
    opts = {"print_time": False, "error_on_fail": False, "equality": problem.equality, "structure_detection": "auto",
            "fatrop": dict(sw.STAGEWISE_FATROP), "expand": True}
    target = jit_module.library_path(source, "probe", "fatrop")
    lock = target.with_suffix(".building")
    lock.touch()
    assert jit_module.background_build(source, "probe", "fatrop", opts) == target  # under way elsewhere: wait for it
    assert lock.exists() and not [p for p in auto.iterdir() if p.is_dir()]
    old = time.time() - jit_module.STALE_BUILD - 10
    os.utime(lock, (old, old))
    assert jit_module.background_build(source, "probe", "fatrop", opts) == target
    assert _wait_for_libraries(auto) == [target]


def test_compile_builds_what_the_planner_starts_with_so_a_run_never_waits(auto):
    """RecedingHorizonPlanner.compile: every NLP the run meets at its start is in the cache afterwards, so a run
    with jit="auto" starts no background build and plans compiled from its first fatrop solve."""
    scenario = _scenario()
    planner = RecedingHorizonPlanner(scenario, horizon=HORIZON, circle_horizon=2)
    lines = []
    done = planner.compile(progress=lines.append)
    assert [(d["label"], d["nodes"]) for d in done] == [("team 1", 3), ("team 1", 2)]  # one team: no team planners
    assert all(d["library"] is not None and os.path.exists(d["library"]) and not d["cached"] for d in done)
    assert lines == ["team 1, 3 nodes: compiling...", "team 1, 2 nodes: compiling..."]
    assert [d["cached"] for d in planner.compile()] == [True, True]
    result = simulate(scenario, steps=STEPS, mode="horizon", seed=0, planner=RecedingHorizonPlanner(scenario, horizon=HORIZON, circle_horizon=2))
    assert not list(auto.glob("*.building"))  # nothing left to build
    # jit=True compiles (here: finds) each library before its first solve: every fatrop plan compiled.
    waited = simulate(scenario, steps=STEPS, mode="horizon", seed=0, planner=RecedingHorizonPlanner(scenario, horizon=HORIZON, circle_horizon=2, jit=True))
    assert result.metadata["jit_steps"] == waited.metadata["jit_steps"] > 0
    np.testing.assert_array_equal(result.positions, waited.positions)
    with pytest.raises(ValueError, match="solver='fatrop'"):
        RecedingHorizonPlanner(scenario, solver="ipopt").compile()


def test_a_library_that_does_not_load_leaves_the_virtual_machine(auto):
    """A file in the cache that is no library (copied from another machine, truncated): a warning, then the VM, the same plans."""
    vm, _ = _positions({"jit": False})
    _positions({})
    (library,) = _wait_for_libraries(auto)
    library.write_bytes(b"not a shared library")
    sw.build_stagewise.cache_clear()
    broken, planner = _positions({})
    assert broken.metadata["jit_steps"] == 0 and not planner.jit_used
    np.testing.assert_array_equal(broken.positions, vm.positions)


def test_a_cached_solver_builds_nothing_symbolic(monkeypatch):
    """Asking for a solver that exists (every solve does) builds no NLP: the weighted NLP is made once, when the solver
    is (a regression of 2026-12-24 rebuilt it at every solve, 0.5 ms a call)."""
    built = []
    real = sw.weighted_nlp
    monkeypatch.setattr(sw, "weighted_nlp", lambda *a, **k: built.append(1) or real(*a, **k))
    sw.build_stagewise.cache_clear()  # a problem of another test may have its solver already
    scenario = _scenario()
    planner = RecedingHorizonPlanner(scenario, horizon=HORIZON, jit=False)
    P, H, S, ts, _ = check_plan_inputs(planner.layout, scenario.uav_positions, scenario.uav_headings,
                                       np.array([t.initial_guess for t in scenario.teams]), tuple(k for t in scenario.teams for k in t.sensors), None)
    problem = planner.problem(ts)
    first = problem.solver("fatrop", planner._form.options)
    assert len(built) == 1
    for _ in range(3):
        assert problem.solver("fatrop", planner._form.options) is first
        problem.solver_kernel("fatrop", planner._form.options)
    assert len(built) == 1
    sw.build_stagewise.cache_clear()


def test_compile_builds_a_dynamic_teams_nlp_as_the_run_meets_it(auto):
    """A dynamic team's kinds are NLP parameters (masked in the structure, one per UAV): compile builds that structure,
    and a run, whatever its allocations, starts no build."""
    from conftest import load

    full = load("fig2_dynamic.toml")
    scenario = full.replace(teams=(full.teams[0],), events=())
    assert scenario.teams[0].is_dynamic
    done = RecedingHorizonPlanner(scenario, horizon=2).compile()
    assert len(done) == 1 and done[0]["library"] is not None
    result = simulate(scenario, steps=STEPS, mode="horizon", seed=0, planner=RecedingHorizonPlanner(scenario, horizon=2))
    assert not list(auto.glob("*.building")) and len(list(auto.glob("*.so"))) == 1
    assert result.metadata["jit_steps"] > 0
