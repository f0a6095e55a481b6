"""Fig. 3 (identified robot dynamics and its compensation, eq. 5-7), and the torque-model validation of
the dynamics identification."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from nullspace_balance.errors import DesignError
from nullspace_balance.identify.fit import second_order_squared_response
from nullspace_balance.pendulum.compensation import CompensatorSettings, frequency_responses

if TYPE_CHECKING:
    from nullspace_balance.identify.dynamics import DynamicsIdentification
    from nullspace_balance.identify.experiment import CartesianIdentification


def identification_figure(result: CartesianIdentification) -> Figure:
    """Fig. 3: measured gain and phase vs frequency per amplitude, the eq. 5 fit, and the phase with
    eq. 7 on (measured on the plant; model G_assumed * G_comp, discrete)."""
    fig = Figure(figsize=(9, 7), constrained_layout=True)
    ax_g, ax_p = fig.subplots(2, 1, sharex=True)
    p = result.pooled
    f_meas = result.frequencies_hz
    f = np.geomspace(min(f_meas) / 1.5, max(f_meas) * 1.5, 300)
    model = second_order_squared_response(f, p.omega_r_rad_s, p.xi_r)
    amplitudes = sorted({r.amplitude_m for r in result.responses})
    for a, marker in zip(amplitudes, "os^vD", strict=False):
        rows = sorted(
            (r for r in result.responses if r.amplitude_m == a), key=lambda r: r.frequency_hz
        )
        fr = [r.frequency_hz for r in rows]
        label = f"measured, A = {1e3 * a:g} mm"
        ax_g.plot(fr, [r.gain_ratio for r in rows], marker, mfc="none", label=label)
        ax_p.plot(
            fr, np.degrees(np.unwrap([r.phase_rad for r in rows])), marker, mfc="none", label=label
        )
    fit_label = (
        f"eq. 5 fit: omega_r = {p.omega_r_rad_s:.1f} rad/s, xi_r = {p.xi_r:.2f} "
        f"(rms {p.rms_residual:.3f})"
    )
    ax_g.plot(f, np.abs(model), "k-", lw=1.2, label=fit_label)
    ax_p.plot(f, np.degrees(np.unwrap(np.angle(model))), "k-", lw=1.2, label="eq. 5 fit")
    if result.compensated:
        rows = sorted(result.compensated, key=lambda r: r.frequency_hz)
        fr = [r.frequency_hz for r in rows]
        ax_g.plot(fr, [r.gain_ratio for r in rows], "r*", ms=9, label="measured with eq. 7")
        ax_p.plot(
            fr,
            np.degrees(np.unwrap([r.phase_rad for r in rows])),
            "r*",
            ms=9,
            label=f"measured with eq. 7 (A = {1e3 * rows[0].amplitude_m:g} mm)",
        )
    try:
        settings = CompensatorSettings(
            p.omega_r_rad_s, p.xi_r, result.sample_time_s, result.omega_ratio
        )
    except DesignError:
        settings = None
    if settings is not None:
        resp = frequency_responses(f, settings)
        ax_g.plot(f, np.abs(resp.compensated_discrete), "r--", lw=1.0, label="G_assumed G_comp")
        ax_p.plot(
            f,
            np.degrees(np.unwrap(np.angle(resp.compensated_discrete))),
            "r--",
            lw=1.0,
            label=f"G_assumed G_comp (omega_e = {result.omega_ratio:g} omega_r, xi_e = xi_r)",
        )
    ax_g.set_xscale("log")
    ax_g.set_ylabel("gain |actual / commanded| [-]")
    ax_g.set_title(
        "Robot dynamics at the Cartesian interface (circles, rod locked): "
        f"joint loop {result.joint_bandwidth_hz:g} Hz, velocity feed-forward "
        f"{'on' if result.velocity_feedforward else 'off'}",
        fontsize=10,
    )
    ax_p.set_xlabel("frequency [Hz]")
    ax_p.set_ylabel("phase [deg]")
    for ax in (ax_g, ax_p):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    return fig


def dynamics_figure(result: DynamicsIdentification) -> Figure:
    """Validation trajectory: per-joint RMS of sensed minus predicted torque (nominal vs identified
    model), and the time series of the joint the nominal model misses most."""
    fig = Figure(figsize=(11, 4.5), constrained_layout=True)
    ax_b, ax_t = fig.subplots(1, 2)
    n = len(result.joint_names)
    x = np.arange(n)
    ax_b.bar(x - 0.2, result.validation_rms_nominal_nm, 0.4, label="nominal model")
    ax_b.bar(x + 0.2, result.validation_rms_identified_nm, 0.4, label="identified model")
    ax_b.set_xticks(x, [str(i + 1) for i in range(n)])
    ax_b.set_xlabel("joint")
    ax_b.set_ylabel("RMS(sensed - predicted torque) [Nm]")
    ax_b.set_title(
        f"validation trajectory: identified / nominal RMS = {result.validation_rms_ratio:.2f}; "
        f"{result.base.rank} base parameters, cond(Y_b) = {result.cond_base_regressor:.0f}",
        fontsize=9,
    )
    j = int(np.argmax(result.validation_rms_nominal_nm))
    t = result.validation_sample_time_s * np.arange(result.validation_tau_sensed_nm.shape[0])
    ax_t.plot(t, result.validation_tau_sensed_nm[:, j], "k-", lw=1.5, label="sensed (filtered)")
    ax_t.plot(t, result.validation_tau_nominal_nm[:, j], "C0--", lw=1.0, label="nominal model")
    ax_t.plot(t, result.validation_tau_identified_nm[:, j], "C1-", lw=1.0, label="identified")
    ax_t.set_xlabel("time [s]")
    ax_t.set_ylabel(f"joint {j + 1} torque [Nm]")
    ax_t.set_title(
        f"joint {j + 1} (largest nominal error) on the validation trajectory", fontsize=9
    )
    for ax in (ax_b, ax_t):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return fig
