"""What a UAV sees of its neighbour in flight: the sensing model and the onboard estimate.

Sensing model (:class:`Sensing`): at every sensor sample each UAV observes the other's flown
position and velocity with independent Gaussian noise, σ_p (m) on each position axis and σ_v
(m/s) on each velocity axis, drawn anew at every sample (white noise, not a bias), independently
for every observer, neighbour and axis; σ = 0 is the exact view. The draws of one encounter come
from one generator seeded by (seed, encounter index), in a fixed order (sample, observer,
neighbour, position then velocity, axis), so that two methods flown on the same encounter and
seed (TRACE and ORCA in ``evaluate --baselines orca``) see the same noise sequence.

Estimate (:class:`WindowEstimate`): a constant-velocity least-squares fit over the last W
samples, which for a neighbour on a straight path is the mean of the observed velocities and
the mean of the observed positions each carried forward to now with it; its errors are the
sensor's divided by √W (for W samples). Exact views take the last sample alone (W = 1), so that
an exact view is the neighbour's flown state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Sensing", "WindowEstimate", "noise_rng"]


@dataclass(frozen=True)
class Sensing:
    """Gaussian sensing noise per axis, drawn per sample: σ_p (m), σ_v (m/s); 0 0 is exact."""

    sigma_position_m: float = 0.0
    sigma_velocity_mps: float = 0.0

    def __post_init__(self) -> None:
        for name in ("sigma_position_m", "sigma_velocity_mps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value!r}")

    @property
    def exact(self) -> bool:
        return self.sigma_position_m == 0.0 and self.sigma_velocity_mps == 0.0

    def window(self, samples: int) -> int:
        """The estimate's window: ``samples`` under noise, 1 for exact views."""
        return 1 if self.exact else int(samples)

    def estimate_sigmas(self, samples: int) -> tuple[float, float]:
        """(σ_p, σ_v) of the window estimate per axis: the sensor's over √W."""
        root = math.sqrt(self.window(samples))
        return self.sigma_position_m / root, self.sigma_velocity_mps / root

    def observe(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Observed states from true ones (..., 3) and standard-normal draws (..., 2, 3)."""
        return (positions_m + self.sigma_position_m * noise[..., 0, :],
                velocities_mps + self.sigma_velocity_mps * noise[..., 1, :])

    def to_dict(self, rate_hz: float) -> dict:
        return {"sigma_position_m": self.sigma_position_m,
                "sigma_velocity_mps": self.sigma_velocity_mps, "rate_hz": rate_hz,
                "noise": "Gaussian per axis, drawn per sample, independent per observer"}


def noise_rng(seed: int, encounter: int) -> np.random.Generator:
    """The noise generator of one encounter and seed (module docstring)."""
    return np.random.default_rng([int(seed), int(encounter)])


class WindowEstimate:
    """Constant-velocity estimates of R observed neighbours from their last W samples.

    :meth:`update` adds the samples (R, 3) observed at time t and returns the estimate at t;
    :meth:`reset` forgets rows (a neighbour seen anew). :attr:`count` (R,) the samples held.
    """

    def __init__(self, n_rows: int, window: int) -> None:
        self.window = int(window)
        self._t = np.zeros((n_rows, self.window))
        self._p = np.zeros((n_rows, self.window, 3))
        self._v = np.zeros((n_rows, self.window, 3))
        self.count = np.zeros(n_rows, dtype=int)

    def reset(self, rows: np.ndarray) -> None:
        self.count[rows] = 0

    def update(self, t_s: float, positions_m: np.ndarray, velocities_mps: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        if self.window == 1:
            self.count[:] = 1
            return positions_m.copy(), velocities_mps.copy()
        self._t = np.roll(self._t, 1, axis=1)
        self._p = np.roll(self._p, 1, axis=1)
        self._v = np.roll(self._v, 1, axis=1)
        self._t[:, 0], self._p[:, 0], self._v[:, 0] = t_s, positions_m, velocities_mps
        self.count = np.minimum(self.count + 1, self.window)
        held = np.arange(self.window)[None, :] < self.count[:, None]
        n = self.count[:, None]
        v_hat = np.where(held[..., None], self._v, 0.0).sum(axis=1) / n
        carried = self._p + v_hat[:, None, :] * (t_s - self._t)[..., None]
        p_hat = np.where(held[..., None], carried, 0.0).sum(axis=1) / n
        return p_hat, v_hat
