"""Angular-velocity estimate from the (noisy) angle signal.

A 2nd-order state-variable filter

    x1' = x2,   x2' = wn^2 (theta - x1) - 2 zeta wn x2

tracks theta with x1 and gives its derivative x2 [rad/s], low-passed at wn. It is
discretised exactly (zero-order hold on theta) at construction, so it stays accurate at
250 Hz where wn T is not small. Per tick: six multiply-adds on floats.

A differentiated 2 mV angle noise (1.2 mrad) is 1.7 rad/s rms at 1 kHz; at 20 Hz the
filter brings it to a few 0.1 rad/s while adding about 2 zeta / wn of lag (13 ms).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

__all__ = ["VelocityEstimator"]


class VelocityEstimator:
    """``step(theta) -> omega`` [rad/s]; ``reset(theta)`` starts at rest at ``theta``."""

    def __init__(self, period_s: float, cutoff_hz: float, damping: float = 0.8):
        if not (period_s > 0.0 and cutoff_hz > 0.0 and damping > 0.0):
            raise ValueError("period_s, cutoff_hz and damping must be > 0")
        wn = 2.0 * math.pi * cutoff_hz
        a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * damping * wn]])
        b = np.array([[0.0], [wn * wn]])
        m = np.zeros((3, 3))
        m[:2, :2] = a
        m[:2, 2:] = b
        e = expm(m * period_s)
        self._a11, self._a12 = float(e[0, 0]), float(e[0, 1])
        self._a21, self._a22 = float(e[1, 0]), float(e[1, 1])
        self._b1, self._b2 = float(e[0, 2]), float(e[1, 2])
        self.x1 = 0.0
        self.x2 = 0.0

    def reset(self, theta: float, omega: float = 0.0) -> None:
        self.x1 = theta
        self.x2 = omega

    def step(self, theta: float) -> float:
        x1 = self.x1
        x2 = self.x2
        self.x1 = self._a11 * x1 + self._a12 * x2 + self._b1 * theta
        self.x2 = self._a21 * x1 + self._a22 * x2 + self._b2 * theta
        return self.x2

    @property
    def omega(self) -> float:
        return self.x2
