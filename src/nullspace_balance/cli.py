"""Command-line interface `nullspace-balance` (typer): list scenarios, run one headless."""

from __future__ import annotations

import contextlib
import math
import os
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from nullspace_balance.errors import NullspaceBalanceError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="A redundant 7-DOF arm balances an inverted pendulum while you move its nullspace.",
)
_console = Console()

# the options `run` and `identify` share
OutOption = Annotated[Path, typer.Option("--out", help="output directory")]
ConfigOption = Annotated[Path | None, typer.Option("--config", help="TOML file of overrides")]
SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", help="override one parameter: section.key=value (repeatable)"),
]
SeedOption = Annotated[int, typer.Option("--seed", help="random seed of the sensor noise")]
_err = Console(stderr=True, soft_wrap=True)


def _refuse(message: str) -> None:
    _err.print(f"error: {message}", markup=False, highlight=False)
    raise typer.Exit(code=2)


@app.command("list")
def list_scenarios() -> None:
    """List the scenarios with a one-line description each."""
    from nullspace_balance.scenarios.catalogue import scenarios

    table = Table("scenario", "default duration [s]", "description")
    for s in scenarios().values():
        table.add_row(s.name, f"{s.default_duration_s:g}", s.description)
    _console.print(table)


@app.command()
def run(
    scenario: Annotated[str, typer.Argument(help="scenario name (see `list`)")],
    out: OutOption,
    config: ConfigOption = None,
    set_: SetOption = None,
    seed: SeedOption = 0,
    duration: Annotated[float | None, typer.Option("--duration", help="simulated time [s]")] = None,
) -> None:
    """Run SCENARIO headless; write metrics.json, figures/*.png and timeseries.csv to --out."""
    from nullspace_balance.config import load_config
    from nullspace_balance.controller.loop import check_design
    from nullspace_balance.scenarios.base import RunRequest
    from nullspace_balance.scenarios.catalogue import get_scenario

    try:
        chosen = get_scenario(scenario)
        cfg = load_config(config, set_ or (), extra=chosen.config_defaults)
        check_design(cfg)  # an unstabilisable LQR, a missing solver, ... refused before the run
    except NullspaceBalanceError as exc:
        _refuse(str(exc))
        return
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
    if out.exists() and not out.is_dir():
        _refuse(f"--out {out}: exists and is not a directory")
    try:
        result = chosen.run(RunRequest(config=cfg, seed=seed, duration_s=duration_s))
    except NullspaceBalanceError as exc:
        _err.print(f"run failed: {exc}", markup=False)
        raise typer.Exit(code=1) from None
    _write_outputs(out, cfg, result)
    _summary(chosen.name, result.metrics, out)
    if result.metrics.get("simulation_error"):
        _err.print(f"run ended early: {result.metrics['simulation_error']}", markup=False)
        raise typer.Exit(code=1)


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
    from nullspace_balance.config import load_config
    from nullspace_balance.controller.loop import check_design

    try:
        cfg = load_config(config, set_ or (), extra={"pendulum": {"locked": True}})
        check_design(cfg)
    except NullspaceBalanceError as exc:
        _refuse(str(exc))
        return
    if seed < 0:
        _refuse(f"--seed {seed}: must be a non-negative integer")
    if not cfg.pendulum.locked:
        _refuse("pendulum.locked: identification needs the rod locked (true), got false")
    if out.exists() and not out.is_dir():
        _refuse(f"--out {out}: exists and is not a directory")
    import dataclasses

    import tomli_w

    from nullspace_balance.identify import identify_robot
    from nullspace_balance.log import write_metrics
    from nullspace_balance.plots.identification import dynamics_figure, identification_figure
    from nullspace_balance.sim.plant import SimulatedRobot

    try:
        robot = SimulatedRobot(cfg, seed=seed)
        result = identify_robot(robot, cfg, truth=lambda: robot.truth().p_world_flange_m[:2])
        result = dataclasses.replace(result, plant=cfg.plant.model_dump())  # the simulated robot
    except NullspaceBalanceError as exc:
        _err.print(f"identify failed: {exc}", markup=False)
        raise typer.Exit(code=1) from None
    metrics = result.metrics()
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    write_metrics(out / "metrics.json", metrics)
    result.write_toml(out / "identified.toml")
    (out / "config.toml").write_text(tomli_w.dumps(cfg.to_dict()))
    identification_figure(result.cartesian).savefig(figures / "fig3.png", dpi=110)
    dynamics_figure(result.dynamics).savefig(figures / "dynamics.png", dpi=110)
    shown = {k: v for k, v in metrics.items() if k not in ("phase_gain_table", "dynamics")}
    shown.update(
        {
            f"dynamics.{k}": v
            for k, v in metrics["dynamics"].items()
            if not isinstance(v, list) or len(v) <= 7
        }
    )
    _summary("identify", shown, out)
    _console.print(f"identified config: {out / 'identified.toml'}  ({result.cartesian.verdict})")


@app.command()
def live(
    config: ConfigOption = None,
    set_: SetOption = None,
    seed: SeedOption = 0,
    duration: Annotated[
        float | None, typer.Option("--duration", help="simulated time [s]; default: until closed")
    ] = None,
    panel: Annotated[
        bool, typer.Option("--panel", help="also serve the browser control panel")
    ] = False,
    port: Annotated[int, typer.Option("--port", help="panel port on 127.0.0.1")] = 8765,
    viewer: Annotated[
        bool, typer.Option("--viewer/--no-viewer", help="open the MuJoCo desktop viewer")
    ] = True,
) -> None:
    """Balance in real time. In the MuJoCo viewer, Ctrl + right-drag on a link pushes the arm (it
    yields through its nullspace) and on the green sphere moves the tracked obstacle (the arm
    avoids it). With --panel a browser page jogs the elbow, pushes the arm and moves the sphere."""
    from nullspace_balance.config import load_config
    from nullspace_balance.controller.loop import check_design

    try:
        cfg = load_config(config, set_ or ())
        check_design(cfg)
    except NullspaceBalanceError as exc:
        _refuse(str(exc))
        return
    if duration is not None and not (math.isfinite(duration) and duration > 0.0):
        _refuse(f"--duration {duration}: must be a positive finite number of seconds")
    if not viewer and not panel:
        _refuse("--no-viewer needs --panel (otherwise nothing could interact with the arm)")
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
    from nullspace_balance.live.desktop import NullViewer, run_live
    from nullspace_balance.live.panel import ControlPanel

    def stopped(reason: str) -> None:
        _console.print(f"[bold red]supervisor stop:[/] {reason} (the arm is held)")

    try:
        with contextlib.ExitStack() as stack:
            server = None
            if panel:
                try:
                    server = stack.enter_context(ControlPanel(port=port))
                except OSError as exc:
                    _refuse(f"--port {port}: cannot serve the panel there ({exc})")
                assert server is not None
                _console.print(f"control panel: {server.url}")
            summary = run_live(
                cfg,
                seed=seed,
                duration_s=duration,
                viewer_factory=None if viewer else (lambda m, d: NullViewer()),
                on_stop=stopped,
                panel=server,
            )
    except NullspaceBalanceError as exc:
        _err.print(f"live failed: {exc}", markup=False)
        raise typer.Exit(code=1) from None
    except KeyboardInterrupt:
        _console.print("interrupted")
        raise typer.Exit(code=130) from None
    table = Table("live session", "value")
    for key, value in vars(summary).items():
        table.add_row(key, _format_value(value))
    _console.print(table)


def _write_outputs(out: Path, cfg: object, result: object) -> None:
    import tomli_w

    from nullspace_balance.config import Config
    from nullspace_balance.log import write_metrics
    from nullspace_balance.scenarios.base import ScenarioResult

    assert isinstance(cfg, Config) and isinstance(result, ScenarioResult)
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    write_metrics(out / "metrics.json", result.metrics)
    result.log.write_csv(out / "timeseries.csv")
    (out / "config.toml").write_text(tomli_w.dumps(cfg.to_dict()))
    for name, fig in result.figures.items():
        fig.savefig(figures / f"{name}.png", dpi=110)


def _format_value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        if all(not isinstance(v, dict) for v in value.values()):
            return ", ".join(f"{k}={_format_value(v)}" for k, v in value.items())
        return f"({len(value)} entries, see metrics.json)"
    return str(value)


def _summary(name: str, metrics: object, out: Path) -> None:
    assert isinstance(metrics, dict)
    table = Table("metric", "value", title=f"{name}")
    for key, value in metrics.items():
        table.add_row(key, _format_value(value))
    _console.print(table)
    _console.print(f"metrics: {out / 'metrics.json'}   figures: {out / 'figures'}/")


def main() -> None:
    """Entry point of the `nullspace-balance` script."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    app()


if __name__ == "__main__":
    main()
