"""Figures of a parameter sweep (issue 12 item 5): the region of attraction over two parameters
(success rate and settling time as heatmaps) and both over one parameter (lines)."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib
import numpy as np
from matplotlib.figure import Figure


def _ticks(values: Sequence[object]) -> list[str]:
    return [f"{v:.3g}" if isinstance(v, float) else str(v) for v in values]


def region_of_attraction_figure(
    x_values: Sequence[object],
    y_values: Sequence[object],
    success_rate: np.ndarray,
    settling_time_s: np.ndarray,
    x_label: str,
    y_label: str,
    title: str,
) -> Figure:
    """Two heatmaps over (x, y): the fraction of runs that balanced to the end, and the median
    settling time of those that settled (blank: none did). Arrays are (len(y), len(x))."""
    fig = Figure(figsize=(11.0, 4.6), constrained_layout=True)
    axes = fig.subplots(1, 2)
    panels = (
        (success_rate, "success rate (balanced to the end)", "RdYlGn", (0.0, 1.0), "{:.2f}"),
        (
            settling_time_s,
            "settling time (median of the settled runs) [s]",
            "viridis",
            None,
            "{:.2f}",
        ),
    )
    annotate = len(x_values) * len(y_values) <= 144
    for ax, (grid, label, cmap, limits, fmt) in zip(axes, panels, strict=True):
        data = np.ma.masked_invalid(np.asarray(grid, dtype=float))
        vmin, vmax = limits if limits else (None, None)
        colours = matplotlib.colormaps[cmap].with_extremes(bad="0.85")  # grey: no data
        image = ax.imshow(data, origin="lower", aspect="auto", cmap=colours, vmin=vmin, vmax=vmax)
        ax.set_xticks(range(len(x_values)), _ticks(x_values), rotation=45, fontsize=7)
        ax.set_yticks(range(len(y_values)), _ticks(y_values), fontsize=7)
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.set_title(label, fontsize=9)
        fig.colorbar(image, ax=ax, shrink=0.9)
        if annotate:
            for (i, j), value in np.ndenumerate(np.asarray(grid, dtype=float)):
                if np.isfinite(value):
                    ax.text(j, i, fmt.format(value), ha="center", va="center", fontsize=5.5)
    fig.suptitle(title, fontsize=10)
    return fig


def sweep_line_figure(
    values: Sequence[object],
    success_rate: np.ndarray,
    settling_time_s: np.ndarray,
    label: str,
    title: str,
) -> Figure:
    """Success rate and median settling time over one swept parameter."""
    fig = Figure(figsize=(7.0, 4.2), constrained_layout=True)
    ax = fig.subplots()
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    x = np.asarray(values, dtype=float) if numeric else np.arange(len(values))
    ax.plot(x, success_rate, "o-", color="tab:green", label="success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("success rate (balanced to the end)", color="tab:green")
    ax.set_xlabel(label)
    if not numeric:
        ax.set_xticks(x, _ticks(values))
    ax.grid(True, alpha=0.3)
    twin = ax.twinx()
    twin.plot(x, settling_time_s, "s--", color="tab:blue", label="settling time")
    twin.set_ylabel("settling time, median of the settled runs [s]", color="tab:blue")
    ax.set_title(title, fontsize=10)
    return fig
