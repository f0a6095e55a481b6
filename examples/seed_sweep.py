"""Run a scenario over many seeds and print the spread of its metrics (median, worst).

python examples/seed_sweep.py stabilize 20 [--set section.key=value ...]
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np

from nullspace_balance.config import load_config
from nullspace_balance.scenarios.base import RunRequest
from nullspace_balance.scenarios.catalogue import get_scenario


def main(argv: list[str]) -> None:
    name, n = argv[0], int(argv[1])
    overrides = [a for a in argv[2:] if a != "--set"]
    scenario = get_scenario(name)
    config = load_config(overrides=overrides, extra=scenario.config_defaults)
    rows = []
    for seed in range(n):
        m = scenario.run(RunRequest(config, seed, scenario.default_duration_s)).metrics
        rows.append(m)
    keys = [k for k, v in rows[0].items() if isinstance(v, int | float) and not isinstance(v, bool)]
    print(f"{name}: {n} seeds, fell in {sum(bool(r['fell']) for r in rows)}")
    print(f"{'metric':40s} {'median':>12s} {'min':>12s} {'max':>12s}")
    for k in keys:
        v = np.array([float(r[k]) for r in rows])
        print(f"{k:40s} {np.median(v):12.4g} {v.min():12.4g} {v.max():12.4g}")


if __name__ == "__main__":
    main(sys.argv[1:])
