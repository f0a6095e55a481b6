"""Fig. 3 (identified robot dynamics and its compensation, eq. 5-7) and the compensation study."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from nullspace_balance.errors import DesignError
from nullspace_balance.identify.fit import second_order_squared_response
from nullspace_balance.pendulum.compensation import CompensatorSettings, frequency_responses

if TYPE_CHECKING:
    from nullspace_balance.identify.experiment import IdentificationResult


def identification_figure(result: IdentificationResult) -> Figure:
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
