"""Time-series logs and metrics as data: a run's results are values, written by the runner only."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


class TimeSeriesLog:
    """Append-only table of named signals (scalars or fixed-size vectors) sampled per control step."""

    def __init__(self) -> None:
        self._columns: dict[str, list[np.ndarray]] = {}

    def append(self, **signals: Any) -> None:
        """Record one sample of each named signal."""
        for name, value in signals.items():
            self._columns.setdefault(name, []).append(np.atleast_1d(np.asarray(value, dtype=float)))

    def __len__(self) -> int:
        return max((len(v) for v in self._columns.values()), default=0)

    def arrays(self) -> dict[str, np.ndarray]:
        """Each signal as an array of shape (samples,) or (samples, k)."""
        out = {}
        for name, rows in self._columns.items():
            arr = np.vstack(rows)
            out[name] = arr[:, 0] if arr.shape[1] == 1 else arr
        return out


@dataclass(frozen=True, eq=False)
class TimeSeries:
    """A finished log: named arrays sharing their first axis."""

    signals: Mapping[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def write_csv(self, path: Path) -> None:
        """One column per scalar signal, `name[i]` per component of a vector signal."""
        headers: list[str] = []
        columns: list[np.ndarray] = []
        for name, arr in self.signals.items():
            if arr.ndim == 1:
                headers.append(name)
                columns.append(arr)
            else:
                for i in range(arr.shape[1]):
                    headers.append(f"{name}[{i}]")
                    columns.append(arr[:, i])
        n = min((len(c) for c in columns), default=0)
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(headers)
            for k in range(n):
                writer.writerow([f"{c[k]:.9g}" for c in columns])


def clean_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """Plain JSON types; a non-finite float becomes None (JSON has no NaN)."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        if isinstance(value, Mapping):
            out[key] = clean_metrics(value)
        elif isinstance(value, bool | np.bool_):
            out[key] = bool(value)
        elif isinstance(value, int | np.integer):
            out[key] = int(value)
        elif isinstance(value, float | np.floating):
            out[key] = float(value) if math.isfinite(float(value)) else None
        else:
            out[key] = value
    return out


def write_metrics(path: Path, metrics: Mapping[str, Any]) -> None:
    """metrics.json, sorted keys, units in the names."""
    path.write_text(json.dumps(clean_metrics(metrics), indent=2, sort_keys=True) + "\n")
