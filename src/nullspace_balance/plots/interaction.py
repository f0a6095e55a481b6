"""The paper's fig. 7 (nullspace motion by command), fig. 8 (by touch), fig. 9 (avoidance)."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from nullspace_balance.log import TimeSeries


def _tilt_axis(ax: Axes, log: TimeSeries) -> None:
    t = log["t_s"]
    for i, name in enumerate(("alpha", "beta")):
        ax.plot(t, log["tilt_true_deg"][:, i], lw=1.0, label=name)
    ax.set_ylabel("tilt [deg]")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(True, alpha=0.3)


def _joint_motion_axis(ax: Axes, log: TimeSeries) -> None:
    t = log["t_s"]
    q = np.degrees(log["q_rad"] - log["q_rad"][0])
    for j in range(q.shape[1]):
        ax.plot(t, q[:, j], lw=1.0, label=f"q{j + 1}")
    ax.set_ylabel("joint motion [deg]")
    ax.legend(ncols=7, fontsize=7)
    ax.grid(True, alpha=0.3)


def command_figure(log: TimeSeries) -> Figure:
    """Fig. 7: joint angles, elbow position and tilt over time while the teach device commands."""
    fig = Figure(figsize=(9, 8), constrained_layout=True)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    t = log["t_s"]
    _joint_motion_axis(ax1, log)
    ax1.set_title("Nullspace motion by command (teach device on the elbow)")
    elbow = 1e3 * (log["p_world_elbow_m"] - log["p_world_elbow_m"][0])
    flange = 1e3 * (log["p_world_flange_m"] - log["p_world_flange_m"][0])
    for i, axis in enumerate("xyz"):
        ax2.plot(t, elbow[:, i], lw=1.2, label=f"elbow {axis}")
    ax2.plot(
        t,
        np.linalg.norm(flange[:, :2] - 1e3 * (log["r0_xy_m"] - log["r0_xy_m"][0]), axis=1),
        "k",
        lw=0.8,
        label="TCP |xy - r0|",
    )
    ax2.set_ylabel("displacement [mm]")
    ax2.legend(ncols=4, fontsize=7)
    ax2.grid(True, alpha=0.3)
    _tilt_axis(ax3, log)
    ax3.set_xlabel("time [s]")
    return fig


def touch_figure(log: TimeSeries, push_start_s: float, push_end_s: float) -> Figure:
    """Fig. 8: estimated vs true external torques, joint motion, tilt during a push."""
    fig = Figure(figsize=(9, 8), constrained_layout=True)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    t = log["t_s"]
    truth = -log["tau_ext_true_nm"]  # paper sign: tau_sens - tau_nom = -J^T F
    est = log["tau_ext_momentum_nm"]
    for j in range(truth.shape[1]):
        (line,) = ax1.plot(t, est[:, j], lw=1.0, label=f"tau{j + 1}")
        ax1.plot(t, truth[:, j], ls="--", lw=0.8, color=line.get_color())
    ax1.set_ylabel("tau_ext [Nm]")
    ax1.set_title("Nullspace motion by touch (solid: momentum observer, dashed: -J^T F truth)")
    ax1.legend(ncols=7, fontsize=7)
    ax1.grid(True, alpha=0.3)
    for ax in (ax1, ax2, ax3):
        ax.axvspan(push_start_s, push_end_s, color="orange", alpha=0.12)
    _joint_motion_axis(ax2, log)
    _tilt_axis(ax3, log)
    ax3.set_xlabel("time [s]")
    return fig


def avoidance_figure(log: TimeSeries, baseline: TimeSeries, influence_m: float) -> Figure:
    """Fig. 9: distance between arm and obstacle over time, with and without the subtask."""
    fig = Figure(figsize=(9, 6), constrained_layout=True)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(log["t_s"], 1e3 * log["obstacle_distance_m"], lw=1.4, label="with avoidance subtask")
    ax1.plot(
        baseline["t_s"],
        1e3 * baseline["obstacle_distance_m"],
        lw=1.0,
        ls="--",
        label="without (obstacle passes into the arm)",
    )
    ax1.axhline(1e3 * influence_m, color="k", lw=0.6, ls=":", label="influence distance d0")
    ax1.axhline(0.0, color="r", lw=0.6)
    ax1.set_ylabel("min distance arm-obstacle [mm]")
    ax1.set_ylim(bottom=min(-150.0, 1e3 * float(np.min(baseline["obstacle_distance_m"])) - 20))
    ax1.set_ylim(top=min(600.0, 1e3 * float(np.max(log["obstacle_distance_m"])) + 20))
    ax1.legend(fontsize=8)
    ax1.grid(True, alpha=0.3)
    ax1.set_title("Collision avoidance with nullspace motion")
    _tilt_axis(ax2, log)
    ax2.set_xlabel("time [s]")
    return fig
