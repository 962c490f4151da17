"""Integrator accuracy at the 1 kHz period, determinism, allocation-free sampling."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pam_rt.hal.base import N_AI
from pam_rt.twin.plant import Twin

DT = 1e-3


def _full_open_steps(t: float) -> float:
    return (10.0, 5.0, 0.0, 7.0)[int(t / 0.25) % 4]


def _chirp(t: float) -> float:
    return 5.0 + 4.0 * math.sin(2 * math.pi * (0.5 + 2.5 * t) * t)


@pytest.mark.parametrize(
    ("u_of_t", "seconds", "tol_theta_rad", "tol_p_bar"),
    [(_full_open_steps, 2.0, 5e-3, 1e-2), (_chirp, 2.0, 3e-3, 5e-3)],
)
def test_one_ms_step_tracks_fine_reference(plant, u_of_t, seconds, tol_theta_rad, tol_p_bar):
    """1 ms steps (one RK4 substep, exact spool) vs 25 us substeps on demanding inputs.

    Measured: full-open steps (incl. hitting the upper stop) <= 2.8 mrad / 0.004 bar,
    chirp 0.5-5.5 Hz +-4 V <= 1.3 mrad / 0.002 bar.
    """
    a = Twin(plant, theta0=0.3)
    ref = Twin(plant, theta0=0.3, max_substep_s=25e-6)
    e_th = e_p = 0.0
    p_lo, p_hi = 1e9, -1e9
    for i in range(int(seconds / DT)):
        u = u_of_t(i * DT)
        a.step(u, DT)
        ref.step(u, DT)
        e_th = max(e_th, abs(a.theta - ref.theta))
        e_p = max(e_p, abs(a.p_bar - ref.p_bar))
        p_lo, p_hi = min(p_lo, ref.p_bar), max(p_hi, ref.p_bar)
    assert p_hi - p_lo > 2.0  # the input was demanding
    assert e_th < tol_theta_rad
    assert e_p < tol_p_bar
    assert math.isfinite(a.theta) and math.isfinite(a.p_bar)


def test_stable_wide_open_against_supply(plant):
    """Valve fully open for seconds: the pressure settles at supply without oscillating."""
    tw = Twin(plant, theta0=0.5)
    ps = []
    for _ in range(3000):
        tw.step(10.0, DT)
        ps.append(tw.p_bar)
    tail = np.array(ps[-500:])
    assert tail.max() - tail.min() < 1e-3
    assert tail[-1] == pytest.approx(plant.valve.supply_bar, abs=0.01)


def test_substeps_split_long_steps(plant):
    """One 10 ms call equals ten 1 ms calls (the twin sub-steps long periods)."""
    a = Twin(plant, theta0=0.4)
    b = Twin(plant, theta0=0.4)
    for _ in range(50):
        a.step(8.0, 10e-3)
        for _ in range(10):
            b.step(8.0, 1e-3)
    assert a.theta == pytest.approx(b.theta, abs=1e-9)
    assert a.p_bar == pytest.approx(b.p_bar, abs=1e-9)
    assert a.t == pytest.approx(b.t)


def _run(plant, seed: int, n: int = 400):
    tw = Twin(plant, seed=seed, theta0=0.2)
    out = np.zeros(N_AI)
    states, volts = [], []
    for i in range(n):
        tw.step(5.0 + 2.0 * math.sin(i * 0.01), DT)
        tw.sample_volts(out)
        states.append((tw.theta, tw.omega, tw.p_bar, tw.xi))
        volts.append(out.copy())
    return np.array(states), np.array(volts)


def test_deterministic_and_seeds_differ_only_in_noise(plant):
    s1, v1 = _run(plant, 1)
    s1b, v1b = _run(plant, 1)
    s2, v2 = _run(plant, 2)
    assert np.array_equal(s1, s1b) and np.array_equal(v1, v1b)
    assert np.array_equal(s1, s2)  # the plant does not depend on the seed
    assert not np.array_equal(v1, v2)
    d = v1 - v2
    # The difference is noise of the configured size (2 mV each, so ~2.8 mV for the
    # difference), not a drift.
    for ch in range(N_AI):
        assert 1.5e-3 < d[:, ch].std() < 4.5e-3
        assert abs(d[:, ch].mean()) < 1e-3


def test_sensor_volts_gain_offset_quantisation(plant):
    tw = Twin(plant, seed=3, theta0=0.7, p0_bar=1.5)
    out = np.zeros(N_AI)
    vp, va = [], []
    for _ in range(2000):
        tw.sample_volts(out)
        vp.append(out[0])
        va.append(out[1])
    sp, sa = plant.sensors.pressure, plant.sensors.angle
    assert np.mean(vp) == pytest.approx(sp.offset_V + sp.gain_V_per_unit * 1.5, abs=2e-4)
    assert np.mean(va) == pytest.approx(sa.offset_V + sa.gain_V_per_unit * 0.7, abs=2e-4)
    assert np.std(vp) == pytest.approx(sp.noise_sigma_V, rel=0.15)
    lsb = (sp.range_V[1] - sp.range_V[0]) / 2**plant.sensors.adc_bits
    codes = (np.array(vp) - sp.range_V[0]) / lsb
    assert np.allclose(codes, np.round(codes), atol=1e-6)


def test_pressure_sensor_lag(plant):
    """A pressure step shows up through a ~1 ms first-order lag."""
    tw = Twin(plant, theta0=0.0, p0_bar=0.0)
    tw.step(10.0, DT)
    true = tw.p_bar
    out = np.zeros(N_AI)
    tw.extra_noise_sigma_V = -plant.sensors.pressure.noise_sigma_V  # silence the noise
    tw.sample_volts(out)
    seen = (out[0] - plant.sensors.pressure.offset_V) / plant.sensors.pressure.gain_V_per_unit
    assert 0.0 < seen < true


def test_step_and_sample_allocate_nothing_lasting(plant):
    tw = Twin(plant, theta0=0.5)
    out = np.zeros(N_AI)
    for _ in range(100):
        tw.step(6.0, DT)
        tw.sample_volts(out)
    tw._ni = tw._noise.size - 100  # make the noise block refill inside the window
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    for i in range(3000):
        tw.step(5.0 + math.sin(i * 1e-2), DT)
        tw.sample_volts(out)
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in snap1.compare_to(snap0, "filename") if s.size_diff > 0)
    assert grown < 4096


@settings(max_examples=15, deadline=None)
@given(
    volts=st.lists(st.floats(-5.0, 15.0), min_size=5, max_size=20),
    hold=st.integers(1, 50),
    dt=st.sampled_from([1e-4, 1e-3, 4e-3, 1e-2]),
    theta0=st.floats(0.0, 1.5),
)
def test_any_voltage_sequence_stays_physical(plant, volts, hold, dt, theta0):
    """Whatever the input (also out of 0..10 V) and period: finite, pressure between
    atmosphere and supply, angle within the stops' penetration."""
    tw = Twin(plant, theta0=theta0)
    # Adiabatic expansion/compression while the muscle moves faster than the valve can
    # refill/vent takes p a little below atmosphere or above supply (a few 0.01 bar
    # on a stop impact, up to 0.123 bar at full fill onto the upper stop with the inertia
    # and friction fitted to Table 3: 8 V, 1 V, then 92 ms at 10 V from 0 rad, where a
    # 10 us reference gives the same 6.1232 bar): physical, unlike an overshoot.
    tol = 0.14
    tol_vac = 0.1
    for u in volts:
        for _ in range(hold):
            tw.step(u, dt)
            assert -tol_vac <= tw.p_bar <= plant.valve.supply_bar + tol
            # The stops are springs (200 N m/rad, twin.md): a full-open fill from rest
            # hits the upper one at ~44 rad/s and goes 0.25 rad in (a 10 us reference
            # agrees to 1 mrad: that is the model, not the integrator).
            assert plant.mechanism.stops.lower_rad - 0.3 < tw.theta
            assert tw.theta < plant.mechanism.stops.upper_rad + 0.3
            assert math.isfinite(tw.omega) and abs(tw.xi) <= 1.1  # spool overshoot 5 %
