"""Sensor models of the simulated robot: seeded noise, constant offset, sampling and delay."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nullspace_balance.config import SensorsConfig


@dataclass(frozen=True, eq=False)
class SensorNoise:
    """Standard deviations and offsets, SI units."""

    encoder_std_rad: float
    velocity_std_rad_s: float
    torque_std_nm: float
    tilt_std_rad: float
    tilt_offset_rad: float
    tilt_delay_steps: int

    @staticmethod
    def from_config(config: SensorsConfig, timestep_s: float) -> SensorNoise:
        """Convert the degree-valued configuration to radians and physics steps."""
        return SensorNoise(
            encoder_std_rad=config.encoder_noise_rad,
            velocity_std_rad_s=config.velocity_noise_rad_s,
            torque_std_nm=config.torque_noise_nm,
            tilt_std_rad=float(np.radians(config.tilt_noise_deg)),
            tilt_offset_rad=float(np.radians(config.tilt_offset_deg)),
            tilt_delay_steps=round(config.tilt_delay_s / timestep_s),
        )


class TiltSensor:
    """Inclination sensor: noise + constant offset, read with a latency of whole physics steps.

    The kept samples (the last `tilt_delay_steps + 1`) sit in a ring of rows, `ring[count % len]`
    the next to write, so that the plant's compiled cycle (sim/kernels.py) records into the same
    memory; `count` is a one-element int64 array for the same reason."""

    def __init__(self, noise: SensorNoise, rng: np.random.Generator) -> None:
        self._noise = noise
        self._rng = rng
        self._ring = np.zeros((noise.tilt_delay_steps + 1, 2))
        self._count = np.zeros(1, dtype=np.int64)

    def record(self, true_tilt_rad: np.ndarray) -> None:
        """Called at every physics step with the true hinge angles."""
        count = int(self._count[0])
        self._ring[count % self._ring.shape[0]] = true_tilt_rad
        self._count[0] = count + 1

    def clear(self) -> None:
        """Forget every sample (as a new sensor)."""
        self._count[0] = 0

    @property
    def ring(self) -> np.ndarray:
        """The samples' ring (len, 2): what the compiled cycle records into."""
        return self._ring

    @property
    def count(self) -> np.ndarray:
        """How many samples were recorded (a one-element int64 array)."""
        return self._count

    def delayed_true_rad(self) -> np.ndarray:
        """The true hinge angles the next reading is taken from (the oldest kept sample; a view,
        valid until the next `record`)."""
        count = int(self._count[0])
        if count == 0:
            raise IndexError("tilt sensor: no sample recorded")
        length = self._ring.shape[0]
        return self._ring[count % length if count >= length else 0]

    def sample(self) -> np.ndarray:
        """The (delayed, offset, noisy) reading; the oldest kept sample is the delayed one."""
        true = self.delayed_true_rad()
        return (
            true
            + self._noise.tilt_offset_rad
            + self._noise.tilt_std_rad * self._rng.standard_normal(2)
        )


def noisy(values: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """`values` plus white Gaussian noise of standard deviation `std` (a copy)."""
    if std == 0.0:
        return np.array(values, dtype=float)
    return values + std * rng.standard_normal(values.shape)


def noisy_into(
    out: np.ndarray, values: np.ndarray, std: float, rng: np.random.Generator
) -> np.ndarray:
    """`noisy(values, std, rng)` written into `out` (same shape): the same draws and the same
    operations (values + std * z), without allocating. Returns `out`."""
    if std == 0.0:
        np.copyto(out, values)
        return out
    rng.standard_normal(out=out)
    np.multiply(out, std, out=out)
    np.add(values, out, out=out)
    return out
