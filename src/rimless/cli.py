"""Command line: parse, call the library, print.  Errors: one line on stderr, exit status 2."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from rimless.params import Config, ParameterError, load_toml, make_config, parse_assignments

# Each command imports what it runs inside its function: `rimless --help` and the light commands
# then start without CasADi, MuJoCo, Dask, Arrow or matplotlib (the only imports kept in
# functions on purpose; see tests/test_import_contracts.py for the layers).

# rich_markup_mode=None: help texts are plain text.  With Rich markup, square brackets are markup
# tags and vanish, so units ("[rad]", "[N m]") and TOML sections ("[grid]") would be lost.
app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  rich_markup_mode=None,
                  help="rimless: limit-cycle walking of a rimless wheel with a torso "
                       "(Hanazawa et al. 2024).")


def _print_version(value: bool) -> None:
    if value:
        from rimless import __version__

        typer.echo(f"rimless {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(version: Annotated[bool, typer.Option(
        "--version", callback=_print_version, is_eager=True,
        help="print the version and exit")] = False,
        plugin: Annotated[list[str] | None, typer.Option(
            "--plugin", help="import MODULE (or a .py file) registering robots (repeat)",
            metavar="MODULE")] = None) -> None:
    """rimless: limit-cycle walking of a rimless wheel with a torso (Hanazawa et al. 2024)."""
    from rimless.params import load_plugin

    for name in plugin or ():
        try:
            load_plugin(name)
        except ParameterError as e:
            fail(str(e))


class UsageError(Exception):
    """Bad input from the command line: reported as one line, exit status 2."""


def fail(msg: str) -> None:
    typer.echo(f"rimless: error: {msg}", err=True)
    raise typer.Exit(2)


def check_output(path: Path | None, suffixes: tuple[str, ...], option: str) -> None:
    """An output path must have an allowed suffix and a writable, existing directory."""
    if path is None:
        return
    if path.suffix.lower() not in suffixes:
        raise UsageError(f"{option} {path}: expected a file ending in {' or '.join(suffixes)}")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"{option} {path}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"{option} {path}: directory {parent} is not writable")


def build_config(preset_name: str, config_file: Path | None, sets: list[str] | None,
                 flags: dict[str, Any]) -> Config:
    """Preset, then the TOML file, then ``--set``, then explicit flags (last wins)."""
    overrides: dict[str, Any] = {}
    if config_file is not None:
        overrides.update(load_toml(config_file))
    overrides.update(parse_assignments(sets or []))
    overrides.update({k: v for k, v in flags.items() if v is not None})
    name = overrides.pop("preset", preset_name)
    return make_config(name, overrides)


def emit(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        sys.stdout.write(json.dumps(summary) + "\n")
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"rimless walk: {summary['controller']}", show_header=False)
    for k in ("status", "reason", "steps", "duration_s", "speed_mps", "specific_resistance",
              "mean_power_w", "step_period_s", "step_length_m", "torso_rms_error_rad"):
        v = summary.get(k)
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    for k in ("controller_update_us", "optimality_residual"):
        if k in summary:
            table.add_row(k, ", ".join(f"{a} {b:.3g}" for a, b in summary[k].items()))
    Console(stderr=True).print(table)


Preset = Annotated[str, typer.Option(
    "--preset", help="paper-2d, paper-3d or a robot's preset (`rimless models` lists them)")]
Sets = Annotated[list[str] | None, typer.Option("--set", help="NAME=VALUE override (repeat)")]
ConfigFile = Annotated[Path | None, typer.Option("--config", help="TOML config file")]
Json = Annotated[bool, typer.Option("--json", help="print one JSON object on stdout")]


def _controllers_help(path: str) -> str:
    """The registered controllers that run on ``path`` (the registry, not a list here)."""
    from rimless.control import CONTROLLERS

    return "one of " + ", ".join(n for n in sorted(CONTROLLERS) if path in CONTROLLERS[n].paths)


@app.command()
def walk(
    preset: Preset = "paper-2d",
    model: Annotated[str | None, typer.Option(
        help="a registered robot (`rimless models`)")] = None,
    controller: Annotated[str | None, typer.Option(help=_controllers_help("python"))] = None,
    steps: Annotated[int | None, typer.Option(help="stop after N impacts")] = None,
    duration: Annotated[float | None, typer.Option(help="stop after S simulated seconds")] = None,
    slope: Annotated[float | None, typer.Option(help="ground slope [rad], + downhill")] = None,
    disturbance_std: Annotated[float | None, typer.Option(
        help="sigma of both disturbance torques [N m] (paper notes 13)")] = None,
    seed: Annotated[int | None, typer.Option(help="disturbance seed")] = None,
    set_: Sets = None,
    config: ConfigFile = None,
    json_: Json = False,
    plot: Annotated[Path | None, typer.Option(help="torso angle figure (.png)")] = None,
    animate: Annotated[Path | None, typer.Option(help="animation (.gif or .mp4)")] = None,
    save: Annotated[Path | None, typer.Option(help="trajectory (.npz)")] = None,
    controller_url: Annotated[str | None, typer.Option(
        help="tcp://HOST:PORT of a `rimless serve` controller")] = None,
) -> None:
    """Simulate a 2D walk (hybrid model with exact impacts) and print its summary."""
    try:
        flags: dict[str, Any] = {"model": model, "controller": controller, "sim.steps": steps,
                                 "ground.slope": slope, "sim.seed": seed}
        if duration is not None:
            flags["sim.duration"] = duration
            if steps is None:
                flags["sim.steps"] = None
        if disturbance_std is not None:
            flags["disturbance_std_contact"] = disturbance_std
            flags["disturbance_std_hip"] = disturbance_std
        cfg = build_config(preset, config, set_, flags)
        check_output(plot, (".png",), "--plot")
        check_output(animate, (".gif", ".mp4"), "--animate")
        check_output(save, (".npz",), "--save")
        skeleton = None
        if animate is not None:  # refused before the walk: nothing half-written
            from rimless.model import build_model

            skeleton = getattr(build_model(cfg.model, cfg.robot, cfg.ground), "skeleton", None)
            if skeleton is None:
                raise ParameterError(f"--animate: model {cfg.model!r} has no drawing (its "
                                     f"model declares no skeleton)")
        from rimless.sim import simulate

        remote = None
        if controller_url is not None:
            from rimless.server.client import RemoteController

            remote = RemoteController.connect(controller_url, cfg)
        traj = simulate(cfg, controller=remote)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    emit(traj.summary(), json_)
    if plot is not None:
        from rimless.metrics import controller_target
        from rimless.viz import plot_walk

        plot_walk(traj, plot, theta2d=controller_target(cfg.to_dict()),
                  title=f"{cfg.controller}, {traj.steps} steps")
    if animate is not None:
        from rimless.viz import animate_walk

        animate_walk(traj, animate, skeleton=skeleton, slope=cfg.ground.slope)
    if save is not None:
        traj.save(save)


@app.command()
def walk3d(
    preset: Preset = "paper-3d",
    terrain: Annotated[str | None, typer.Option(help="flat, 1, 2, 3 or seed:K")] = None,
    roughness: Annotated[float | None, typer.Option(help="terrain RMS height [m]")] = None,
    relief: Annotated[float | None, typer.Option(
        help="hills on a random terrain: the field's largest altitude difference [m] (the "
             "paper's terrain tool: 0.6)")] = None,
    controller: Annotated[str | None, typer.Option(help=_controllers_help("walk3d"))] = None,
    duration: Annotated[float | None, typer.Option(help="simulated seconds (default 20)")
                        ] = None,
    set_: Sets = None,
    config: ConfigFile = None,
    json_: Json = False,
    render: Annotated[Path | None, typer.Option(help="video (.mp4 or .gif), offscreen")] = None,
    plot: Annotated[Path | None, typer.Option(help="torso angle figure (.png)")] = None,
    save: Annotated[Path | None, typer.Option(help="trajectory (.npz)")] = None,
    controller_url: Annotated[str | None, typer.Option(
        help="tcp://HOST:PORT of a `rimless serve` controller")] = None,
) -> None:
    """Simulate the 3D robot of Section 5 in MuJoCo and print the walk's summary."""
    try:
        flags: dict[str, Any] = {"controller": controller, "mujoco.terrain": terrain,
                                 "mujoco.roughness_rms": roughness, "mujoco.relief": relief,
                                 "sim.duration": duration}
        cfg = build_config(preset, config, set_, flags)
        if cfg.sim.duration is None:
            raise UsageError("--duration: walk3d needs a duration (sim.duration)")
        check_output(render, (".mp4", ".gif"), "--render")
        check_output(plot, (".png",), "--plot")
        check_output(save, (".npz",), "--save")
        import rimless.sim3d  # noqa: F401  (chooses MUJOCO_GL before mujoco is imported)

        remote = None
        if controller_url is not None:
            from rimless.server.client import RemoteController

            remote = RemoteController.connect(controller_url, cfg)
        if render is not None:
            from rimless.sim3d.render import walk_and_render

            traj = walk_and_render(cfg, render, controller=remote)
        else:
            from rimless.sim3d.loop import run_walk3d

            traj = run_walk3d(cfg, controller=remote)
    except (ParameterError, UsageError, RuntimeError) as e:
        fail(str(e))
        return
    emit(traj.summary(), json_)
    if plot is not None:
        from rimless.metrics import controller_target
        from rimless.viz import plot_walk

        plot_walk(traj, plot, theta2d=controller_target(cfg.to_dict()),
                  title=f"3D {cfg.controller}, terrain {cfg.mujoco.terrain}, {traj.status}")
    if save is not None:
        traj.save(save)


Workers = Annotated[int, typer.Option("--workers", help="1: serial; N > 1: a Dask LocalCluster "
                                                        "of N workers (threads for native "
                                                        "walks, else processes)")]
Scheduler = Annotated[str | None, typer.Option("--scheduler",
                                               help="tcp://HOST:PORT of an existing Dask cluster")]


@app.command()
def sweep(
    spec: Annotated[Path, typer.Argument(help="sweep spec (.toml): [base], [grid], [[list]], "
                                              "seeds")],
    out: Annotated[Path | None, typer.Option(help="output directory (default sweeps/NAME)")
                   ] = None,
    workers: Workers = 1,
    scheduler: Scheduler = None,
    resume: Annotated[bool, typer.Option(help="skip runs already in DIR/runs.parquet")] = False,
    batch_size: Annotated[int | None, typer.Option(help="runs per Dask task (default: auto)")
                          ] = None,
    save_traj: Annotated[bool, typer.Option(help="also save DIR/traj/ID.npz per run")] = False,
    json_: Json = False,
) -> None:
    """Run a sweep: every run of SPEC to DIR/runs.parquet (one row per run)."""
    from rimless.experiments.engine import run_sweep
    from rimless.experiments.spec import expand, load_spec

    try:
        sp = load_spec(spec)
        runs = expand(sp)
        result = run_sweep(runs, out or Path("sweeps") / sp.name, workers=workers,
                           scheduler=scheduler, resume=resume, batch_size=batch_size,
                           save_traj=save_traj, label=sp.name)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    summary = {"runs_file": str(result.path), "runs": result.n_runs, "skipped": result.n_skipped,
               "done": result.n_done, "failed": result.n_failed, "wall_s": result.wall_s,
               "runs_per_s": result.runs_per_s, "workers": result.workers,
               "executor": result.executor}
    if json_:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        typer.echo(f"rimless sweep: {result.n_done} runs done ({result.n_failed} failed, "
                   f"{result.n_skipped} already present) in {result.wall_s:.1f} s "
                   f"({result.runs_per_s:.2f} runs/s) -> {result.path}", err=True)


@app.command()
def reproduce(
    which: Annotated[str, typer.Argument(help="2d or 3d")],
    out: Annotated[Path | None, typer.Option(help="output directory (default repro-2d / "
                                                  "repro-3d)")] = None,
    seeds: Annotated[int, typer.Option(help="seeds per disturbed setting")] = 20,
    workers: Workers = 1,
    scheduler: Scheduler = None,
    sigma: Annotated[float | None, typer.Option(
        help="2d: disturbance sigma [N m] for contact and hip (skips the calibration)")] = None,
    steps: Annotated[int, typer.Option(help="2d: impacts per walk (paper: 20)")] = 20,
    sigma_ratio: Annotated[float, typer.Option(
        help="2d: hip sigma / contact sigma (paper notes 13: 1)")] = 1.0,
    frontier_walks: Annotated[int, typer.Option(
        help="2d: walks per controller of the efficiency-robustness section (0: none)")] = 200,
) -> None:
    """Reproduce the paper's Section 4 (2d) or Section 5 (3d) into DIR."""
    try:
        if which not in ("2d", "3d"):
            raise UsageError(f"reproduce {which}: expected 2d or 3d")
        if seeds < 2:
            raise UsageError(f"--seeds: must be >= 2 for a confidence interval, got {seeds}")
        if frontier_walks != 0 and frontier_walks < 2:
            raise UsageError(f"--frontier-walks: must be 0 or >= 2, got {frontier_walks}")
        if which == "3d":
            from rimless.experiments.reproduce3d import reproduce_3d

            reproduce_3d(out=out or Path("repro-3d"), seeds=seeds, workers=workers,
                         scheduler=scheduler)
            return
        from rimless.experiments.reproduce2d import reproduce_2d

        res = reproduce_2d(out=out or Path("repro-2d"), seeds=seeds, workers=workers,
                           scheduler=scheduler, sigma=sigma, steps=steps,
                           sigma_ratio=sigma_ratio, frontier_walks=frontier_walks)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    typer.echo(f"rimless reproduce 2d: wrote {res.out} in {res.wall_s:.1f} s "
               f"(sigma = {res.sigma:.4g} N m); see {res.out / 'report.md'}", err=True)


@app.command()
def serve(
    host: Annotated[str, typer.Option(help="address to bind; non-loopback needs --token-file")
                    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port (0: any free port)")] = 8765,
    token_file: Annotated[Path | None, typer.Option(
        help="file holding the shared token clients send in 'hello'")] = None,
    max_connections: Annotated[int, typer.Option(help="connections served at once")] = 64,
    idle_timeout: Annotated[float, typer.Option(help="close a connection idle for S seconds")
                            ] = 300.0,
    max_message_bytes: Annotated[int, typer.Option(help="longest accepted message line")
                                 ] = 65536,
) -> None:
    """Serve the controllers over TCP, newline-delimited JSON (docs/protocol.md), until
    SIGINT/SIGTERM."""
    from rimless.server.server import ServerConfigError, ServerSettings, load_token
    from rimless.server.server import serve as run_server

    try:
        token = load_token(token_file) if token_file is not None else None
        run_server(ServerSettings(host=host, port=port, token=token,
                                  max_connections=max_connections, idle_timeout=idle_timeout,
                                  max_message_bytes=max_message_bytes))
    except ServerConfigError as e:
        fail(str(e))


@app.command()
def bench(
    json_: Json = False,
    mc_runs: Annotated[int, typer.Option(help="walks per Monte Carlo sweep (0: skip)")] = 200,
    native_repeats: Annotated[int, typer.Option(help="native 20-step walks timed per case")
                              ] = 20,
    python_repeats: Annotated[int, typer.Option(help="Python 20-step walks timed per case")
                              ] = 3,
    ipopt_repeats: Annotated[int, typer.Option(help="IPOPT NMPC walks timed (0: skip)")] = 1,
    sigma: Annotated[float, typer.Option(help="Monte Carlo disturbance sigma [N m]")] = 1.0,
    server_samples: Annotated[int, typer.Option(
        help="controller-service NMPC steps timed back to back and paced (0: skip)")] = 400,
    reference_seeds: Annotated[int, typer.Option(
        help="disturbed seeds of the Table IV walks against the reference integration "
             "(0: skip)")] = 5,
) -> None:
    """Time the C/GMRES update, 20-step walks (native and Python) and a Monte Carlo sweep."""
    from rimless.experiments.bench import BenchSettings, format_report, run_bench

    try:
        settings = BenchSettings(mc_runs=mc_runs, native_repeats=native_repeats,
                                 python_repeats=python_repeats, ipopt_repeats=ipopt_repeats,
                                 sigma=sigma, server_samples=server_samples,
                                 reference_seeds=reference_seeds)
        res = run_bench(settings, log=lambda m: typer.echo(f"rimless bench: {m}", err=True))
    except ParameterError as e:
        fail(str(e))
        return
    except RuntimeError as e:  # no compiler: the native path cannot be measured
        fail(str(e).splitlines()[0])
        return
    if json_:
        sys.stdout.write(json.dumps(res) + "\n")
    else:
        typer.echo(format_report(res), err=True)


@app.command()
def models(json_: Json = False) -> None:
    """The registered robots (``--model NAME``): their states (the order of ``sim.x0``), their
    presets (``--preset NAME``) and what they are."""
    from rimless.model import ROBOTS
    from rimless.params import discover_robots

    discover_robots()
    out = {name: {"states": list(r.states), "presets": sorted(r.presets),
                  "actuated": r.actuated, "summary": r.summary} for name, r in ROBOTS.items()}
    if json_:
        sys.stdout.write(json.dumps(out) + "\n")
        return
    for name, r in out.items():
        presets = f"; presets {', '.join(r['presets'])}" if r["presets"] else ""
        typer.echo(f"{name}: [{', '.join(r['states'])}]{presets}\n    {r['summary']}")


@app.command("export-c")
def export_c(
    out: Annotated[Path, typer.Option(help="output directory (created)")],
    preset: Preset = "paper-2d",
    controller: Annotated[str, typer.Option(help="nmpc or ozc")] = "nmpc",
    samples: Annotated[int, typer.Option(help="recorded samples in states.txt")] = 400,
    set_: Sets = None,
    config: ConfigFile = None,
) -> None:
    """Write the controller's update as dependency-free C (header, source, example main)."""
    from rimless.native.export import export_c as write_export

    try:
        cfg = build_config(preset, config, set_, {"controller": controller})
        files = write_export(cfg, out, samples=samples)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    typer.echo(f"rimless export-c: wrote {', '.join(f.name for f in files)} to {out}", err=True)


# ---------------------------------------------------------------- gait (rimless.gait)
gait_app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                       pretty_exceptions_enable=False,
                       help="Gait analysis of the closed loop: fixed points and Floquet "
                            "multipliers, basins of attraction, mean first-passage time "
                            "(clocks restarted at every touchdown, NMPC at full horizon; "
                            "paper notes 28, 29).")
app.add_typer(gait_app, name="gait")
Controller = Annotated[str | None, typer.Option(help=_controllers_help("gait"))]
Model = Annotated[str | None, typer.Option(help="a registered robot (`rimless models`)")]
CoreWorkers = Annotated[int, typer.Option(help="parallel workers (cores to use)")]


def _gait_config(preset: str, model: str | None, controller: str | None, slope: float | None,
                 config: Path | None, sets: list[str] | None) -> Config:
    return build_config(preset, config, sets, {"model": model, "controller": controller,
                                               "ground.slope": slope})


def _wrote(command: str, report: Path, summary: dict[str, Any] | None) -> None:
    """The end of a command that writes a directory: its JSON summary on stdout (``--json``:
    ``summary`` given), and on stderr where its report went."""
    if summary is not None:
        _print_json(summary, True)
    typer.echo(f"rimless {command}: wrote {report}", err=True)


def _print_json(out: dict[str, Any], as_json: bool, drop: tuple[str, ...] = ()) -> None:
    """One JSON object on stdout (``--json``), else indented on stderr without ``drop``."""
    if as_json:
        sys.stdout.write(json.dumps(out) + "\n")
    else:
        typer.echo(json.dumps({k: v for k, v in out.items() if k not in drop}, indent=2),
                   err=True)


def _pair(text: str | None, what: str, conv: Any = float) -> tuple | None:
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        return tuple(conv(p) for p in parts)
    except ValueError:
        raise UsageError(f"{what}: expected two comma-separated values, got {text!r}") from None


@gait_app.command("fixed-point")
def gait_fixed_point(
    preset: Preset = "paper-2d", model: Model = None, controller: Controller = None,
    slope: Annotated[float | None, typer.Option(help="ground slope [rad], + downhill")] = None,
    method: Annotated[str, typer.Option(help="Jacobian: ad (exact) or fd (differences)")] = "ad",
    set_: Sets = None, config: ConfigFile = None, json_: Json = False,
) -> None:
    """The closed loop's period-one gait by Newton's method on the return map: state on the
    post-impact section, Floquet multipliers, spectral radius, speed, SR, step period."""
    try:
        if method not in ("ad", "fd"):
            raise UsageError(f"--method: {method!r} is not one of 'ad', 'fd'")
        cfg = _gait_config(preset, model, controller, slope, config, set_)
        from rimless.gait.fixedpoint import find_fixed_point

        fp = find_fixed_point(cfg, method=method)  # type: ignore[arg-type]
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    _print_json(fp.to_json(), json_, drop=("memory",))


@gait_app.command("continuation")
def gait_continuation(
    preset: Preset = "paper-2d", model: Model = None, controller: Controller = None,
    param: Annotated[str, typer.Option(help="the setting followed, e.g. slope, kp")] = "slope",
    from_: Annotated[float, typer.Option("--from", help="first value")] = 0.0,
    to: Annotated[float, typer.Option("--to", help="last value")] = 0.0,
    steps: Annotated[int, typer.Option(help="equal steps from --from to --to")] = 10,
    bisections: Annotated[int, typer.Option(help="halvings locating a bifurcation")] = 8,
    plot: Annotated[Path | None, typer.Option(help="figure (.png or .pdf)")] = None,
    set_: Sets = None, config: ConfigFile = None, json_: Json = False,
) -> None:
    """Follow the period-one gait as --param moves from --from to --to (predictor-corrector
    Newton, stable or not): the multipliers along the branch, where one crosses the unit
    circle (flip, fold, neimark-sacker), and the period-two orbit beyond a flip."""
    try:
        check_output(plot, (".png", ".pdf"), "--plot")
        cfg = _gait_config(preset, model, controller, None, config, set_)
        from rimless.gait.continuation import continue_gait

        branch = continue_gait(cfg, param=param, start=from_, stop=to, steps=steps,
                               bisections=bisections)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    out = branch.to_json()
    if plot is not None:
        from rimless.viz.gait_figs import plot_continuation

        plot_continuation(out, plot)
    _print_json(out, json_)


@gait_app.command("basin")
def gait_basin(
    out: Annotated[Path, typer.Option(help="output directory (created)")],
    preset: Preset = "paper-2d", model: Model = None, controller: Controller = None,
    slope: Annotated[float | None, typer.Option(help="ground slope [rad], + downhill")] = None,
    axes: Annotated[str | None, typer.Option(
        help="two state names, e.g. dtheta1,theta2 (default for the torso model)")] = None,
    x_range: Annotated[str | None, typer.Option(help="LO,HI of the first axis")] = None,
    y_range: Annotated[str | None, typer.Option(help="LO,HI of the second axis")] = None,
    grid: Annotated[str, typer.Option(help="cells per axis, N or NX,NY")] = "100",
    max_steps: Annotated[int, typer.Option(help="steps before a start counts as other")] = 60,
    workers: CoreWorkers = 2, set_: Sets = None, config: ConfigFile = None,
) -> None:
    """Basin of attraction on a 2D slice of the section: basin.csv, basin.parquet,
    basin.json and fig_basin.png in --out."""
    try:
        cfg = _gait_config(preset, model, controller, slope, config, set_)
        ax = _pair(axes, "--axes", str)
        n = _pair(grid if "," in grid else f"{grid},{grid}", "--grid", int)
        ranges = None
        if x_range is not None or y_range is not None:
            if x_range is None or y_range is None:
                raise UsageError("--x-range, --y-range: give both or neither")
            ranges = (_pair(x_range, "--x-range"), _pair(y_range, "--y-range"))
        if n is not None and min(n) < 1:
            raise UsageError(f"--grid: at least one cell per axis, got {grid!r}")
        from rimless.gait.basin import check_axes
        from rimless.outputs import prepare_output_dir

        if ax is not None:
            check_axes(cfg.model, ax)  # type: ignore[arg-type]
        prepare_output_dir(out)
        from rimless.experiments.gait_study import basin_summary, finite_or_none, write_basin
        from rimless.gait.fixedpoint import find_fixed_point

        fp = find_fixed_point(cfg)
        if fp.status != "ok":
            raise UsageError(f"fixed point: none found ({fp.message})")
        res = write_basin(cfg, out, fp=fp, axes=ax, ranges=ranges, n=n,  # type: ignore[arg-type]
                          max_steps=max_steps, workers=workers)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    summ = finite_or_none(basin_summary(res))
    summ.pop("fixed_point")
    typer.echo(json.dumps(summ), err=True)


@gait_app.command("mfpt")
def gait_mfpt(
    disturbance_std: Annotated[float, typer.Option(
        help="sigma of both disturbance torques [N m]")],
    preset: Preset = "paper-2d", model: Model = None, controller: Controller = None,
    slope: Annotated[float | None, typer.Option(help="ground slope [rad], + downhill")] = None,
    method: Annotated[str, typer.Option(help="markov or montecarlo")] = "markov",
    radii: Annotated[str, typer.Option(help="mesh radii [std], coarse to fine")] = "1.0,0.7",
    samples: Annotated[int, typer.Option(help="one-step walks per mesh state")] = 40,
    kernel: Annotated[str, typer.Option(help="chain transitions: gaussian or empirical")
                      ] = "gaussian",
    walks: Annotated[int, typer.Option(help="Monte Carlo walks")] = 200,
    max_steps: Annotated[int, typer.Option(help="Monte Carlo step limit per walk")] = 2000,
    rel_tol: Annotated[float | None, typer.Option(
        help="Monte Carlo: add walks until the 95% interval's half-width is at most this "
             "fraction of the MFPT (--walks is the pilot)")] = None,
    max_walks: Annotated[int, typer.Option(
        help="Monte Carlo with --rel-tol: at most this many walks")] = 20_000,
    workers: CoreWorkers = 2, set_: Sets = None, config: ConfigFile = None, json_: Json = False,
) -> None:
    """Mean first-passage time (steps until any non-ok status) under the disturbance."""
    try:
        if method not in ("markov", "montecarlo"):
            raise UsageError(f"--method: {method!r} is not one of 'markov', 'montecarlo'")
        try:
            rs = tuple(float(r) for r in radii.split(","))
        except ValueError:
            raise UsageError(f"--radii: expected comma-separated numbers, got {radii!r}") from None
        if not rs or min(rs) <= 0:
            raise UsageError(f"--radii: every radius must be > 0, got {radii!r}")
        if samples < 1 or walks < 1 or max_steps < 1:
            raise UsageError("--samples, --walks, --max-steps: must be >= 1")
        if kernel not in ("gaussian", "empirical"):
            raise UsageError(f"--kernel: {kernel!r} is not one of 'gaussian', 'empirical'")
        if rel_tol is not None and method != "montecarlo":
            raise UsageError("--rel-tol: only with --method montecarlo")
        if rel_tol is not None and not 0 < rel_tol < 1:
            raise UsageError(f"--rel-tol: must be in (0, 1), got {rel_tol}")
        if max_walks < walks:
            raise UsageError(f"--max-walks: must be >= --walks ({walks}), got {max_walks}")
        cfg = _gait_config(preset, model, controller, slope, config, set_)
        from rimless.experiments.gait_study import mfpt

        res = mfpt(cfg, disturbance_std, method=method, workers=workers, radii=rs,
                   samples=samples, walks=walks, max_steps=max_steps, kernel=kernel,
                   rel_tol=rel_tol, max_walks=max_walks)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    _print_json(res.to_json(), json_)


def _floats(text: str, opt: str) -> tuple[float, ...]:
    """Comma-separated numbers > 0 of option ``opt``, or a one-line UsageError."""
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UsageError(f"{opt}: expected comma-separated numbers, got {text!r}") from None
    if not vals or min(vals) <= 0:
        raise UsageError(f"{opt}: every value must be > 0, got {text!r}")
    return vals


@gait_app.command("frontier")
def gait_frontier_cmd(
    out: Annotated[Path, typer.Option(help="output directory (created)")] = Path("frontier"),
    sigmas: Annotated[str, typer.Option(help="disturbance levels [N m]")] = "4,8",
    walks: Annotated[int, typer.Option(help="Monte Carlo walks per point and level")] = 100,
    max_steps: Annotated[int, typer.Option(help="step limit per walk")] = 100,
    ozc_kp: Annotated[str, typer.Option(help="OZC family: Kp values")] = "100,300,1000,5000",
    ozc_kd: Annotated[str, typer.Option(help="OZC family: Kd values")] = "15,40,90",
    ozc_theta2d: Annotated[str | None, typer.Option(
        help="OZC family: torso angles theta2d [rad] the law holds (default: the preset's)")
                           ] = None,
    nmpc_r: Annotated[str, typer.Option(help="NMPC family: R values")] = "0.01,0.045,0.2",
    nmpc_torso: Annotated[str, typer.Option(
        help="NMPC family: scales of the torso weights (Q, Sf on theta2 and its rate)")
                          ] = "0.3,1",
    nmpc_tf: Annotated[str, typer.Option(help="NMPC family: horizons Tf [s]")] = "0.05,0.1",
    bound: Annotated[bool, typer.Option(
        help="draw SR_min of the energy-optimal gait")] = True,
    seed0: Annotated[int, typer.Option(
        help="first disturbance seed of every point's walks (another seed0: fresh walks, "
             "to verify a result)")] = 1,
    preset: Preset = "paper-2d", set_: Sets = None,
    workers: CoreWorkers = 2, json_: Json = False,
) -> None:
    """Efficiency against robustness: the disturbed SR (whole walks) against the MFPT of every
    point of the OZC and NMPC families and of the paper's controllers, by Monte Carlo, and
    each family's Pareto front; frontier.md, frontier.csv, frontier.json and the figure in
    --out.  Another robot's --preset: its OZC family against the preset's own OZC."""
    try:
        sg = _floats(sigmas, "--sigmas")
        kp, kd = _floats(ozc_kp, "--ozc-kp"), _floats(ozc_kd, "--ozc-kd")
        th = (None,) if ozc_theta2d is None else _floats(ozc_theta2d, "--ozc-theta2d")
        rr, qq, tf = (_floats(nmpc_r, "--nmpc-r"), _floats(nmpc_torso, "--nmpc-torso"),
                      _floats(nmpc_tf, "--nmpc-tf"))
        if walks < 2 or max_steps < 1:
            raise UsageError("--walks: must be >= 2; --max-steps: must be >= 1")
        from rimless.experiments.robust_frontier import (
            gait_frontier,
            reference_points,
            write_frontier,
        )
        from rimless.outputs import prepare_output_dir

        sets = parse_assignments(set_ or [])
        for t in th:  # the settings are valid: before anything is written
            build_config(preset, None, set_, {} if t is None else {"ozc.theta2d": t})
        reference_points(preset, sets)  # and its controllers exist
        prepare_output_dir(out)
        res = gait_frontier(sigmas=sg, walks=walks, max_steps=max_steps, workers=workers,
                            preset=preset, sets=sets,
                            ozc_grid=[(a, b) if t is None else (a, b, t)
                                      for a in kp for b in kd for t in th],
                            nmpc_grid=[(a, b, c) for a in rr for b in qq for c in tf],
                            bound=bound, seed0=seed0,
                            log=lambda m: typer.echo(f"rimless gait frontier: {m}", err=True))
        write_frontier(res, out)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    _wrote("gait frontier", out / "frontier.md", res.to_json() if json_ else None)


@gait_app.command("tune")
def gait_tune_cmd(
    out: Annotated[Path, typer.Option(help="output directory (created)")] = Path("tune"),
    family: Annotated[str, typer.Option(
        help="ozc (Kp, Kd), ozc-torso (Kp, Kd and the torso angle theta2d) or nmpc (R, torso "
             "weights)")] = "ozc",
    objective: Annotated[str, typer.Option(
        help="mfpt: the longest MFPT at an SR at most the references' lowest; sr: the lowest "
             "SR at an MFPT at least the references' longest")] = "mfpt",
    sigma: Annotated[float, typer.Option(help="disturbance sigma [N m]")] = 8.0,
    walks: Annotated[int, typer.Option(help="walks per candidate (common seeds)")] = 100,
    max_steps: Annotated[int, typer.Option(help="step limit per walk")] = 100,
    generations: Annotated[int, typer.Option(help="CMA-ES generations")] = 6,
    popsize: Annotated[int, typer.Option(help="candidates per generation")] = 6,
    verify_walks: Annotated[int, typer.Option(
        help="fresh walks of the best and of each paper controller")] = 500,
    seed: Annotated[int, typer.Option(help="CMA-ES seed")] = 0,
    preset: Preset = "paper-2d", set_: Sets = None,
    workers: CoreWorkers = 2, json_: Json = False,
) -> None:
    """Tune a controller for both: CMA-ES for the longest MFPT at an SR of whole walks at most
    the paper controllers' lowest (or, --objective sr, the lowest SR at an MFPT at least their
    longest), then the best and the paper's three on fresh walks; tune.md, tune.json,
    history.csv and verified/ in --out."""
    try:
        from rimless.experiments.robust_tune import check_settings, tune, write_tune
        from rimless.outputs import prepare_output_dir

        settings = {"family": family, "objective": objective, "sigma": sigma, "walks": walks,
                    "max_steps": max_steps,
                    "generations": generations, "popsize": popsize,
                    "verify_walks": verify_walks, "workers": workers, "preset": preset,
                    "sets": parse_assignments(set_ or [])}
        build_config(preset, None, set_, {})  # the settings are valid
        check_settings(**settings)  # before the directory is made: nothing half-written
        prepare_output_dir(out)
        res = tune(**settings, seed=seed,
                   log=lambda m: typer.echo(f"rimless gait tune: {m}", err=True))
        write_tune(res, out)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    _wrote("gait tune", out / "tune.md", res.to_json() if json_ else None)


def _gain_pairs(text: str) -> tuple[tuple[float, ...], ...]:
    """``Kp/Kd[/theta2d],...`` of --gains, or a one-line UsageError."""
    pairs = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        try:
            vals = tuple(float(v) for v in item.split("/"))
        except ValueError:
            vals = ()
        if len(vals) not in (2, 3):
            raise UsageError(f"--gains: expected Kp/Kd or Kp/Kd/theta2d, separated by "
                             f"commas, got {text!r}")
        if not (vals[0] > 0 and vals[1] > 0):
            raise UsageError(f"--gains: Kp and Kd must be > 0, got {item!r}")
        pairs.append(vals)
    if len(pairs) < 2:
        raise UsageError(f"--gains: at least two Kp/Kd pairs, got {text!r}")
    return tuple(pairs)


@gait_app.command("switch")
def gait_switch_cmd(
    gains: Annotated[str, typer.Option(
        help="OZC gains Kp/Kd, or Kp/Kd/theta2d with the angle the law holds [rad], "
             "comma-separated")] = "5000/90,100/15,100/45",
    sigma: Annotated[float, typer.Option(help="disturbance sigma [N m]")] = 8.0,
    radius: Annotated[float, typer.Option(help="mesh radius [std]")] = 1.5,
    samples: Annotated[int, typer.Option(help="one-step walks per mesh state and "
                                                "controller")] = 30,
    max_states: Annotated[int, typer.Option(help="mesh states at most")] = 3000,
    walks: Annotated[int, typer.Option(help="walks of the policy and of each controller")
                     ] = 300,
    max_steps: Annotated[int, typer.Option(help="step limit per walk")] = 600,
    seed: Annotated[int, typer.Option(help="seed of the mesh's and the walks' draws")] = 1,
    preset: Preset = "paper-2d", set_: Sets = None, workers: CoreWorkers = 2, json_: Json = False,
) -> None:
    """Switching at every touchdown: the policy iteration's choice of controller per
    post-impact state (one Markov chain mesh under all of them), walked against each
    controller alone on the same draws."""
    try:
        pairs = _gain_pairs(gains)
        if not sigma > 0 or not radius > 0:
            raise UsageError("--sigma, --radius: must be > 0")
        if min(samples, max_states, walks, max_steps) < 1:
            raise UsageError("--samples, --max-states, --walks, --max-steps: must be >= 1")
        from rimless.experiments.switching import format_switching, switching_study

        base = build_config(preset, None, set_, {})
        res = switching_study(pairs, sigma, preset=preset, base=base, radius=radius,
                              samples=samples, max_states=max_states, walks=walks,
                              max_steps=max_steps, seed=seed, workers=workers)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    if json_:
        _print_json(res, True)
    else:
        typer.echo(format_switching(res))


@gait_app.command("report")
def gait_report_cmd(
    out: Annotated[Path, typer.Option(help="output directory (created)")],
    sigmas: Annotated[str, typer.Option(help="disturbance levels [N m]")
                      ] = "0.5,1,2,2.733,4,6,8,10",
    mc_sigmas: Annotated[str, typer.Option(help="levels also run by Monte Carlo")] = "8,10",
    basin_grid: Annotated[int, typer.Option(help="cells per basin axis")] = 60,
    radii: Annotated[str, typer.Option(help="mesh radii [std], coarse to fine")] = "1.0,0.7",
    samples: Annotated[int, typer.Option(help="one-step walks per mesh state")] = 40,
    mc_walks: Annotated[int, typer.Option(help="Monte Carlo walks per level")] = 200,
    workers: CoreWorkers = 2,
) -> None:
    """The gait study of the paper's controllers (OZC, retuned OZC, NMPC at R = 0.045):
    multipliers, basins, MFPT against sigma; report.md and figures in --out."""
    try:
        sg, mcs, rs = _floats(sigmas, "--sigmas"), _floats(mc_sigmas, "--mc-sigmas"), \
            _floats(radii, "--radii")
        if basin_grid < 2 or samples < 1 or mc_walks < 1:
            raise UsageError("--basin-grid >= 2, --samples >= 1, --mc-walks >= 1")
        from rimless.outputs import prepare_output_dir

        prepare_output_dir(out)
        from rimless.experiments.gait_study import gait_report

        gait_report(out, sigmas=sg, mc_sigmas=mcs, basin_grid=basin_grid, radii=rs,
                    samples=samples, mc_walks=mc_walks, workers=workers)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    typer.echo(f"rimless gait report: wrote {out / 'report.md'}", err=True)


# ---------------------------------------------------------------- env (rimless.envs)
env_app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                      pretty_exceptions_enable=False,
                      help="The Gymnasium environments rimless/Walk2D-v0 and rimless/Walk3D-v0 "
                           "(docs/environments.md).")
app.add_typer(env_app, name="env")


@env_app.command("check")
def env_check(json_: Json = False) -> None:
    """Run gymnasium's environment checker on both environments and print their spaces
    (entries with units and bounds) and the checker's warnings."""
    try:
        from rimless.envs.check import check_environments, format_report

        results = check_environments()
    except (ParameterError, AssertionError, ValueError, RuntimeError) as e:
        fail(f"env check: {str(e).splitlines()[0] if str(e) else type(e).__name__}")
        return
    if json_:
        sys.stdout.write(json.dumps(results) + "\n")
    else:
        typer.echo(format_report(results))


# ---------------------------------------------------------------- optimal-gait (rimless.optimal)
optimal_app = typer.Typer(add_completion=False, rich_markup_mode=None,
                          pretty_exceptions_enable=False)
app.add_typer(optimal_app, name="optimal-gait")

TorqueLimit = Annotated[float, typer.Option(
    "--torque-limit", help="bound U on |u1| [N m]; 0: unbounded (torque spikes, see "
                           "docs/optimal-gait.md)")]


def _gait_settings(speed: float | None, torque_limit: float, torso_min: float,
                   torso_max: float, intervals: int, degree: int):
    import math

    from rimless.optimal import GaitSettings

    if not math.isfinite(torque_limit) or torque_limit < 0:
        raise UsageError(f"--torque-limit: must be a number >= 0 (0: unbounded), got "
                         f"{torque_limit}")
    if not (math.isfinite(torso_min) and math.isfinite(torso_max)):
        raise UsageError("--torso-min/--torso-max: must be finite numbers [rad]")
    s = GaitSettings(speed=speed, torque_limit=torque_limit if torque_limit > 0 else None,
                     torso_bounds=(torso_min, torso_max), n_intervals=intervals, degree=degree)
    s.check()
    return s


@optimal_app.callback(invoke_without_command=True)
def optimal_gait(
    ctx: typer.Context,
    speed: Annotated[float | None, typer.Option(
        help="average speed [m/s] (default: the speed of the preset's OZC walk)")] = None,
    free_speed: Annotated[bool, typer.Option(help="leave the speed free")] = False,
    torque_limit: TorqueLimit = 10.0,
    torso_min: Annotated[float, typer.Option(help="lower bound on theta2 [rad]")] = -1.4,
    torso_max: Annotated[float, typer.Option(help="upper bound on theta2 [rad]")] = 1.4,
    intervals: Annotated[int, typer.Option(help="collocation intervals of the first mesh "
                                                "(doubled until SR changes by < 0.5%)")] = 20,
    degree: Annotated[int, typer.Option(help="collocation degree (Legendre points)")] = 3,
    start: Annotated[str, typer.Option(help="initial guess: the cycle of ozc or nmpc")] = "ozc",
    second_start: Annotated[bool, typer.Option(
        help="also solve from the other controller's cycle and report both")] = False,
    replay_steps: Annotated[int, typer.Option(
        help="steps of the closed-loop replay in the simulator (0: one open-loop step only)")
                            ] = 20,
    preset: Preset = "paper-2d",
    set_: Sets = None,
    config: ConfigFile = None,
    json_: Json = False,
    out: Annotated[Path | None, typer.Option(
        help="directory for gait.csv/.npz/.json and fig_optimal_gait.png")] = None,
) -> None:
    """Energy-optimal periodic gait (direct collocation, IPOPT): SR_min at a speed, with its
    replay in the hybrid simulator.  `rimless optimal-gait frontier` for SR_min against
    speed."""
    if ctx.invoked_subcommand is not None:
        return
    try:
        if start not in ("ozc", "nmpc"):
            raise UsageError(f"--start: expected ozc or nmpc, got {start!r}")
        if speed is not None and free_speed:
            raise UsageError("--speed and --free-speed: give one of them")
        if replay_steps < 0:
            raise UsageError(f"--replay-steps: must be >= 0, got {replay_steps}")
        cfg = build_config(preset, config, set_, {})
        from rimless.model import robot_info

        if not robot_info(cfg.model).actuated:
            raise UsageError(f"model: the optimal gait needs an actuated robot; {cfg.model!r} "
                             f"has no input")
        settings = _gait_settings(speed, torque_limit, torso_min, torso_max, intervals, degree)
        if out is not None:
            from rimless.outputs import prepare_output_dir

            prepare_output_dir(out)
        from dataclasses import replace

        from rimless.optimal.check import gait_with_checks

        if speed is None and not free_speed:
            from rimless.sim import simulate

            walk = simulate(cfg.replace(controller="ozc"))
            v = walk.summary()["speed_mps"]
            if walk.status != "ok" or v is None:
                raise UsageError(f"--speed: the preset's OZC walk did not walk "
                                 f"({walk.status}); give --speed")
            settings = replace(settings, speed=float(v))
        checked = gait_with_checks(cfg, settings, start=start, replay_steps=replay_steps,
                                   second_start=({"ozc": "nmpc", "nmpc": "ozc"}[start]
                                                 if second_start else None))
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    summary = checked.summary()
    if out is not None:
        from rimless.experiments.optimal_report import write_gait

        summary["files"] = write_gait(out, checked)
    if json_:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        rp = summary["replay"] or {}
        typer.echo(f"rimless optimal-gait: {summary['status']} ({summary['solver_status']}); "
                   f"speed {summary['speed_mps']} m/s, "
                   f"{'SR of the finest mesh' if summary['reason'] else 'SR_min'} "
                   f"{summary['specific_resistance']}, period {summary['period_s']} s, "
                   f"{summary['mesh']['intervals']} intervals; replay SR "
                   f"{rp.get('specific_resistance')}, periodicity error "
                   f"{rp.get('periodicity_error')}", err=True)
    if summary["status"] in ("unbounded", "not_converged"):
        # ran, but the result is not an optimum (infeasible requests keep exit status 0)
        typer.echo(f"rimless optimal-gait: {summary['status']}, not an optimum: "
                   f"{summary['reason']}", err=True)
        raise typer.Exit(1)


@optimal_app.command("frontier")
def optimal_frontier(
    out: Annotated[Path, typer.Option(help="output directory (created)")],
    speed_min: Annotated[float, typer.Option(help="lowest speed [m/s]")] = 0.40,
    speed_max: Annotated[float, typer.Option(help="highest speed [m/s]")] = 1.10,
    speed_step: Annotated[float, typer.Option(help="speed step [m/s]")] = 0.05,
    torque_limit: TorqueLimit = 10.0,
    sigma: Annotated[float, typer.Option(
        help="disturbance sigma [N m] of the disturbed controller walks (default: the "
             "calibrated paper-2d value)")] = 2.733,
    seeds: Annotated[int, typer.Option(help="seeds of the disturbed walks (0: none)")] = 10,
    preset: Preset = "paper-2d",
    set_: Sets = None,
    config: ConfigFile = None,
    json_: Json = False,
) -> None:
    """SR_min against speed with OZC's and NMPC's simulated cycles (and disturbed walks) on the
    same axes, the torque sweep, report.md, CSV and figures into DIR."""
    import math

    try:
        if not (0 < speed_min <= speed_max) or not speed_step > 0:
            raise UsageError("--speed-min/--speed-max/--speed-step: need 0 < min <= max and "
                             "step > 0")
        if not (math.isfinite(sigma) and sigma >= 0):
            raise UsageError(f"--sigma: must be a number >= 0, got {sigma}")
        if seeds < 0:
            raise UsageError(f"--seeds: must be >= 0, got {seeds}")
        cfg = build_config(preset, config, set_, {})
        settings = _gait_settings(None, torque_limit, -1.4, 1.4, 20, 3)
        from rimless.outputs import prepare_output_dir

        prepare_output_dir(out)
        n = int(math.floor((speed_max - speed_min) / speed_step + 1e-9)) + 1
        speeds = [round(speed_min + i * speed_step, 6) for i in range(n)]
        from rimless.control import available_controllers
        from rimless.experiments.optimal_report import frontier_study, write_frontier

        st = frontier_study(cfg, speeds=speeds, settings=settings, sigma=sigma,
                            seeds=tuple(range(1, seeds + 1)),
                            nmpc="nmpc" in available_controllers(),
                            log=lambda m: typer.echo(f"rimless optimal-gait: {m}", err=True))
        files = write_frontier(out, st)
    except (ParameterError, UsageError) as e:
        fail(str(e))
        return
    summary = {"out": str(out), "files": files, "paper_speed_mps": st.paper_speed,
               "sr_min_paper_speed": st.sr_min_paper, "timings": st.timings,
               "curve": [{"speed_mps": p.speed, "sr_min": p.sr_min if p.status == "ok"
                          else None, "status": p.status} for p in st.curve]}
    if json_:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        typer.echo(f"rimless optimal-gait frontier: wrote {out}; see {out / 'report.md'}",
                   err=True)


@optimal_app.command("track")
def optimal_track(
    out: Annotated[Path, typer.Option(help="output directory (created)")],
    seeds: Annotated[int, typer.Option(help="disturbance seeds (paired)")] = 20,
    sigma: Annotated[float, typer.Option(
        help="disturbance sigma [N m] (default: the calibrated paper-2d value)")] = 2.733,
    speed: Annotated[float, typer.Option(help="speed of the optimal gait tracked [m/s]")
                     ] = 0.7324,
    torque_limit: TorqueLimit = 10.0,
    preset: Preset = "paper-2d",
    set_: Sets = None,
    config: ConfigFile = None,
    json_: Json = False,
) -> None:
    """NMPC tracking the optimal torso trajectory theta2*(theta1) against the paper's
    constant-angle NMPC, paired over disturbance seeds (tracking.md/.csv/.json into DIR)."""
    import math

    try:
        if seeds < 2:
            raise UsageError(f"--seeds: must be >= 2 for a paired comparison, got {seeds}")
        if not (math.isfinite(sigma) and sigma >= 0):
            raise UsageError(f"--sigma: must be a number >= 0, got {sigma}")
        if not (math.isfinite(speed) and speed > 0):
            raise UsageError(f"--speed: must be a number > 0, got {speed}")
        if not (math.isfinite(torque_limit) and torque_limit >= 0):
            raise UsageError(f"--torque-limit: must be a number >= 0, got {torque_limit}")
        cfg = build_config(preset, config, set_, {})
        from rimless.outputs import prepare_output_dir

        prepare_output_dir(out)
        from rimless.experiments.optimal_report import write_tracking
        from rimless.optimal.tracking import tracking_study

        st = tracking_study(cfg, sigma=sigma, seeds=range(1, seeds + 1), reference_speed=speed,
                            torque_limit=torque_limit if torque_limit > 0 else None)
        files = write_tracking(out, st)
    except (ParameterError, UsageError, ValueError) as e:
        fail(str(e))
        return
    summary = {"out": str(out), "files": files, **{k: v for k, v in st.as_dict().items()
                                                   if k != "rows"}}
    if json_:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        typer.echo(f"rimless optimal-gait track: wrote {out}; see {out / 'tracking.md'}",
                   err=True)


def main() -> None:
    """Entry point: usage errors become one line on stderr with exit status 2."""
    try:  # typer >= 0.20 vendors click
        from typer._click import exceptions as click_exc
    except ImportError:  # pragma: no cover - older typer
        from click import exceptions as click_exc

    try:
        rc = app(standalone_mode=False)
    except click_exc.NoArgsIsHelpError as e:
        typer.echo(e.ctx.get_help() if e.ctx else str(e), err=True)
        sys.exit(2)
    except click_exc.UsageError as e:
        typer.echo(f"rimless: error: {e.format_message()}".replace("\n", " "), err=True)
        sys.exit(2)
    except typer.Abort:
        typer.echo("rimless: interrupted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        typer.echo("rimless: interrupted", err=True)
        sys.exit(130)
    sys.exit(rc if isinstance(rc, int) else 0)


if __name__ == "__main__":
    main()
