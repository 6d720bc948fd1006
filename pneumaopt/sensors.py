"""Sensor models applied to simulated runs (Qi, Bone & Zhang 2019, §5.1 bench: 0.01 mm encoder, pressure
sensors behind 95 Hz low-pass filters).

The low-pass filter is a first-order analog filter integrated together with the plant (its states
ride along in the simulator's sub-steps), so it is exact for any sampling period.  Pressure noise is
white Gaussian noise added after the filter, at the converter (it models ADC and sensor electronics
noise).  The encoder rounds the true position to the nearest multiple of its resolution.  Noise is
drawn from a NumPy PCG64 generator seeded by ``seed``: seeded runs are exactly repeatable.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import ConfigError


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """What the bench's sensors do to the true signals.

    encoder_resolution : float — position quantum [m]; 0 = ideal position sensor
    pressure_noise     : float — standard deviation of the pressure noise [Pa]; 0 = none
    pressure_cutoff    : float — cut-off of the first-order pressure low-pass [Hz]; 0 = none
    seed               : int   — seed of the noise generator
    """

    encoder_resolution: float = 0.0
    pressure_noise: float = 0.0
    pressure_cutoff: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for name in ("encoder_resolution", "pressure_noise", "pressure_cutoff"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"sensor setting '{name}' must be a finite number >= 0, got {value!r}.")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"sensor noise seed must be an integer >= 0, got {self.seed!r}.")

    @classmethod
    def bench(cls, seed: int = 0) -> "SensorModel":
        """The Qi, Bone & Zhang 2019 bench: 0.01 mm encoder, 1 kPa pressure noise, 95 Hz low-pass."""
        return cls(encoder_resolution=1e-5, pressure_noise=1e3, pressure_cutoff=95.0, seed=seed)

    @property
    def omega_c(self) -> float:
        """Filter cut-off [rad/s] (0 when there is no filter)."""
        return 2.0 * math.pi * self.pressure_cutoff

    def quantise(self, y):
        """Encoder reading of the true position ``y`` [m]."""
        if self.encoder_resolution == 0:
            return np.asarray(y, dtype=float)
        return np.round(np.asarray(y, dtype=float) / self.encoder_resolution) * self.encoder_resolution

    def noise(self, rng: np.random.Generator, shape):
        """Pressure noise samples [Pa]."""
        if self.pressure_noise == 0:
            return np.zeros(shape)
        return rng.normal(0.0, self.pressure_noise, shape)

    def generator(self) -> np.random.Generator:
        return np.random.Generator(np.random.PCG64(self.seed))


IDEAL = SensorModel()
