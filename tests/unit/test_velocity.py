"""The velocity filter: exact ZOH coefficients (checked against control.sample_system),
tracking, no allocation, and python-control kept out of the control process."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from scipy.linalg import expm

from pam_rt.control.velocity import VelocityEstimator

#: (period_s, cutoff_hz, damping) -> (a11, a12, a21, a22, b1, b2) as the exact
#: discretisation computed them when the house was restructured (regression anchor).
EXPM_COEFFICIENTS = {
    (1e-3, 20.0, 0.8): (0.9926175159595935, 0.0009035004900614295, -14.267507860954685,
                        0.8109579638257205, 0.007382484040406511, 14.267507860954685),
    (4e-3, 20.0, 0.8): (0.9036275302406127, 0.00263521443570381, -41.61363838789844,
                        0.37378623028279756, 0.09637246975938728, 41.61363838789845),
    (1e-3, 5.0, 1.0): (0.999516734457567, 0.0009690724263048103, -0.9564361483632303,
                       0.9386281181520544, 0.00048326554243306654, 0.9564361483632303),
}


def _coefficients(v: VelocityEstimator) -> tuple[float, ...]:
    return (v._a11, v._a12, v._a21, v._a22, v._b1, v._b2)


@pytest.mark.parametrize("args", list(EXPM_COEFFICIENTS))
def test_zoh_coefficients_equal_the_exact_discretisation(args):
    T, fc, zeta = args
    got = _coefficients(VelocityEstimator(T, fc, zeta))
    assert got == pytest.approx(EXPM_COEFFICIENTS[args], rel=1e-14, abs=0.0)
    # ... and the augmented-matrix exponential they stand for.
    wn = 2.0 * math.pi * fc
    m = np.zeros((3, 3))
    m[:2, :2] = [[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]]
    m[1, 2] = wn * wn
    e = expm(m * T)
    assert got == pytest.approx((e[0, 0], e[0, 1], e[1, 0], e[1, 1], e[0, 2], e[1, 2]),
                                rel=1e-12, abs=1e-15)
    # ... and python-control's zero-order hold of the same filter.
    import control

    d = control.sample_system(control.ss(m[:2, :2], m[:2, 2:], np.eye(2), np.zeros((2, 1))),
                              T, method="zoh")
    a, b = np.asarray(d.A), np.asarray(d.B)
    assert got == pytest.approx((a[0, 0], a[0, 1], a[1, 0], a[1, 1], b[0, 0], b[1, 0]),
                                rel=1e-12, abs=1e-15)



def test_tracks_a_ramp_with_its_slope():
    v = VelocityEstimator(1e-3, 20.0)
    v.reset(0.0)
    for k in range(2000):
        om = v.step(0.5 * k * 1e-3, 1e-3)  # 0.5 rad/s
    # Sampled just before each new (held) sample, the estimate sits a little below the slope.
    assert om == pytest.approx(0.5, rel=2e-3)
    assert v.omega == om


def _peak_bytes(step, tries: int = 3) -> int:
    """Peak traced memory above the start while ``step`` runs 10000 times: the least of
    ``tries`` measurements. tracemalloc traces every thread of the process, and under
    pytest-xdist the worker's I/O thread allocates now and then (seen: 1467 bytes once);
    an allocation in ``step`` itself shows in every try."""
    for _ in range(100):
        step(0.1, 1e-3)
    peaks = []
    for _ in range(tries):
        tracemalloc.start()
        try:
            start, _ = tracemalloc.get_traced_memory()
            tracemalloc.reset_peak()
            for _ in range(10000):
                step(0.2, 1e-3)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        peaks.append(peak - start)
    return min(peaks)


class _FloatsOnly:
    """The least a Python step can do: one float attribute stored per call."""

    x1 = 0.0

    def step(self, theta: float, dt: float) -> float:
        self.x1 = theta * 1.0
        return self.x1


def test_step_allocates_nothing():
    v = VelocityEstimator(1e-3, 20.0)
    v.reset(0.1)
    # Not a byte more than the float-only baseline (one numpy temporary would show).
    assert _peak_bytes(v.step) <= _peak_bytes(_FloatsOnly().step)


@pytest.mark.parametrize("args", [(0.0, 20.0, 0.8), (1e-3, 0.0, 0.8), (1e-3, 20.0, 0.0)])
def test_non_positive_arguments_are_refused(args):
    with pytest.raises(ValueError, match="must be > 0"):
        VelocityEstimator(*args)


@pytest.mark.parametrize("n", [2, 7, 100, 250, 400])  # 400 > ceil(0.25 s / T): on the fly
def test_one_step_of_n_periods_equals_n_steps_on_the_interpolated_samples(n):
    """A gap of n periods advances the filter exactly as n steps of T would on theta
    interpolated linearly between the samples either side of it (the discretisation is
    exact for that input: to rounding, 1e-12)."""
    T = 1e-3
    gap, ref = VelocityEstimator(T, 20.0), VelocityEstimator(T, 20.0)
    for v in (gap, ref):
        v.reset(0.3, 0.4)
        v.step(0.3004, T)
    th0, th1 = 0.3004, 0.3004 + 0.8 * n * T  # the arm moved on at 0.8 rad/s
    for j in range(1, n + 1):
        ref.step(th0 + (th1 - th0) * j / n, T)
    gap.step(th1, n * T)
    assert gap.x1 == pytest.approx(ref.x1, rel=1e-12, abs=1e-12)
    assert gap.x2 == pytest.approx(ref.x2, rel=1e-12, abs=1e-12)
    # and the estimate after the gap is the arm's velocity, not a spike
    if n >= 100:
        assert gap.omega == pytest.approx(0.8, rel=0.05)


def test_a_gap_without_catch_up_spikes():
    """What the catch-up prevents: stepping a 100 ms gap as one period turns the angle
    moved into a velocity spike of several rad/s; caught up, the estimate stays near the
    arm's 0.8 rad/s."""
    T = 1e-3

    def worst(gap_dt):
        v = VelocityEstimator(T, 20.0)
        v.reset(0.3, 0.8)
        th = 0.3 + 0.08  # 100 ms at 0.8 rad/s
        err = abs(v.step(th, gap_dt) - 0.8)
        for _ in range(30):
            th += 0.8 * T
            err = max(err, abs(v.step(th, T) - 0.8))
        return err

    assert worst(T) > 3.0
    assert worst(0.1) < 0.1
