"""What a sweep is: parameter axes x seeds, every combination validated before anything runs.

`parse_param("pendulum.mass_kg=0.05:0.5:10")` is an axis of 10 evenly spaced values (both ends
included, rounded to 12 significant digits), `parse_param("sensors.tilt_noise_deg=0,0.1,0.3")` a list (each item read as a TOML
value). `build_sweep` validates every combination as a full configuration (`load_config`, the
controller's design check and the scenario's own check) and returns the tasks: one per
combination x seed, whose run seed is a hash of the sweep seed, the scenario, the duration, the
base overrides, the combination and the seed index (issue 12 item 3), so any backend and any rerun
run the same task with the same noise.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nullspace_balance.config import default_config_dict, load_config
from nullspace_balance.controller.loop import check_design
from nullspace_balance.errors import ConfigError, NullspaceBalanceError
from nullspace_balance.executor import Task
from nullspace_balance.scenarios.catalogue import get_scenario

MAX_TASKS = 1_000_000  # a guard against a typo like N=1e6 on two axes


@dataclass(frozen=True)
class Axis:
    """One swept parameter: its full key (`section.key`) and its values, in order."""

    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class SweepSpec:
    """Everything that decides what a sweep's tasks compute (not how or where they run)."""

    scenario: str
    axes: tuple[Axis, ...]
    seeds: int
    sweep_seed: int
    duration_s: float
    overrides: tuple[str, ...] = ()  # --set items applied to every task, before the axes
    config_file: str | None = None

    def identity(self) -> dict[str, Any]:
        """A JSON-able description; a resumed sweep must match it."""
        return {
            "scenario": self.scenario,
            "axes": {a.key: list(a.values) for a in self.axes},
            "seeds": self.seeds,
            "sweep_seed": self.sweep_seed,
            "duration_s": self.duration_s,
            "overrides": list(self.overrides),
            "config_file": self.config_file,
        }


def _toml_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return raw.strip()


def _number(text: str, what: str, item: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"--param {item}: {what} '{text}' is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"--param {item}: {what} '{text}' must be finite")
    return value


def parse_param(item: str) -> Axis:
    """One `--param KEY=START:STOP:N` (N >= 1 evenly spaced values, START <= STOP) or
    `KEY=v1,v2,...`; the key must exist in the configuration."""
    if "=" not in item:
        raise ConfigError(f"--param '{item}': expected KEY=START:STOP:N or KEY=v1,v2,...")
    key, raw = (part.strip() for part in item.split("=", 1))
    if key.count(".") != 1:
        raise ConfigError(f"--param {item}: the key must be section.key, e.g. pendulum.mass_kg")
    section, name = key.split(".")
    defaults = default_config_dict()
    if section not in defaults:
        raise ConfigError(
            f"--param {item}: unknown section '{section}'; accepted: {', '.join(sorted(defaults))}"
        )
    if name not in defaults[section]:
        raise ConfigError(
            f"--param {item}: unknown key '{key}'; accepted: "
            f"{', '.join(f'{section}.{k}' for k in sorted(defaults[section]))}"
        )
    if not raw:
        raise ConfigError(f"--param {item}: no values; give START:STOP:N or v1,v2,...")
    parts = raw.split(":")
    if len(parts) == 3:
        start = _number(parts[0], "START", item)
        stop = _number(parts[1], "STOP", item)
        try:
            n = int(parts[2])
        except ValueError:
            raise ConfigError(f"--param {item}: N '{parts[2]}' must be an integer >= 1") from None
        if n < 1:
            raise ConfigError(f"--param {item}: N = {n}; accepted: an integer >= 1")
        if stop < start:
            raise ConfigError(f"--param {item}: reversed range {start:g} > {stop:g}; START <= STOP")
        if stop == start and n > 1:
            raise ConfigError(f"--param {item}: empty range {start:g}:{stop:g} with N = {n} values")
        # 12 significant digits: 0.15, not 0.15000000000000002 (the keys' columns stay readable)
        values: tuple[Any, ...] = tuple(float(f"{v:.12g}") for v in np.linspace(start, stop, n))
    elif len(parts) == 1 or (len(parts) == 2 and "," in raw):
        items = [p for p in raw.split(",")]
        if any(not p.strip() for p in items):
            raise ConfigError(f"--param {item}: an empty item in the list '{raw}'")
        values = tuple(_toml_value(p) for p in items)
        if isinstance(defaults[section][name], float):  # 4 and 4.0 are one value of a float key
            values = tuple(
                float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in values
            )
        if len(set(map(repr, values))) != len(values):
            raise ConfigError(f"--param {item}: a value is listed twice")
    else:
        raise ConfigError(f"--param {item}: expected START:STOP:N (3 fields) or v1,v2,...")
    return Axis(key, values)


def _override(key: str, value: Any) -> str:
    """`key=value` as a TOML value that parses back to exactly `value`."""
    if isinstance(value, bool):
        return f"{key}={'true' if value else 'false'}"
    if isinstance(value, float):
        return f"{key}={value!r}"
    if isinstance(value, str):
        return f"{key}={json.dumps(value)}"
    return f"{key}={json.dumps(value)}"


def task_seed(spec: SweepSpec, combination: Sequence[tuple[str, Any]], seed_index: int) -> int:
    """The run seed of one task: the first 4 bytes of a SHA-256 of what the task computes."""
    text = json.dumps(
        [
            spec.sweep_seed,
            spec.scenario,
            spec.duration_s,
            list(spec.overrides),
            [[k, repr(v)] for k, v in combination],
            seed_index,
        ],
    )
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "big") & 0x7FFFFFFF


def task_id(spec: SweepSpec, combination: Sequence[tuple[str, Any]], seed_index: int) -> str:
    """A task's identity in the results table (what resuming compares)."""
    text = json.dumps(
        [
            spec.config_file,
            spec.sweep_seed,
            spec.scenario,
            spec.duration_s,
            list(spec.overrides),
            [[k, repr(v)] for k, v in combination],
            seed_index,
        ],
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def build_sweep(spec: SweepSpec) -> list[Task]:
    """The sweep's tasks (combination-major, seeds inner); a ConfigError for the first
    combination that does not validate, naming it."""
    scenario = get_scenario(spec.scenario)
    if spec.seeds < 1:
        raise ConfigError(f"--seeds {spec.seeds}: must be an integer >= 1")
    if spec.sweep_seed < 0:
        raise ConfigError(f"--seed {spec.sweep_seed}: must be a non-negative integer")
    if not spec.axes:
        raise ConfigError("--param: give at least one, e.g. --param pendulum.mass_kg=0.05:0.5:10")
    keys = [a.key for a in spec.axes]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--param: a key is swept twice ({', '.join(keys)})")
    for item in spec.overrides:
        if item.split("=", 1)[0].strip() in keys:
            raise ConfigError(f"--set {item}: that key is also swept by --param")
    if not (math.isfinite(spec.duration_s) and 0.0 < spec.duration_s <= 3600.0):
        raise ConfigError(f"--duration {spec.duration_s}: must be a number of seconds in (0, 3600]")
    if spec.duration_s < scenario.min_duration_s:
        raise ConfigError(
            f"--duration {spec.duration_s:g}: {scenario.name} needs at least "
            f"{scenario.min_duration_s:g} s"
        )
    n_tasks = math.prod(len(a.values) for a in spec.axes) * spec.seeds
    if n_tasks > MAX_TASKS:
        raise ConfigError(f"--param/--seeds: {n_tasks} tasks; at most {MAX_TASKS} are accepted")
    config_file = None if spec.config_file is None else Path(spec.config_file)
    tasks: list[Task] = []
    for values in itertools.product(*(a.values for a in spec.axes)):
        combination = tuple(zip(keys, values, strict=True))
        overrides = (*spec.overrides, *(_override(k, v) for k, v in combination))
        try:
            config = load_config(config_file, overrides, extra=scenario.config_defaults)
            check_design(config)
            scenario.check(config)
        except ConfigError as exc:
            shown = ", ".join(f"{k}={v!r}" for k, v in combination)
            raise ConfigError(f"--param combination {shown}: {exc}") from None
        except NullspaceBalanceError as exc:  # e.g. a DesignError: it cannot be controlled
            shown = ", ".join(f"{k}={v!r}" for k, v in combination)
            raise ConfigError(f"--param combination {shown}: {exc}") from None
        config_dict = config.to_dict()
        for seed_index in range(spec.seeds):
            tid = task_id(spec, combination, seed_index)
            tasks.append(
                Task(
                    scenario=spec.scenario,
                    overrides=overrides,
                    seed=task_seed(spec, combination, seed_index),
                    duration_s=spec.duration_s,
                    params=(
                        ("task_id", tid),
                        ("seed_index", seed_index),
                        ("combination", combination),
                        ("config", config_dict),
                    ),
                    name=f"{tid} " + " ".join(f"{k}={v!r}" for k, v in combination),
                )
            )
    return tasks
