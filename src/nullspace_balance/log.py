"""Time-series logs and metrics as data: a run's results are values, written by the runner only.

A log may stream to disk as it grows (`CsvLogStream`): rows are appended to a CSV file and flushed
at least every `flush_interval_s`, so an interrupted or killed run keeps what it logged.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from nullspace_balance.errors import LogFormatError

_FLOAT64 = np.dtype(np.float64)

CriticalSection = Callable[[], AbstractContextManager[object]]
"""A block that a signal must not cut in half (the runner defers SIGINT/SIGTERM to its end)."""


def _csv_header(layout: tuple[tuple[str, int], ...]) -> str:
    """One column per scalar signal, `name[i]` per component of a vector signal."""
    names: list[str] = []
    for name, width in layout:
        names.extend([name] if width == 1 else [f"{name}[{i}]" for i in range(width)])
    return ",".join(names)


def _csv_template(width: int) -> str:
    """The %-format of a CSV row of `width` values: "%.9g" each (= f"{v:.9g}")."""
    return ",".join(["%.9g"] * width)


def _csv_line(values: np.ndarray) -> str:
    return _csv_template(values.size) % tuple(values.tolist())


class CsvLogStream:
    """Appends a log's samples to `path` as CSV rows; flushed to the OS at least every
    `flush_interval_s` of wall time (and on `close`). The header is the first sample's signals."""

    def __init__(self, path: Path, flush_interval_s: float = 0.5) -> None:
        self.path = path
        self.flush_interval_s = flush_interval_s
        self.rows = 0
        self._fh: TextIO | None = path.open("w", newline="")
        self._layout: tuple[tuple[str, int], ...] | None = None
        self._pending: list[str] = []
        self._template = ""  # the row format of the layout (`_csv_template`)
        self._last_flush_s = time.monotonic()

    def append(self, sample: Mapping[str, np.ndarray]) -> None:
        """One row; every sample must carry the same signals with the same sizes as the first."""
        layout = tuple((name, int(value.size)) for name, value in sample.items())
        self.append_values(layout, np.concatenate([v.reshape(-1) for v in sample.values()]))

    def append_values(self, layout: tuple[tuple[str, int], ...], values: np.ndarray) -> None:
        """One row of flat `values` with the signals and sizes `layout` (as `append` checks)."""
        if self._layout is None:
            self._layout = layout
            self._template = _csv_template(sum(width for _, width in layout))
            self._pending.append(_csv_header(layout))
        elif layout is not self._layout and layout != self._layout:
            raise LogFormatError(
                f"{self.path.name}: a sample with signals {[n for n, _ in layout]} after "
                f"{[n for n, _ in self._layout]}"
            )
        self._pending.append(self._template % tuple(values.tolist()))
        self.rows += 1
        if time.monotonic() - self._last_flush_s >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Write the pending rows and hand them to the OS."""
        if self._fh is None:
            return
        if self._pending:
            chunk, self._pending = self._pending, []
            self._fh.write("\n".join(chunk) + "\n")
        self._fh.flush()
        self._last_flush_s = time.monotonic()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._fh is not None:
            self.flush()
            self._fh.close()
            self._fh = None


class _Column:
    """One signal's samples in a preallocated float64 buffer (rows x width), doubled when full."""

    __slots__ = ("buffer", "capacity", "flat", "rows", "shape", "width")

    def __init__(self, width: int, capacity: int = 1024) -> None:
        self.width = width
        self.shape = (width,)
        self.buffer = np.empty((capacity, width))
        self.flat = self.buffer[:, 0] if width == 1 else self.buffer  # a view
        self.rows = 0
        self.capacity = capacity

    def grow(self) -> None:
        self.capacity *= 2
        bigger = np.empty((self.capacity, self.width))
        bigger[: self.rows] = self.buffer[: self.rows]
        self.buffer = bigger
        self.flat = bigger[:, 0] if self.width == 1 else bigger

    def values(self, n: int) -> np.ndarray:
        """The first `n` samples, (n,) for a scalar signal else (n, width); a copy."""
        return self.flat[:n].copy()


class LogRow:
    """One preallocated row of a fixed set of signals, filled in place every sample and recorded
    by `TimeSeriesLog.append_row` (one copy into a preallocated table; no per-sample dict).

    `values` is the row (float64); `slot(name)` is where a signal sits in it: an int for a scalar
    signal, a slice for a vector; `view(name)` the vector's view into `values`."""

    __slots__ = ("capacity", "layout", "slots", "values", "width")

    def __init__(self, layout: Mapping[str, int], capacity: int = 1024) -> None:
        slots: dict[str, int | slice] = {}
        start = 0
        for name, width in layout.items():
            if width < 1:
                raise LogFormatError(f"log signal {name!r}: width {width}, expected >= 1")
            slots[name] = start if width == 1 else slice(start, start + width)
            start += width
        self.layout = dict(layout)
        self.slots = slots
        self.width = start
        self.values = np.zeros(start)
        self.capacity = max(1, capacity)

    def slot(self, name: str) -> int | slice:
        """Where signal `name` sits in `values`."""
        return self.slots[name]

    def offset(self, name: str) -> int:
        """Index in `values` of the signal's first component."""
        where = self.slots[name]
        return where if isinstance(where, int) else int(where.start)

    def view(self, name: str) -> np.ndarray:
        """The vector signal's view into `values` (write it in place)."""
        where = self.slots[name]
        if isinstance(where, int):
            raise LogFormatError(f"log signal {name!r} is a scalar: write values[slot(name)]")
        return self.values[where]

    def signals(self) -> dict[str, Any]:
        """The row as `TimeSeriesLog.append` keywords (floats and copies)."""
        v = self.values
        return {
            name: float(v[where]) if isinstance(where, int) else v[where].copy()
            for name, where in self.slots.items()
        }


class TimeSeriesLog:
    """Append-only table of named signals (scalars or fixed-size vectors) sampled per control step.

    Each signal is written into its own preallocated float64 column (grown by doubling: no
    allocation per sample but the rare growth). With a `stream`, every sample is also appended to
    its CSV file; `critical` guards each append against being cut in half by a signal (the memory
    copy and the file stay consistent)."""

    def __init__(
        self,
        stream: CsvLogStream | None = None,
        critical: CriticalSection = contextlib.nullcontext,
    ) -> None:
        self._columns: dict[str, _Column] = {}
        self._stream = stream
        self._critical = critical
        # the tables of `append_row`: one (rows x row width) column per LogRow, and the order in
        # which every signal first appeared (columns and rows' signals together)
        self._tables: dict[int, tuple[LogRow, _Column, tuple[tuple[str, int], ...]]] = {}
        self._order: dict[str, tuple[_Column, int | slice] | None] = {}

    def append_row(self, row: LogRow, extra: Mapping[str, Any] | None = None) -> None:
        """Record `row.values` (one sample of each of its signals) and, in the same sample, the
        `extra` signals as `append` does. With a stream the sample goes through `append`."""
        entry = self._tables.get(id(row))
        if entry is None:
            entry = self._register(row)
        table = entry[1]
        stream = self._stream
        if stream is None and self._critical is contextlib.nullcontext:  # nothing to guard
            rows = table.rows
            if rows == table.capacity:
                table.grow()
            table.buffer[rows] = row.values
            table.rows = rows + 1
            if extra:
                self.append(**extra)
            return
        if stream is not None:  # the CSV row: the row's values, then the extra signals
            layout = entry[2]
            values = row.values
            sample: dict[str, np.ndarray] = {}
            if extra:
                sample = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in extra.items()}
                layout = layout + tuple((name, int(v.size)) for name, v in sample.items())
                values = np.concatenate([values, *[v.reshape(-1) for v in sample.values()]])
            with self._critical():
                stream.append_values(layout, values)  # refuses a sample of other signals first
                if table.rows == table.capacity:
                    table.grow()
                table.buffer[table.rows] = row.values
                table.rows += 1
                for name, value in sample.items():
                    self._write(name, value)
            return
        with self._critical():
            if table.rows == table.capacity:
                table.grow()
            table.buffer[table.rows] = row.values
            table.rows += 1
        if extra:
            self.append(**extra)

    def _register(self, row: LogRow) -> tuple[LogRow, _Column, tuple[tuple[str, int], ...]]:
        clash = [n for n in row.slots if n in self._order]
        if clash:
            raise LogFormatError(f"log signals {clash} are already logged elsewhere in this log")
        table = _Column(row.width, row.capacity)
        entry = self._tables[id(row)] = (row, table, tuple(row.layout.items()))
        for name, where in row.slots.items():
            self._order[name] = (table, where)
        return entry

    def append(self, **signals: Any) -> None:
        """Record one sample of each named signal (a float, or a flat array of fixed size)."""
        if self._stream is not None:
            sample = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in signals.items()}
            with self._critical():
                self._stream.append(sample)  # refuses a sample of other signals first
                for name, value in sample.items():
                    self._write(name, value)
            return
        float64 = _FLOAT64
        with self._critical():
            columns = self._columns
            for name, value in signals.items():
                # the usual sample: a float or a float64 vector of the column's size, room left
                column = columns.get(name)
                if column is not None and column.rows < column.capacity:
                    kind = type(value)
                    if column.width == 1:
                        if kind is float or kind is np.float64 or kind is int:
                            column.flat[column.rows] = value
                            column.rows += 1
                            continue
                    elif (
                        kind is np.ndarray
                        and value.dtype == float64
                        and value.shape == column.shape
                    ):
                        column.flat[column.rows] = value
                        column.rows += 1
                        continue
                self._write(name, value)

    def _write(self, name: str, value: Any) -> None:
        column = self._columns.get(name)
        scalar = isinstance(value, float | int) and not isinstance(value, bool)
        if not scalar:
            if type(value) is not np.ndarray or value.dtype != np.float64:
                value = np.asarray(value, dtype=float)
            if value.ndim > 1:
                raise LogFormatError(
                    f"log signal {name!r}: a scalar or a flat vector, got shape {value.shape}"
                )
            if value.size == 1:
                value = float(value.reshape(()))
                scalar = True
        width = 1 if scalar else int(value.size)
        if column is None:
            if name in self._order:
                raise LogFormatError(f"log signal {name!r} is already logged by a LogRow")
            column = self._columns[name] = _Column(width)
            self._order[name] = None
        elif column.width != width:
            raise LogFormatError(
                f"log signal {name!r}: {width} values after {column.width} in earlier samples"
            )
        if column.rows == column.capacity:
            column.grow()
        column.flat[column.rows] = value
        column.rows += 1

    def __len__(self) -> int:
        columns = [c.rows for c in self._columns.values()]
        columns.extend(entry[1].rows for entry in self._tables.values())
        return min(columns, default=0)

    def arrays(self) -> dict[str, np.ndarray]:
        """Each signal as an array of shape (samples,) or (samples, k), in the order the signals
        first appeared."""
        n = len(self)
        out: dict[str, np.ndarray] = {}
        for name, where in self._order.items():
            if where is None:
                out[name] = self._columns[name].values(n)
            else:
                table, part = where
                out[name] = table.buffer[:n, part].copy()
        return out


@dataclass(frozen=True, eq=False)
class TimeSeries:
    """A finished log: named arrays sharing their first axis."""

    signals: Mapping[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def __len__(self) -> int:
        return min((len(v) for v in self.signals.values()), default=0)

    def write_csv(self, path: Path) -> None:
        """The same format as `CsvLogStream`: one column per scalar, `name[i]` per component."""
        layout = tuple((n, 1 if a.ndim == 1 else int(a.shape[1])) for n, a in self.signals.items())
        columns = [a.reshape(len(a), -1) for a in self.signals.values()]
        n = len(self)
        table = np.hstack([c[:n] for c in columns]) if columns else np.empty((0, 0))
        with path.open("w", newline="") as fh:
            fh.write(_csv_header(layout) + "\n")
            fh.writelines(_csv_line(row) + "\n" for row in table)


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
