"""Compile a horizon planner's NLP callbacks now, before a mission, instead of in the background on first use.

With ``jit="auto"`` (the default) a structure the cache lacks is solved in CasADi's virtual
machine while it compiles in the background, one to two minutes for the joint NLP of 2
teams of 3. :func:`compile_callbacks` builds, and waits for, every structure a planner starts
with: its own NLP (each team's kinds as the scenario gives them; a dynamic team's are
parameters), each team's NLP where it plans the teams apart (``split_teams``), and the same
with ``circle_horizon`` nodes where it has that option. A mission then runs compiled from its
first fatrop solve. Structures met later (a UAV lost, a kind dropped from a fixed team) are
not foreseen; ``jit="auto"`` builds those when they come. ``uavplan compile`` is this on the
command line.
"""

from __future__ import annotations

import time


def _jobs(planner) -> list:
    """``(label, planner, team_sensors)`` for every NLP ``planner`` starts with (its teams' planners too)."""
    teams = planner.scenario.teams
    names = [team.name or f"team {i + 1}" for i, team in enumerate(teams)]
    # A dynamic team's kinds are parameters of the NLP (its structure has them masked): any kinds, one per UAV.
    kinds = tuple(("SC",) * team.n_uavs if team.is_dynamic else tuple(team.sensors) for team in teams)
    jobs = [("every team" if len(kinds) > 1 else names[0], planner, kinds)]
    for name, team_kinds, team_planner in zip(names, kinds, planner.team_planners()):
        jobs.append((name, team_planner, (team_kinds,)))
    return jobs


def nodes_text(n: int) -> str:
    """``"1 node"``, ``"20 nodes"``."""
    return f"{n} node" + ("" if n == 1 else "s")


def compile_callbacks(planner, progress=None) -> list[dict]:
    """Compile the fatrop callbacks of every NLP ``planner`` starts with into the cache, waiting for each.

    ``progress(text)``, if given, is told what is compiled before each build. Returns one
    dict per structure: ``label`` (the teams it plans), ``nodes``, ``library`` (its path, or
    None where no compiler works), ``seconds`` and ``cached`` (it was there already). A
    planner with ``jit`` True or ``"auto"`` uses the libraries from its next solve.

    Raises
    ------
    ValueError
        ``planner`` solves with IPOPT (its callbacks run in the virtual machine).
    """
    if planner.solver != "fatrop":
        raise ValueError(f"compiled callbacks apply to solver='fatrop'; this planner's is {planner.solver!r}")
    done = []
    for label, hp, kinds in _jobs(planner):
        configs = [hp._full] + ([hp._reduced] if hp._reduced is not None else [])
        for config in configs:
            kept = (hp.blocks, hp._nodes, hp._ends, hp.span)
            hp._use(config)
            try:
                problem = hp.problem(kinds)
            finally:
                hp._use(kept)
            said = f"{label}, {nodes_text(config[1])}: "
            t0 = time.perf_counter()
            path, cached = problem.compile("fatrop", hp._form.options, before=None if progress is None else
                                           lambda hit, said=said: progress(said + ("in the cache" if hit else "compiling...")))
            done.append({"label": label, "nodes": int(config[1]), "library": path, "seconds": time.perf_counter() - t0,
                         "cached": bool(cached)})
    return done
