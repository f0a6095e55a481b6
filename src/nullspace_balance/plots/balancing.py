"""The paper's fig. 5 (inclination angles over time) and fig. 6 (TCP trajectory, horizontal)."""

from __future__ import annotations

from matplotlib.figure import Figure

from nullspace_balance.log import TimeSeries


def tilt_figure(log: TimeSeries, title: str) -> Figure:
    """Fig. 5: alpha and beta [deg] over time, true and as measured by the noisy sensor."""
    fig = Figure(figsize=(9, 4.5), constrained_layout=True)
    ax = fig.subplots()
    t = log["t_s"]
    for i, name in enumerate(("alpha", "beta")):
        ax.plot(t, log["tilt_measured_deg"][:, i], lw=0.5, alpha=0.4, label=f"{name} measured")
        ax.plot(t, log["tilt_true_deg"][:, i], lw=1.4, label=f"{name} true")
    ax.axhline(0.5, color="k", lw=0.5, ls=":")
    ax.axhline(-0.5, color="k", lw=0.5, ls=":")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("inclination [deg]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(ncols=2, fontsize=8)
    return fig


def tcp_trajectory_figure(log: TimeSeries, title: str) -> Figure:
    """Fig. 6: flange position minus the initial equilibrium r0, projected on the horizontal plane."""
    fig = Figure(figsize=(5.5, 5.5), constrained_layout=True)
    ax = fig.subplots()
    origin = log["r0_xy_m"][0]
    xy = 1e3 * (log["p_world_flange_m"][:, :2] - origin)
    r0 = 1e3 * (log["r0_xy_m"] - origin)
    ax.plot(xy[:, 0], xy[:, 1], lw=0.8, label="TCP")
    ax.plot(r0[:, 0], r0[:, 1], "k+", ms=12, label="equilibrium r0")
    ax.plot(xy[0, 0], xy[0, 1], "go", label="start")
    ax.set_xlabel("x - r0,x [mm]")
    ax.set_ylabel("y - r0,y [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)

    return fig
