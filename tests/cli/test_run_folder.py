"""The run folder's parts: the streamed log is the same table as the finished one, flushed while
the run goes; a signal never cuts a deferred block; wall-clock figures are kept apart."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from nullspace_balance.errors import LogFormatError, RunInterrupted
from nullspace_balance.log import CsvLogStream, LogRow, TimeSeries, TimeSeriesLog
from nullspace_balance.runs import SignalGuard, split_timing


def _fill(log: TimeSeriesLog, n: int, rng: np.random.Generator) -> None:
    for k in range(n):
        log.append(
            t_s=0.006 * (k + 1),
            q_rad=rng.normal(size=7),
            tilt_deg=rng.normal(size=2) * 1e-7,
            flag=float(k % 2),
            odd=np.array([np.nan, np.inf, -0.0]) if k == 3 else rng.normal(size=3),
        )


def test_the_streamed_csv_is_byte_for_byte_the_finished_log(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    stream = CsvLogStream(tmp_path / "streamed.csv", flush_interval_s=3600.0)
    log = TimeSeriesLog(stream)
    _fill(log, 57, rng)
    stream.close()
    TimeSeries(log.arrays()).write_csv(tmp_path / "finished.csv")
    streamed = (tmp_path / "streamed.csv").read_bytes()
    assert streamed == (tmp_path / "finished.csv").read_bytes()
    header = streamed.split(b"\n", 1)[0].decode().split(",")
    assert header[:3] == ["t_s", "q_rad[0]", "q_rad[1]"] and "flag" in header
    assert stream.rows == 57 == streamed.count(b"\n") - 1


def test_rows_reach_the_file_by_the_flush_interval(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    path = tmp_path / "s.csv"
    eager = TimeSeriesLog(CsvLogStream(path, flush_interval_s=0.0))
    _fill(eager, 5, rng)
    assert len(path.read_text().splitlines()) == 6  # header + 5 rows, without a close
    lazy_path = tmp_path / "lazy.csv"
    lazy_stream = CsvLogStream(lazy_path, flush_interval_s=3600.0)
    _fill(TimeSeriesLog(lazy_stream), 5, rng)
    assert lazy_path.read_text() == ""  # buffered until the interval passes ...
    lazy_stream.flush()
    assert len(lazy_path.read_text().splitlines()) == 6  # ... or a flush


def test_a_sample_with_other_signals_is_refused(tmp_path: Path) -> None:
    log = TimeSeriesLog(CsvLogStream(tmp_path / "s.csv"))
    log.append(a=1.0, b=[1.0, 2.0])
    with pytest.raises(LogFormatError, match="signals"):
        log.append(a=1.0, b=[1.0, 2.0, 3.0])


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_waits_for_the_end_of_a_deferred_block(sig: signal.Signals, code: int) -> None:
    done: list[str] = []
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN when the suite runs as a background job
    with SignalGuard() as guard:
        with pytest.raises(RunInterrupted) as caught:
            with guard.deferred():
                os.kill(os.getpid(), sig)
                for _ in range(1000):  # the handler has run by now; the block goes on
                    pass
                done.append("block finished")
            done.append("not reached")
        assert caught.value.exit_code == code and caught.value.signal_name == sig.name
        os.kill(os.getpid(), sig)  # a later signal is only recorded (outputs being written)
    assert done == ["block finished"]
    assert signal.getsignal(signal.SIGINT) is before  # restored


def test_outside_a_deferred_block_the_signal_raises_at_once() -> None:
    with SignalGuard(), pytest.raises(RunInterrupted):
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10**6):
            pass
        pytest.fail("not interrupted")


def test_wall_clock_figures_are_split_off_with_their_nesting() -> None:
    metrics = {
        "settling_time_s": 0.9,
        "real_time_factor": 3.1,
        "control_step_us_median": 120.0,
        "case_a": {"wall_time_s": 1.0, "fell": False},
        "case_b": {"fell": True},
    }
    kept, timing = split_timing(metrics)
    assert kept == {"settling_time_s": 0.9, "case_a": {"fell": False}, "case_b": {"fell": True}}
    assert timing == {
        "real_time_factor": 3.1,
        "control_step_us_median": 120.0,
        "case_a": {"wall_time_s": 1.0},
    }


def test_the_preallocated_columns_keep_every_sample_past_their_growth() -> None:
    """3000 samples (the columns start at 1024 rows and double): each signal's array is the
    stack of what was appended, scalars as (n,), vectors as (n, k), ints and numpy floats as
    floats; a sample's vector of another size is refused."""
    rng = np.random.default_rng(3)
    log = TimeSeriesLog()
    q, t, mode = rng.normal(size=(3000, 7)), rng.normal(size=3000), rng.integers(0, 3, 3000)
    for k in range(3000):
        log.append(t_s=np.float64(t[k]), q_rad=q[k], mode=int(mode[k]), one=[t[k]])
        q[k, 0] = 99.0  # the log kept a copy, not the caller's array
    arrays = log.arrays()
    assert len(log) == 3000
    assert np.array_equal(arrays["t_s"], t) and np.array_equal(arrays["one"], t)
    assert arrays["q_rad"].shape == (3000, 7) and not np.any(arrays["q_rad"][:, 0] == 99.0)
    assert arrays["mode"].dtype == np.float64 and np.array_equal(arrays["mode"], mode)
    with pytest.raises(LogFormatError, match="q_rad"):
        log.append(t_s=0.0, q_rad=np.zeros(6), mode=0, one=0.0)


def _fill_rows(log: TimeSeriesLog, n: int, rng: np.random.Generator) -> None:
    """`_fill`'s samples, the first four signals through a preallocated `LogRow` (capacity 8:
    it grows), `odd` as an extra signal of the same sample."""
    row = LogRow({"t_s": 1, "q_rad": 7, "tilt_deg": 2, "flag": 1}, capacity=8)
    values, q, tilt = row.values, row.view("q_rad"), row.view("tilt_deg")
    for k in range(n):
        values[row.slot("t_s")] = 0.006 * (k + 1)
        q[:] = rng.normal(size=7)
        tilt[:] = rng.normal(size=2) * 1e-7
        values[row.slot("flag")] = float(k % 2)
        odd = np.array([np.nan, np.inf, -0.0]) if k == 3 else rng.normal(size=3)
        log.append_row(row, {"odd": odd})


def test_a_log_row_records_what_append_records(tmp_path: Path) -> None:
    """The same samples through `append` and through `LogRow` + `append_row`: the same arrays
    in the same order (bit for bit, NaN and -0.0 included), in memory and streamed."""
    plain, rows = TimeSeriesLog(), TimeSeriesLog()
    _fill(plain, 57, np.random.default_rng(4))
    _fill_rows(rows, 57, np.random.default_rng(4))
    a, b = plain.arrays(), rows.arrays()
    assert list(a) == list(b) and len(rows) == 57
    for name in a:
        assert a[name].shape == b[name].shape
        assert np.array_equal(a[name].view(np.uint64), b[name].view(np.uint64)), name
    stream = CsvLogStream(tmp_path / "rows.csv", flush_interval_s=3600.0)
    _fill_rows(TimeSeriesLog(stream), 57, np.random.default_rng(4))
    stream.close()
    TimeSeries(a).write_csv(tmp_path / "plain.csv")
    assert (tmp_path / "rows.csv").read_bytes() == (tmp_path / "plain.csv").read_bytes()
    with pytest.raises(LogFormatError, match="q_rad"):
        rows.append(q_rad=np.zeros(7))  # a row's signal cannot also be appended
