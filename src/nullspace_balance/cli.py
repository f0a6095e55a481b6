"""Command-line interface `nullspace-balance` (typer): list scenarios, run one headless.

Exit codes (README "Exit codes"): 0 success; 1 internal error (one line, the traceback in a file)
or a simulation that diverged; 2 bad input (one line naming the field, path or option; nothing
run, nothing written); 3 the run completed but failed its own criterion (`runs.failed_criterion`);
130 / 143 interrupted by SIGINT / SIGTERM (the outputs of what ran are written).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from nullspace_balance.errors import NullspaceBalanceError, OutputError, RunInterrupted

if TYPE_CHECKING:
    from nullspace_balance.config import Config
    from nullspace_balance.runs import RunFolder

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,  # help texts are plain: "[s]" is a unit, not markup
    pretty_exceptions_enable=False,
    help="A redundant 7-DOF arm balances an inverted pendulum while you move its nullspace.",
)
_console = Console(highlight=False, soft_wrap=True)
_err = Console(stderr=True, soft_wrap=True, highlight=False)

# the options `run` and `identify` share
OutOption = Annotated[Path, typer.Option("--out", help="output directory")]
ConfigOption = Annotated[Path | None, typer.Option("--config", help="TOML file of overrides")]
SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", help="override one parameter: section.key=value (repeatable)"),
]
SeedOption = Annotated[int, typer.Option("--seed", help="random seed of the sensor noise")]


def _one_line(text: str, limit: int = 400) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _tell(message: str) -> None:
    """One plain line on stderr (user text is never read as markup)."""
    _err.print(_one_line(message), markup=False, highlight=False)


def _say(message: str) -> None:
    """Plain text on stdout."""
    _console.print(message, markup=False, highlight=False)


def _refuse(message: str) -> NoReturn:
    _tell(f"error: {message}")
    raise typer.Exit(code=2)


def _table(*headers: str, title: str | None = None) -> Table:
    """A table whose headers and title are plain text (units such as "[s]" stay)."""
    table = Table(title=Text(title) if title is not None else None)
    for header in headers:
        table.add_column(Text(header))
    return table


@dataclass
class _Session:
    """One invocation: the run folder once there is one (where a traceback goes)."""

    folder: RunFolder | None = None


def _guarded(body: Callable[[_Session], int]) -> None:
    """The one top-level handler of every command: an unexpected exception becomes one line and
    exit 1, its traceback written to the run folder (or a temporary file), never to the terminal."""
    from nullspace_balance.runs import EXIT_INTERNAL_ERROR, write_traceback

    session = _Session()
    try:
        code = body(session)
    except typer.Exit:
        raise
    except KeyboardInterrupt as exc:  # before the run's own handling took over
        code = exc.exit_code if isinstance(exc, RunInterrupted) else 130
        if session.folder is not None:
            with contextlib.suppress(Exception):
                session.folder.finish("interrupted", code, "interrupted")
        _tell("interrupted")
        raise typer.Exit(code) from None
    except Exception as exc:
        path = write_traceback(traceback.format_exc(), session.folder)
        line = _one_line(f"{type(exc).__name__}: {exc}", 300)
        if session.folder is not None:
            with contextlib.suppress(Exception):
                session.folder.finish("error", EXIT_INTERNAL_ERROR, line)
        _tell(f"internal error: {line} (traceback: {path})")
        raise typer.Exit(EXIT_INTERNAL_ERROR) from None
    if code:
        raise typer.Exit(code)


def _manifest(
    command: str, scenario: str | None, seed: int, duration_s: float | None, cfg: Config
) -> tuple[str, dict[str, object]]:
    """The effective configuration as TOML and the run.json fields known before the run."""
    import tomli_w

    from nullspace_balance.runs import command_line, config_sha256

    config_toml = tomli_w.dumps(cfg.to_dict())
    return config_toml, {
        "command": command,
        "scenario": scenario,
        "seed": seed,
        "duration_s": duration_s,
        "command_line": command_line(sys.argv),
        "config_sha256": config_sha256(config_toml),
    }


@app.command("list")
def list_scenarios() -> None:
    """List the scenarios with a one-line description each."""

    def body(session: _Session) -> int:
        from nullspace_balance.scenarios.catalogue import scenarios

        table = _table("scenario", "default duration [s]", "description")
        for s in scenarios().values():
            table.add_row(Text(s.name), Text(f"{s.default_duration_s:g}"), Text(s.description))
        _console.print(table)
        return 0

    _guarded(body)


def _load(
    config: Path | None, set_: list[str] | None, extra: Any = None
) -> Any:  # -> Config, refusing bad input
    from nullspace_balance.config import load_config, refuse_repeated_keys
    from nullspace_balance.controller.loop import check_design

    try:
        refuse_repeated_keys(set_ or ())
        cfg = load_config(config, set_ or (), extra=extra)
        check_design(cfg)  # an unstabilisable LQR, a missing solver, ... refused before the run
    except NullspaceBalanceError as exc:
        _refuse(str(exc))
    return cfg


def _prepare(
    out: Path, info: dict[str, Any], guard: Any, session: _Session, config: Path | None
) -> RunFolder:
    from nullspace_balance.runs import RunFolder

    try:  # the run's own --config is never deleted, even if an earlier run wrote it there
        folder = RunFolder.prepare(out, info, guard, keep=(config,) if config else ())
    except OutputError as exc:
        _refuse(str(exc))
    session.folder = folder
    return folder


@app.command()
def run(
    scenario: Annotated[str, typer.Argument(help="scenario name (see `list`)")],
    out: OutOption,
    config: ConfigOption = None,
    set_: SetOption = None,
    seed: SeedOption = 0,
    duration: Annotated[float | None, typer.Option("--duration", help="simulated time [s]")] = None,
    video: Annotated[
        bool,
        typer.Option(
            "--video", help="also film the run: --out/SCENARIO.mp4 ([video] section, headless)"
        ),
    ] = False,
) -> None:
    """Run SCENARIO headless; write run.json, metrics.json, timing.json, config.toml,
    timeseries.csv (streamed as it runs) and figures/*.png to --out (and SCENARIO.mp4 with
    --video)."""
    _guarded(lambda session: _run(session, scenario, out, config, set_, seed, duration, video))


def _run(
    session: _Session,
    scenario: str,
    out: Path,
    config: Path | None,
    set_: list[str] | None,
    seed: int,
    duration: float | None,
    video: bool = False,
) -> int:
    if video:  # MuJoCo picks its GL backend when first imported: offscreen, no display needed
        os.environ.setdefault("MUJOCO_GL", "egl")

    from nullspace_balance.runs import (
        EXIT_CRITERION_FAILED,
        EXIT_INTERNAL_ERROR,
        EXIT_OK,
        SignalGuard,
        failed_criterion,
        interrupted_outputs,
    )
    from nullspace_balance.scenarios.base import RunRequest
    from nullspace_balance.scenarios.catalogue import get_scenario

    try:
        chosen = get_scenario(scenario)
    except NullspaceBalanceError as exc:
        _refuse(str(exc))
    cfg = _load(config, set_, chosen.config_defaults)
    try:  # what only the scenario knows, e.g. the fault campaign's class names
        chosen.check(cfg)
    except NullspaceBalanceError as exc:
        _refuse(str(exc))
    if seed < 0:
        _refuse(f"--seed {seed}: must be a non-negative integer")
    duration_s = chosen.default_duration_s if duration is None else duration
    if not math.isfinite(duration_s) or not 0.0 < duration_s <= 3600.0:
        _refuse(f"--duration {duration_s}: must be a finite number of seconds in (0, 3600]")
    if duration_s < chosen.min_duration_s:
        _refuse(
            f"--duration {duration_s}: {chosen.name} needs at least {chosen.min_duration_s:g} s "
            f"(its scripted events end then); accepted: [{chosen.min_duration_s:g}, 3600]"
        )
    config_toml, info = _manifest("run", chosen.name, seed, duration_s, cfg)
    recorder = None
    if video:
        from nullspace_balance.scenarios.video import VideoRecorder, check_video_available

        try:
            check_video_available()
        except NullspaceBalanceError as exc:
            _refuse(str(exc))
    with SignalGuard() as guard:
        folder = _prepare(out, info, guard, session, config)
        folder.write_text("config.toml", config_toml)
        if video:
            recorder = VideoRecorder(folder.record(f"{chosen.name}.mp4"), cfg)
        try:
            try:
                result = chosen.run(
                    RunRequest(
                        config=cfg,
                        seed=seed,
                        duration_s=duration_s,
                        recorder=folder,
                        out_dir=out,
                        progress=True,
                        video=recorder,
                    )
                )
            finally:
                if recorder is not None:
                    recorder.close()
        except RunInterrupted as exc:
            with folder.writing():
                metrics, figures = interrupted_outputs(folder, cfg.control.fall_threshold_deg, exc)
                folder.close_logs()
                folder.write_metrics(metrics)
                folder.write_figures(figures)
                where = (
                    f" at {metrics['simulated_time_s']:.2f} s simulated"
                    if "simulated_time_s" in metrics
                    else ""
                )
                said = f"interrupted by {exc.signal_name}{where}"
                folder.finish("interrupted", exc.exit_code, said)
            rows = metrics["samples_logged"]
            if rows:
                _tell(f"{said}: log ({rows} samples), metrics and figures of what ran in {out}")
            else:
                _tell(f"{said}: nothing was logged yet (metrics.json and run.json say so, {out})")
            return exc.exit_code
        except NullspaceBalanceError as exc:
            folder.finish("failed", EXIT_INTERNAL_ERROR, _one_line(str(exc)))
            _tell(f"run failed: {exc}")
            return EXIT_INTERNAL_ERROR
        late: RunInterrupted | None = None
        try:
            with folder.writing():
                folder.write_metrics(result.metrics)
                folder.write_log(result.log)
                folder.write_figures(result.figures)
        except RunInterrupted as exc:  # the outputs are complete: the run had ended
            late = exc
        code, status = EXIT_OK, "succeeded"
        message: str | None = None
        if result.metrics.get("simulation_error"):
            code, status = EXIT_INTERNAL_ERROR, "failed"
            message = f"run ended early: {result.metrics['simulation_error']}"
        elif (why := failed_criterion(result.metrics)) is not None:
            code, status, message = EXIT_CRITERION_FAILED, "failed_criterion", why
        if late is not None:
            code, status = late.exit_code, "interrupted"
            message = (
                f"interrupted by {late.signal_name} after the run completed (outputs complete)"
            )
        folder.finish(status, code, message)
    _summary(chosen.name, result.metrics, out)
    if recorder is not None:
        if recorder.frames_written:
            _say(
                f"video: {recorder.path} ({recorder.frames_written} frames, "
                f"{cfg.video.fps} fps, {cfg.video.width_px}x{cfg.video.height_px})"
            )
        else:
            _say(f"video: none ({chosen.name} has no closed-loop run to film)")
    if message:
        _tell(message)
    return code


@app.command()
def identify(
    out: OutOption,
    config: ConfigOption = None,
    set_: SetOption = None,
    seed: SeedOption = 0,
) -> None:
    """Identify the simulated robot over its RobotInterface (rod locked): link parameters, friction
    and torque offsets from the joint torque sensors, and the Cartesian dynamics from circles
    (paper sec. 2.3, eq. 5-7); write metrics.json, figures/ and identified.toml (a `run --config`
    file) to --out."""
    _guarded(lambda session: _identify(session, out, config, set_, seed))


def _identify(
    session: _Session, out: Path, config: Path | None, set_: list[str] | None, seed: int
) -> int:

    from nullspace_balance.runs import (
        EXIT_INTERNAL_ERROR,
        EXIT_OK,
        SignalGuard,
    )

    cfg = _load(config, set_, {"pendulum": {"locked": True}})
    if seed < 0:
        _refuse(f"--seed {seed}: must be a non-negative integer")
    if not cfg.pendulum.locked:
        _refuse("pendulum.locked: identification needs the rod locked (true), got false")
    import dataclasses

    from nullspace_balance.identify import identify_robot
    from nullspace_balance.plots.identification import dynamics_figure, identification_figure
    from nullspace_balance.sim.plant import SimulatedRobot

    config_toml, info = _manifest("identify", None, seed, None, cfg)
    with SignalGuard() as guard:
        folder = _prepare(out, info, guard, session, config)
        folder.write_text("config.toml", config_toml)
        try:
            robot = SimulatedRobot(cfg, seed=seed)
            result = identify_robot(robot, cfg, truth=lambda: robot.truth().p_world_flange_m[:2])
            result = dataclasses.replace(
                result, plant=cfg.plant.model_dump()
            )  # the simulated robot
        except RunInterrupted as exc:
            with folder.writing():
                folder.write_metrics({"interrupted": True, "signal": exc.signal_name})
                folder.finish("interrupted", exc.exit_code, f"interrupted by {exc.signal_name}")
            _tell(f"interrupted by {exc.signal_name}: identification incomplete ({out})")
            return exc.exit_code
        except NullspaceBalanceError as exc:
            folder.finish("failed", EXIT_INTERNAL_ERROR, _one_line(str(exc)))
            _tell(f"identify failed: {exc}")
            return EXIT_INTERNAL_ERROR
        metrics = result.metrics()
        with folder.writing():
            folder.write_metrics(metrics)
            toml_path = folder.path / "identified.toml"
            result.write_toml(toml_path)
            folder.record("identified.toml")
            folder.write_figures(
                {
                    "fig3": identification_figure(result.cartesian),
                    "dynamics": dynamics_figure(result.dynamics),
                }
            )
            folder.finish("succeeded", EXIT_OK, result.cartesian.verdict)
    shown = {k: v for k, v in metrics.items() if k not in ("phase_gain_table", "dynamics")}
    shown.update(
        {
            f"dynamics.{k}": v
            for k, v in metrics["dynamics"].items()
            if not isinstance(v, list) or len(v) <= 7
        }
    )
    _summary("identify", shown, out)
    _say(f"identified config: {out / 'identified.toml'}  ({result.cartesian.verdict})")
    return EXIT_OK


@app.command()
def live(
    config: ConfigOption = None,
    set_: SetOption = None,
    seed: SeedOption = 0,
    duration: Annotated[
        float | None, typer.Option("--duration", help="simulated time [s]; default: until closed")
    ] = None,
    panel: Annotated[
        bool,
        typer.Option(
            "--panel", help="also serve the JSON API for scripts (the browser GUI is `lab`)"
        ),
    ] = False,
    port: Annotated[int, typer.Option("--port", help="panel port on 127.0.0.1")] = 8765,
    viewer: Annotated[
        bool, typer.Option("--viewer/--no-viewer", help="open the MuJoCo desktop viewer")
    ] = True,
    device: Annotated[
        str | None,
        typer.Option(
            "--device",
            help="teach device of the elbow: keyboard (keypad keys in the viewer), spacemouse "
            "(pip install 'nullspace_balance[spacemouse]') or none; default: keyboard, or the "
            "panel's jog with --panel",
        ),
    ] = None,
) -> None:
    """Balance in real time. In the MuJoCo viewer, Ctrl + right-drag on a link pushes the arm (it
    yields through its nullspace) and on the green sphere moves the tracked obstacle (the arm
    avoids it); the keypad jogs the elbow (8/2 x, 6/4 y, 9/3 z, 5 translate/rotate, 0 stop). With
    --panel a loopback JSON API lets scripts jog the elbow, push the arm and move the sphere (the
    printed URL carries the session's token). Ctrl+C ends the session (summary printed, exit
    130)."""
    _guarded(
        lambda session: _live(session, config, set_, seed, duration, panel, port, viewer, device)
    )


def _live(
    session: _Session,
    config: Path | None,
    set_: list[str] | None,
    seed: int,
    duration: float | None,
    panel: bool,
    port: int,
    viewer: bool,
    device: str | None = None,
) -> int:
    from nullspace_balance.runs import EXIT_CRITERION_FAILED, EXIT_OK, SignalGuard

    cfg = _load(config, set_)
    devices = ("keyboard", "spacemouse", "none")
    if device is not None and device not in devices:
        _refuse(f"--device {device}: accepted: {', '.join(devices)}")
    if panel and device in ("keyboard", "spacemouse"):
        _refuse(f"--device {device} with --panel: one teach device at a time (the panel has one)")
    if device == "keyboard" and not viewer:
        _refuse("--device keyboard needs the viewer (its keys arrive through the viewer's window)")
    if device is None:
        device = "none" if panel or not viewer else "keyboard"
    if duration is not None and not (math.isfinite(duration) and duration > 0.0):
        _refuse(f"--duration {duration}: must be a positive finite number of seconds")
    if not viewer and not panel and device != "spacemouse":
        _refuse(
            "--no-viewer needs --panel or --device spacemouse (otherwise nothing could interact "
            "with the arm)"
        )
    if not 0 <= port <= 65535:
        _refuse(f"--port {port}: must be in [0, 65535] (0 picks a free port)")
    if (
        viewer
        and sys.platform.startswith("linux")
        and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    ):
        _refuse(
            "live needs a display (DISPLAY is not set): run it on a desktop, under xvfb-run, "
            "or with --no-viewer --panel"
        )
    from nullspace_balance.devices.base import Device
    from nullspace_balance.live.desktop import NullViewer, run_live
    from nullspace_balance.live.panel import ControlPanel

    def stopped(reason: str) -> None:
        _say(f"supervisor stop: {reason} (the arm is held)")

    with contextlib.ExitStack() as stack:
        teach: Device | None = None
        key_callback: Callable[[int], None] | None = None
        key_help = ""
        t = cfg.teach
        if device == "keyboard":
            from nullspace_balance.devices.keyboard import KEY_HELP, KeyboardTeachDevice

            keyboard = KeyboardTeachDevice(
                t.keyboard_speed_m_s, t.keyboard_angular_speed_rad_s, t.keyboard_hold_s
            )
            teach, key_callback, key_help = keyboard, keyboard.key_callback, KEY_HELP
        elif device == "spacemouse":
            from nullspace_balance.devices.spacemouse import INSTALL_HINT, spacemouse_device

            try:
                teach = stack.enter_context(
                    spacemouse_device(
                        t.spacemouse_speed_max_m_s,
                        t.spacemouse_angular_speed_max_rad_s,
                        t.spacemouse_deadband,
                        t.spacemouse_poll_period_s,
                    )
                )
            except (ImportError, OSError) as exc:
                _refuse(f"--device spacemouse: {_one_line(str(exc), 120)}; {INSTALL_HINT}")
            except (RuntimeError, ValueError) as exc:
                _refuse(f"--device spacemouse: {_one_line(str(exc), 200)} (is it plugged in?)")
        server = None
        if panel:
            try:
                server = stack.enter_context(ControlPanel(port=port))
            except OSError as exc:
                _refuse(f"--port {port}: cannot serve the panel there ({exc})")
            _say(f"control panel: {server.url}" if server is not None else "")
        stack.enter_context(SignalGuard())  # SIGTERM ends the session like Ctrl+C
        try:
            summary = run_live(
                cfg,
                seed=seed,
                duration_s=duration,
                viewer_factory=None if viewer else (lambda m, d: NullViewer()),
                on_stop=stopped,
                panel=server,
                teach_device=teach,
                key_callback=key_callback,
                key_help=key_help,
            )
        except NullspaceBalanceError as exc:
            _tell(f"live failed: {exc}")
            return 1
    table = _table("live session", "value")
    for key, value in vars(summary).items():
        table.add_row(Text(key), Text(_format_value(value)))
    _console.print(table)
    if summary.interrupted_by:
        code = 128 + int(signal.Signals[summary.interrupted_by])
        _tell(f"interrupted by {summary.interrupted_by} (session summary above)")
        return code
    if summary.stop_reason != "none":
        _tell(f"supervisor stop: {summary.stop_reason}")
        return EXIT_CRITERION_FAILED
    return EXIT_OK


@app.command()
def lab(
    config: ConfigOption = None,
    set_: SetOption = None,
    seed: SeedOption = 0,
    duration: Annotated[
        float | None, typer.Option("--duration", help="simulated time [s]; default: until Ctrl+C")
    ] = None,
    port: Annotated[int, typer.Option("--port", help="port on 127.0.0.1 (0: a free one)")] = 8080,
) -> None:
    """Balance in real time with a 3D scene in the browser (viser, loopback only): drag the elbow
    gizmo (the teach device) and the sphere's gizmo (the tracked obstacle), push a link, tune the
    subtask weights, the touch gain and the LQR weights, watch the plots of tilt, obstacle
    distance and |tau_ext|; pause, drop the rod, restart. Every tab that opens the printed URL sees
    the same session. Ctrl+C ends the session (summary printed, exit 130)."""
    _guarded(lambda session: _lab(session, config, set_, seed, duration, port))


def _lab(
    session: _Session,
    config: Path | None,
    set_: list[str] | None,
    seed: int,
    duration: float | None,
    port: int,
) -> int:
    from nullspace_balance.runs import EXIT_CRITERION_FAILED, EXIT_OK, SignalGuard

    cfg = _load(config, set_)
    if duration is not None and not (math.isfinite(duration) and duration > 0.0):
        _refuse(f"--duration {duration}: must be a positive finite number of seconds")
    if not 0 <= port <= 65535:
        _refuse(f"--port {port}: must be in [0, 65535] (0 picks a free port)")
    try:
        import viser  # noqa: F401
    except ImportError:
        _refuse("lab needs viser: pip install 'nullspace_balance[lab]'")
    from nullspace_balance.live.lab import LabApp

    def stopped(reason: str) -> None:
        _say(f"supervisor stop: {reason} (the arm is held; Restart releases the rod again)")

    try:
        app_ = LabApp(cfg, seed=seed, port=port)
    except OSError as exc:
        _refuse(f"--port {port}: cannot serve the lab there ({exc})")
    with app_, SignalGuard():
        _say(f"lab: {app_.url}  (loopback only; Ctrl+C ends the session)")
        try:
            summary = app_.run(duration, on_stop=stopped)
        except NullspaceBalanceError as exc:
            _tell(f"lab failed: {exc}")
            return 1
    table = _table("lab session", "value")
    for key, value in vars(summary).items():
        table.add_row(Text(key), Text(_format_value(value)))
    _console.print(table)
    if summary.interrupted_by:
        _tell(f"interrupted by {summary.interrupted_by} (session summary above)")
        return 128 + int(signal.Signals[summary.interrupted_by])
    if summary.stop_reason != "none":
        _tell(f"supervisor stop: {summary.stop_reason}")
        return EXIT_CRITERION_FAILED
    return EXIT_OK


@app.command()
def sweep(
    out: Annotated[Path | None, typer.Option("--out", help="sweep directory (resumable)")] = None,
    param: Annotated[
        list[str] | None,
        typer.Option(
            "--param",
            help="a swept parameter: section.key=START:STOP:N or section.key=v1,v2,... (repeatable)",
        ),
    ] = None,
    seeds: Annotated[int, typer.Option("--seeds", help="runs per combination")] = 1,
    scenario: Annotated[
        str, typer.Option("--scenario", help="scenario of every run")
    ] = "stabilize",
    backend: Annotated[str, typer.Option("--backend", help="local | dask")] = "local",
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="Dask scheduler address (dask; default: a LocalCluster)"),
    ] = None,
    workers: Annotated[
        int, typer.Option("--workers", help="processes (0: one per core; dask: tasks in flight)")
    ] = 0,
    timeout: Annotated[
        float | None, typer.Option("--timeout", help="per-task limit [s] (default: none)")
    ] = None,
    duration: Annotated[
        float | None, typer.Option("--duration", help="simulated time per run [s]")
    ] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
    seed: Annotated[
        int, typer.Option("--seed", help="sweep seed (the runs' seeds derive from it)")
    ] = 0,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="only redraw the figures of this sweep directory")
    ] = None,
) -> None:
    """Run SCENARIO over every combination of the --param values x --seeds on a process pool or a
    Dask cluster; rows stream into DIR/results.parquet, figures into DIR/figures/. Rerun the same
    command to resume (only the missing tasks run)."""
    _guarded(
        lambda session: _sweep(
            out,
            param,
            seeds,
            scenario,
            backend,
            scheduler,
            workers,
            timeout,
            duration,
            config,
            set_,
            seed,
            plot,
        )
    )


def _sweep(
    out: Path | None,
    param: list[str] | None,
    seeds: int,
    scenario: str,
    backend: str,
    scheduler: str | None,
    workers: int,
    timeout: float | None,
    duration: float | None,
    config: Path | None,
    set_: list[str] | None,
    seed: int,
    plot: Path | None,
) -> int:
    import importlib.util

    from nullspace_balance.executor import check_scheduler, dask_available
    from nullspace_balance.runs import EXIT_OK, SignalGuard

    if importlib.util.find_spec("pyarrow") is None:
        _refuse("sweep: the package 'pyarrow' is missing; install nullspace_balance[sweep]")
    if plot is not None:
        from nullspace_balance.sweep.run import plot_sweep

        try:
            paths = plot_sweep(plot)
        except NullspaceBalanceError as exc:
            _refuse(str(exc))
        for path in paths:
            _say(f"figure: {path}")
        return EXIT_OK
    from nullspace_balance.scenarios.catalogue import get_scenario
    from nullspace_balance.sweep.run import plan_sweep, run_sweep
    from nullspace_balance.sweep.spec import SweepSpec, parse_param

    if out is None:
        _refuse("--out: give the sweep directory (or --plot DIR to redraw one)")
    try:
        if backend not in ("local", "dask"):
            raise NullspaceBalanceError(f"--backend {backend}: accepted: local, dask")
        if scheduler is not None and backend != "dask":
            raise NullspaceBalanceError("--scheduler: only with --backend dask")
        if workers < 0:
            raise NullspaceBalanceError(f"--workers {workers}: must be >= 0 (0: one per core)")
        if timeout is not None and not (math.isfinite(timeout) and timeout > 0.0):
            raise NullspaceBalanceError(
                f"--timeout {timeout}: must be a positive number of seconds"
            )
        chosen = get_scenario(scenario)
        spec = SweepSpec(
            scenario=chosen.name,
            axes=tuple(parse_param(p) for p in param or ()),
            seeds=seeds,
            sweep_seed=seed,
            duration_s=chosen.default_duration_s if duration is None else float(duration),
            overrides=tuple(set_ or ()),
            config_file=None if config is None else str(config),
        )
        plan = plan_sweep(out, spec)
        if backend == "dask":
            if scheduler is not None:
                check_scheduler(scheduler)
            elif not dask_available():
                raise NullspaceBalanceError(
                    "--backend dask: the package 'distributed' is missing; "
                    "install nullspace_balance[sweep]"
                )
    except NullspaceBalanceError as exc:
        _refuse(str(exc))
    done = len(plan.tasks) - len(plan.todo)
    _say(
        f"sweep: {len(plan.tasks)} tasks ({len(plan.tasks) // seeds} combinations x {seeds} seeds)"
        + (f", {done} already done, {len(plan.todo)} to run" if done else "")
        + f" on {backend}"
        + (f" at {scheduler}" if scheduler else "")
    )
    with SignalGuard() as guard:  # SIGINT / SIGTERM: the finished rows are kept, then exit 130/143
        outcome = run_sweep(
            out,
            plan,
            backend=backend,
            scheduler=scheduler,
            workers=workers or None,
            timeout_s=timeout,
            progress=True,
        )
    rate = outcome.ran / outcome.wall_time_s if outcome.wall_time_s > 0 else 0.0
    _say(
        f"ran {outcome.ran} tasks in {outcome.wall_time_s:.1f} s ({rate:.2f} tasks/s), "
        f"{outcome.not_ok} not ok; table: {outcome.table}; figures: {out / 'figures'}/"
    )
    if outcome.interrupted:
        _tell(
            f"interrupted: {outcome.already_done + outcome.ran} of {outcome.total} tasks kept; "
            "rerun the same command to run the rest"
        )
        return guard.received.exit_code if guard.received is not None else 130
    return EXIT_OK


@app.command()
def report(
    out: OutOption,
    quick: Annotated[
        bool,
        typer.Option("--quick", help="reduced durations and grids (under 2 minutes on 2 cores)"),
    ] = False,
    config: ConfigOption = None,
    set_: SetOption = None,
    workers: Annotated[int, typer.Option("--workers", help="processes (0: one per core)")] = 0,
    timeout: Annotated[
        float | None, typer.Option("--timeout", help="per-task limit [s] (default: none)")
    ] = None,
) -> None:
    """Rerun the paper's experiments (figs. 3, 5-9, the r0 steps, the compensation study, the
    eq. 11 baseline) through the run executor; write report.html (self-contained), report.md,
    figures/ and each experiment's run folder under runs/ to --out. Exit 0 when every claim holds,
    3 when a verdict does not (run.json says which), 1 when an experiment ended in an error."""
    _guarded(lambda session: _report(session, out, quick, config, set_, workers, timeout))


def _report(
    session: _Session,
    out: Path,
    quick: bool,
    config: Path | None,
    set_: list[str] | None,
    workers: int,
    timeout: float | None,
) -> int:
    from nullspace_balance.config import refuse_repeated_keys
    from nullspace_balance.report import (
        check_report_dir,
        exit_status,
        plan_report,
        run_report,
        write_report,
    )
    from nullspace_balance.runs import SignalGuard, command_line

    try:
        refuse_repeated_keys(set_ or ())
        if workers < 0:
            raise NullspaceBalanceError(f"--workers {workers}: must be >= 0 (0: one per core)")
        if timeout is not None and not (math.isfinite(timeout) and timeout > 0.0):
            raise NullspaceBalanceError(
                f"--timeout {timeout}: must be a positive number of seconds"
            )
        plan = plan_report(out, quick=quick, config_file=config, overrides=set_ or ())
        check_report_dir(out)
    except NullspaceBalanceError as exc:
        _refuse(str(exc))
    info = {
        "command": "report",
        "scenario": None,
        "seed": None,
        "duration_s": None,
        "quick": quick,
        "experiments": [p.name for p in plan.planned],
        "command_line": command_line(sys.argv),
    }
    with SignalGuard() as guard:
        folder = _prepare(out, info, guard, session, config)
        _say(f"report: {len(plan.planned)} experiments{' (quick)' if quick else ''} into {out}")
        result = run_report(
            plan,
            workers=workers or None,
            timeout_s=timeout,
            progress=True,
            assembling=guard.deferred,
        )
        with folder.writing():
            write_report(folder, result)
            code, status, message = exit_status(result)
            if guard.received is not None:
                code, status = guard.received.exit_code, "interrupted"
                message = (
                    f"interrupted by {guard.received.signal_name}: the report shows what finished"
                )
            folder.finish(status, code, message)
    table = _table("experiment", "verdict", "our figure", title="paper report")
    from nullspace_balance.report.render import headline

    for o in result.outcomes:
        table.add_row(Text(o.experiment.name), Text(o.verdict), Text(headline(o)))
    _console.print(table)
    _say(f"report: {out / 'report.html'}  {out / 'report.md'}  ({result.wall_time_s:.0f} s)")
    if message:
        _tell(message)
    return code


def _format_value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        if all(not isinstance(v, dict) for v in value.values()):
            return ", ".join(f"{k}={_format_value(v)}" for k, v in value.items())
        return f"({len(value)} entries, see metrics.json)"
    return str(value)


def _summary(name: str, metrics: Any, out: Path) -> None:
    table = _table("metric", "value", title=name)
    for key, value in metrics.items():
        table.add_row(Text(str(key)), Text(_format_value(value)))
    _console.print(table)
    _say(f"metrics: {out / 'metrics.json'}   figures: {out / 'figures'}/")


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `nullspace-balance` script. A usage error (unknown option, a value that
    is not a number, a missing argument) is one line and exit 2; the commands' own handler reports
    everything else; what is left here is one line and exit 1 (traceback in a temporary file)."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        code = app(args=argv, prog_name="nullspace-balance", standalone_mode=False)
    except typer.Abort:
        _tell("interrupted")
        sys.exit(130)
    except KeyboardInterrupt:
        _tell("interrupted")
        sys.exit(130)
    except Exception as exc:
        message = getattr(exc, "format_message", None)
        exit_code = getattr(exc, "exit_code", None)
        if callable(message) and isinstance(exit_code, int):  # typer's usage errors
            if type(exc).__name__ == "NoArgsIsHelpError":
                _say(str(message()))  # the help text
            else:
                ctx = getattr(exc, "ctx", None)
                where = getattr(ctx, "command_path", "nullspace-balance")
                _tell(f"error: {message()} (see: {where} --help)")
            sys.exit(exit_code)
        from nullspace_balance.runs import write_traceback

        path = write_traceback(traceback.format_exc(), None)
        _tell(
            f"internal error: {_one_line(f'{type(exc).__name__}: {exc}', 300)} (traceback: {path})"
        )
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
