"""The subcommands: run, demo, compare, montecarlo, export, validate, compile (each ``cmd_*(args) -> exit code``)."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from .common import (
    PROG,
    RUN_FILES,
    UsageError,
    _check_out,
    _default_out,
    _fmt,
    _horizon_options,
    _horizon_planner,
    _load_scenario,
    _one_line,
    _phases,
    _print,
    _progress,
    _remove_earlier_outputs,
    _report_result,
    _save,
    _simulate,
    _team_names,
    _write_run_outputs,
    demo_scenario_path,
    log,
)


def cmd_run(args) -> int:
    if args.no_figures and args.animate:
        raise UsageError("--animate draws the paths: it cannot go with --no-figures")
    scenario = _load_scenario(args.scenario)
    out = _check_out(Path(args.out) if args.out else _default_out(args.scenario), RUN_FILES)
    result = _simulate(scenario, args, args.mode, f"{Path(args.scenario).stem} ({args.mode})")
    written = _write_run_outputs(result, out, animate=args.animate, frames=args.frames, quiet=args.quiet, figures=not args.no_figures)
    _print(args, *_report_result(result, f"{Path(args.scenario).name}, {args.mode}, seed {args.seed}"))
    _print(args, f"wrote {out}/: " + ", ".join(p.name for p in written))
    return 0


def cmd_demo(args) -> int:
    path = demo_scenario_path()
    scenario = _load_scenario(str(path))
    out = _check_out(Path(args.out), RUN_FILES)
    result = _simulate(scenario, args, "myopic", "demo (paper Fig. 1a)")
    written = _write_run_outputs(result, out, animate=args.animate, frames=args.frames, quiet=args.quiet)
    _print(args, *_report_result(result, "paper Fig. 1a (two SC teams), myopic, seed 0"))
    _print(args, f"wrote {out}/: " + ", ".join(p.name for p in written))
    return 0


def cmd_compare(args) -> int:
    from ..studies.comparison import TARGET_AREAS, compare_results, format_gains, format_table, planning_times, target_gains

    scenario = _load_scenario(args.scenario)
    out = _check_out(Path(args.out) if args.out else _default_out(args.scenario, "-compare"), ("comparison.png",))
    for mode in ("myopic", "horizon"):
        _check_out(out / mode, RUN_FILES)
    results = {}
    for mode in ("myopic", "horizon"):
        results[mode] = _simulate(scenario, args, mode, f"{Path(args.scenario).stem} ({mode})")
        _remove_earlier_outputs(out / mode, {"result.npz", "result.json"})
        results[mode].save(out / mode)
    from .. import plotting

    targets = tuple(sorted({*TARGET_AREAS, args.target_area}, reverse=True))
    with _phases(1, f"writing {out}", args.quiet) as begin:
        begin("comparison.png")
        figure = _save(plotting.plot_comparison(results, targets=targets), out / "comparison.png")
    rows = compare_results(results, args.target_area)
    print(f"{Path(args.scenario).name}: {args.steps} steps, seed {args.seed}, horizon H = {args.horizon}")
    table = format_table(rows, _team_names(scenario), args.target_area, planning=planning_times(results))
    width = len(table.splitlines()[0]) - 12 * len(results)
    print(table)
    print(f"  {'wall time [s]':{width - 2}}" + "".join(f"{_fmt(r.metadata.get('wall_time'), digits=3):>12}" for r in results.values()))
    print("\ntime to each A_1sigma level, horizon against myopic (gain: the share of the myopic time saved):")
    print(format_gains(target_gains(results, targets), _team_names(scenario)))
    _print(args, f"wrote {figure}, {out / 'myopic'}/result.*, {out / 'horizon'}/result.*")
    return 0


def cmd_montecarlo(args) -> int:
    from ..studies.montecarlo import montecarlo

    from ..studies.montecarlo import CAMPAIGN_FILES, RUNS_DIR

    scenario = _load_scenario(args.scenario)
    out = _check_out(Path(args.out) if args.out else _default_out(args.scenario, f"-montecarlo-{args.mode}"), CAMPAIGN_FILES)
    _check_out(out / RUNS_DIR)
    kwargs = dict(
        runs=args.runs,
        mode=args.mode,
        steps=args.steps,
        seed=args.seed,
        out_dir=out,
        horizon=args.horizon,
        gradient=args.gradient,
        horizon_options=_horizon_options(args) if args.mode == "horizon" else None,
        target_area=args.target_area,
        keep_runs=False,
    )
    with contextlib.ExitStack() as stack:
        if args.scheduler:
            try:
                from dask.distributed import Client
            except ImportError:
                raise UsageError("--scheduler needs dask.distributed: pip install 'dask[distributed]'") from None
            if args.workers is not None:
                log.warning("--workers is ignored with --scheduler: the cluster decides")
            try:
                client = Client(args.scheduler, timeout=args.connect_timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise RuntimeError(f"cannot connect to the Dask scheduler at {args.scheduler}: {_one_line(exc)}") from exc
            stack.enter_context(client)
            kwargs["executor"] = client.get_executor()
        else:
            kwargs["workers"] = args.workers
        description = f"{Path(args.scenario).stem} ({args.mode}, {args.steps} steps)"
        with _progress(args.runs, description, args.quiet, unit="run") as callback:
            summary = montecarlo(scenario, progress=callback, figure=False, **kwargs)
    from ..plotting import plot_montecarlo

    with _phases(1, f"writing {out}", args.quiet) as begin:
        begin("montecarlo.png")
        _save(plot_montecarlo(summary), out / "montecarlo.png")
    backend = f"Dask at {args.scheduler}" if args.scheduler else summary.backend
    resumed = f", {summary.resumed} resumed from {out}" if summary.resumed else ""
    lines = [
        f"{summary.n_runs} runs of {Path(args.scenario).name} ({args.mode}, {args.steps} steps, seed {args.seed}) "
        f"on {backend}: {summary.wall_time:.3g} s{resumed}"
    ]
    final = summary.to_dict()["final"]
    for i, name in enumerate(_team_names(scenario)):
        team = final[f"team{i + 1}"]
        e, a, bound = team["final_rmse_m"], team["final_area_1sigma_m2"], team["mse_over_crlb"]
        lines.append(
            f"  {name}: final error median {_fmt(e['median'], 'm')} (5-95 %: {_fmt(e['p5'])}-{_fmt(e['p95'])}), "
            f"A_1sigma median {_fmt(a['median'], 'm^2')}; MSE / mean tr CRLB {_fmt(bound['ratio'], digits=3)} "
            f"({100 * bound['confidence']:.0f} %: {_fmt(bound['low'], digits=3)}-{_fmt(bound['high'], digits=3)}); "
            f"{team['runs_reaching_target']}/{summary.n_runs} runs reached A_1sigma <= {_fmt(args.target_area, 'm^2')}"
        )
    lines.append(f"wrote {out}/: runs/, runs.csv, summary.json, montecarlo.png")
    _print(args, *lines)
    return 0


def cmd_export(args) -> int:
    from ..results.export import export, parse_origin

    try:
        origin = parse_origin(args.origin)
    except ValueError as exc:
        raise UsageError(f"--origin: {exc}") from None
    result_dir = Path(args.result_dir)
    for name in ("result.npz", "result.json"):
        if not (result_dir / name).is_file():
            raise UsageError(f"{result_dir}: not a result directory (no {name}); write one with 'uavplan run'")
    _check_out(Path(args.out) if args.out else result_dir, ("mission.geojson",), "--out" if args.out else "RESULT_DIR")
    try:
        with _phases(1, f"export to {args.out or result_dir}", args.quiet) as begin:
            begin("mission.geojson" if args.format == "geojson" else "uav_*.waypoints")
            written = export(result_dir, origin, fmt=args.format, out_dir=args.out, every=args.every, altitude=args.altitude)
    except (ValueError, TypeError) as exc:
        # A result.json whose scenario no longer validates, or a corrupt file: bad input.
        raise UsageError(_one_line(str(exc))) from exc
    _print(args, f"wrote {len(written)} file(s): " + ", ".join(str(p) for p in written))
    return 0


def _allocation_note(team, noise) -> str:
    """How a dynamic team allocates its sensors (eq. 21) and what that costs a step, measured here."""
    import time

    from ..allocation import allocate, auto_method, permissible_combinations

    K = team.n_uavs
    if auto_method(K) == "exhaustive":
        what = f"exhaustive over {len(permissible_combinations(K))} combinations"
    else:
        what = f"greedy search of the 3^{K} = {3.0**K:.2g} assignments, never listed"
    try:
        allocate(team.uav_positions, team.initial_guess, noise)  # the first call builds what it needs
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            allocate(team.uav_positions, team.initial_guess, noise)
            times.append(time.perf_counter() - t0)
    except ValueError as exc:
        return f"allocation: {what}; cost not measured ({exc})"
    return f"allocation: {what}; {_fmt(sorted(times)[2] * 1e3, 'ms', 2)} a step on this machine"


def _airspace(scenario) -> str:
    """``", min_separation 100 m, 1 no-fly zone(s), ..."``: what the safety layer will guarantee."""
    parts = [f"min_separation {scenario.min_separation:g} m" if scenario.min_separation > 0 else "no separation guarantee (min_separation = 0)"]
    if scenario.no_fly_zones:
        parts.append(f"{len(scenario.no_fly_zones)} no-fly zone(s)")
    if scenario.hard_threats:
        parts.append(f"{len(scenario.hard_threats)} hard threat circle(s)")
    if scenario.operating_area is not None:
        parts.append("an operating area")
    return ", " + ", ".join(parts)


def cmd_validate(args) -> int:
    bad = 0
    for path in args.scenario:
        try:
            scenario = _load_scenario(path)
        except UsageError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            bad += 1
            continue
        teams = "; ".join(
            f"{name}: {t.n_uavs} UAVs, " + (f"dynamic ({_allocation_note(t, scenario.noise)})" if t.is_dynamic else ",".join(t.sensors))
            for name, t in zip(_team_names(scenario), scenario.teams)
        )
        label = f" ({scenario.name})" if scenario.name else ""
        print(
            f"ok: {path}{label}: {scenario.n_teams} team(s) [{teams}], {len(scenario.threats)} threat(s), "
            f"{scenario.speed:g} m/s, dt {scenario.dt:g} s, {scenario.turn_rate_deg:g} deg/s, {scenario.information} information"
            + _airspace(scenario)
        )
    return 2 if bad else 0


def cmd_compile(args) -> int:
    """Compile the callbacks of every horizon NLP the planner starts the scenario with (:func:`~planner.steering.horizon_compile.compile_callbacks`)."""
    from ..steering.horizon_compile import nodes_text
    from ..steering.jit import compiler_available, jit_cache_dir

    if compiler_available() is None:
        raise UsageError("no C compiler (set CC, or install gcc): the horizon planner runs in CasADi's virtual machine here")
    scenario = _load_scenario(args.scenario)
    planner = _horizon_planner(scenario, args)
    done = planner.compile(progress=lambda text: _print(args, text))
    failed = [d for d in done if d["library"] is None]
    for d in done:
        if d["library"] is not None and not d["cached"]:
            _print(args, f"  {d['label']}, {nodes_text(d['nodes'])}: compiled in {d['seconds']:.0f} s")
    _print(args, f"{len(done) - len(failed)} of {len(done)} NLP(s) compiled into {jit_cache_dir()}")
    if failed:
        log.error("compilation failed for %s (run with --verbose for the compiler's message)", ", ".join(d["label"] for d in failed))
        return 1
    return 0
