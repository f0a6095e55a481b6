"""Figure of the `hold` scenario: flange drift and the joint step responses."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from nullspace_balance.log import TimeSeries


def hold_figure(
    log: TimeSeries, step_t_s: np.ndarray, step_response: np.ndarray, bandwidth_rad_s: float
) -> Figure:
    """Left: flange drift [mm] over time; right: normalised joint step responses."""
    fig = Figure(figsize=(10, 4), constrained_layout=True)
    ax1, ax2 = fig.subplots(1, 2)
    ax1.plot(log["t_s"], log["flange_drift_mm"])
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("flange drift [mm]")
    ax1.set_title("hold home (rod locked)")
    ax1.grid(True, alpha=0.3)
    for j in range(step_response.shape[1]):
        ax2.plot(1e3 * step_t_s, step_response[:, j], label=f"joint {j + 1}")
    ax2.axhline(1.0, color="k", lw=0.5)
    ax2.set_xlabel("time [ms]")
    ax2.set_ylabel("normalised joint response [-]")
    ax2.set_title(f"joint step response, bandwidth {bandwidth_rad_s / (2 * np.pi):.1f} Hz")
    ax2.legend(fontsize=7)
    ax2.grid(True, alpha=0.3)
    return fig
