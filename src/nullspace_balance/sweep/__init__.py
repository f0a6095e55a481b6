"""Parameter sweeps of closed-loop runs on the run executor (issue 12): `spec` (axes, tasks,
seeds), `table` (the streamed Parquet results), `run` (resumable execution and the figures)."""
