"""Inner feedback-linearisation pressure loop: the law against the flow equations, and
closed-loop steps and sines on the twin."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from pam_rt.calibration import SensorCalibration
from pam_rt.control.pressure import PressureController
from pam_rt.control.velocity import VelocityEstimator
from pam_rt.hal.sim import SimHal
from pam_rt.model.mechanism import contraction_m
from pam_rt.model.valve import orifice_areas_m2
from pam_rt.settings.sim import SimSettings
from pam_rt.twin.plant import steady_pressure_bar_plant


def _psi(pr: float, kappa: float) -> float:
    """Saint-Venant flow function, written out here (paper eq. 5 plus the choked branch)."""
    b = (2.0 / (kappa + 1.0)) ** (kappa / (kappa - 1.0))
    if pr >= 1.0:
        return 0.0
    pr = max(pr, b)
    inner = pr ** (2.0 / kappa) - pr ** ((kappa + 1.0) / kappa)
    return math.sqrt(2.0 * kappa / (kappa - 1.0) * inner)


def _dpdt_bar_s(plant, volts: float, p_bar: float, theta: float, omega: float) -> float:
    """Pressure rate the chamber gets from ``volts`` (eq. 3-5 evaluated independently)."""
    v = plant.valve
    g = v.gas
    xi = max(-1.0, min(1.0, (volts - v.command.centre_V) / v.command.half_span_V))
    a_f, a_v = orifice_areas_m2(xi, v.flow)
    patm = g.atmosphere_bar * 1e5
    p = p_bar * 1e5 + patm
    ps = v.supply_bar * 1e5 + patm
    srt = math.sqrt(g.R_J_per_kgK * g.T_K)
    mdot = a_f * ps * _psi(p / ps, g.kappa) / srt - a_v * p * _psi(patm / p, g.kappa) / srt
    mus = plant.muscle
    mech = plant.mechanism
    s = contraction_m(theta, mech)
    vol = np.polyval(list(reversed(mus.volume_poly_m3)), s) + mus.dead_volume_m3
    dvds = np.polyval(np.polyder(list(reversed(mus.volume_poly_m3))), s)
    h = 1e-6
    dsdth = (contraction_m(theta + h, mech) - contraction_m(theta - h, mech)) / (2 * h)
    dp = g.kappa / vol * (g.R_J_per_kgK * g.T_K * mdot - p * dvds * dsdth * omega)
    return dp / 1e5


@pytest.mark.parametrize(
    ("p_bar", "rate", "omega", "case"),
    [
        (0.5, 20.0, 0.0, "fill, choked (p/ps < 0.528)"),
        (3.0, 15.0, 0.0, "fill, subsonic (p/ps > 0.528)"),
        (1.5, -20.0, 0.0, "vent, choked (patm/p < 0.528)"),
        (0.5, -3.0, 0.0, "vent, subsonic"),
        (0.90, -10.0, 0.0, "vent, just subsonic"),
        (0.91, -10.0, 0.0, "vent, just choked"),
        (1.0, 0.0, 0.8, "hold while the arm rises (volume grows)"),
        (1.0, 0.0, -0.8, "hold while the arm falls"),
        (1.2, 0.0, 0.0, "hold at rest: leakage balance"),
    ],
)
def test_law_delivers_the_requested_rate(plant, p_bar, rate, omega, case):
    pc = PressureController(plant, kp_per_s=40.0)
    theta = 0.7
    u = pc.step(p_bar, rate, p_bar, theta, omega, 1e-3)  # p_d = p: r = p_d' = rate
    assert not pc.saturated, case
    assert 0.0 < u < 10.0
    got = _dpdt_bar_s(plant, u, p_bar, theta, omega)
    assert got == pytest.approx(rate, abs=2e-3 * max(1.0, abs(rate))), case


def test_kp_term_and_the_choking_boundary_is_continuous(plant):
    pc = PressureController(plant, kp_per_s=40.0)
    # r = p_d' + Kp (p_d - p): demand 0.1 bar above p at rest asks for 4 bar/s.
    u = pc.step(1.1, 0.0, 1.0, 0.7, 0.0, 1e-3)
    assert pc.r_bar_s == pytest.approx(4.0)
    assert _dpdt_bar_s(plant, u, 1.0, 0.7, 0.0) == pytest.approx(4.0, rel=2e-3)
    # Venting across the choking boundary (patm / p = 0.528 at 0.906 bar gauge).
    ps = np.linspace(0.85, 0.95, 201)
    us = np.array([pc.step(p, -5.0, p, 0.7, 0.0, 1e-3) for p in ps])
    assert np.max(np.abs(np.diff(us))) < 5e-4


def test_saturation_and_leakage_compensation(plant):
    pc = PressureController(plant, kp_per_s=40.0)
    assert pc.step(5.0, 0.0, 0.5, 0.5, 0.0, 1e-3) == 10.0 and pc.saturated
    assert pc.step(0.0, 0.0, 3.0, 0.5, 0.0, 1e-3) == 0.0 and pc.saturated
    # Holding needs slightly less than the centre voltage: supply leakage is balanced
    # by exhaust leakage (twin.md: 4.90-4.94 V for 0-2 bar).
    for p in (0.3, 1.0, 2.0):
        v = pc.hold_volts(p, 0.7)
        assert 4.88 < v < 4.97
    # NaN from a broken sensor never reaches the valve as NaN.
    assert pc.step(1.0, 0.0, float("nan"), 0.5, 0.0, 1e-3) == plant.valve.safe_voltage_V


def test_queries_change_nothing_the_step_sets_saturation(plant):
    pc = PressureController(plant, kp_per_s=40.0)
    pc.step(5.0, 0.0, 0.5, 0.5, 0.0, 1e-3)
    assert pc.saturated
    before = (pc.saturated, pc.xi, pc.u_volts, pc.r_bar_s, pc.mdot_kg_s)
    xi, beyond = pc.spool_for_flow(0.0, 1.0)
    assert -1.0 < xi < 1.0 and not beyond
    assert pc.spool_for_flow(1.0, 1.0) == (1.0, True)  # far more than the valve delivers
    pc.hold_volts(1.0, 0.7)
    assert (pc.saturated, pc.xi, pc.u_volts, pc.r_bar_s, pc.mdot_kg_s) == before
    pc.step(1.0, 0.0, 1.0, 0.7, 0.0, 1e-3)
    assert not pc.saturated


def test_fill_side_below_mirrors_the_command(plant):
    cmd = dataclasses.replace(plant.valve.command, fill_side="below")
    valve_b = dataclasses.replace(plant.valve, command=cmd, safe_voltage_V=5.3)
    plant_b = dataclasses.replace(plant, valve=valve_b)
    a = PressureController(plant, 40.0).step(1.0, 8.0, 1.0, 0.5, 0.0, 1e-3)
    b = PressureController(plant_b, 40.0).step(1.0, 8.0, 1.0, 0.5, 0.0, 1e-3)
    assert a - 5.0 == pytest.approx(5.0 - b)


def _run_on_twin(plant, demand, duration_s, p_start, rate_hz=1000.0, ki_per_s=0.0,
                 perturb=None):
    """Closed pressure loop on the twin (arm free), sensors through calibration."""
    T = 1.0 / rate_hz
    theta0 = brentq(lambda th: steady_pressure_bar_plant(plant, th) - p_start, 0.1, 1.5)
    cal = SensorCalibration.from_params(plant.sensors)
    sim = SimSettings(initial_angle_rad=theta0, seed=3)
    if perturb is not None:
        sim = dataclasses.replace(sim, perturb=perturb)
    hal = SimHal(plant, sim, T)
    pc = PressureController(plant, kp_per_s=40.0, ki_per_s=ki_per_s)
    ve = VelocityEstimator(T, 20.0, 0.8)
    raw = np.zeros(2)
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) * T
    p = np.empty(n)
    with hal:
        hal.read(raw)
        ve.reset(cal.angle_rad(float(raw[1])))
        for k in range(n):
            th = cal.angle_rad(float(raw[1]))
            pm = cal.pressure_bar(float(raw[0]))
            pd, pdd = demand(t[k])
            hal.write(pc.step(pd, pdd, pm, th, ve.step(th, T), T))
            p[k] = hal.twin.p_bar
            hal.read(raw)
    return t, p


@pytest.mark.parametrize("rate_hz", [1000.0, 250.0])
def test_step_0p5_to_1p5_bar_settles_fast_without_overshoot(plant, rate_hz):
    t0 = 0.3
    t, p = _run_on_twin(plant, lambda t: (0.5 if t < t0 else 1.5, 0.0), 1.2, 0.5, rate_hz)
    after = t >= t0
    outside = np.nonzero(after & (np.abs(p - 1.5) > 0.02 * 1.5))[0]
    settle = t[outside[-1]] - t0 if outside.size else 0.0
    overshoot = (np.max(p[after]) - 1.5) / (1.5 - 0.5)
    assert settle < 0.3
    assert overshoot < 0.05
    assert abs(p[t < t0][-1] - 0.5) < 0.02


def test_1hz_sine_of_0p3_bar_is_tracked_within_10_percent(plant):
    w = 2.0 * math.pi
    t, p = _run_on_twin(plant,
        lambda t: (1.0 + 0.3 * math.sin(w * t), 0.3 * w * math.cos(w * t)), 3.0, 1.0
    )
    m = t >= 1.0
    basis = np.c_[np.sin(w * t[m]), np.cos(w * t[m]), np.ones(m.sum())]
    coef = np.linalg.lstsq(basis, p[m], rcond=None)[0]
    amp = math.hypot(coef[0], coef[1])
    assert abs(amp / 0.3 - 1.0) < 0.10


def test_empty_muscle_does_not_make_the_valve_chatter(plant):
    """Demand clamped at 0 bar with the muscle at atmosphere: sensor noise either side of
    0 bar must not swing the valve between full vent (0 V) and filling."""
    pc = PressureController(plant, kp_per_s=40.0)
    rng = np.random.default_rng(0)
    us = [pc.step(0.0, 0.0, float(n), 0.08, 0.0, 1e-3) for n in 0.005 * rng.standard_normal(500)]
    assert min(us) > 3.5 and max(us) < 5.0
    # Without the floor, a reading of exactly 0 bar (no vent flux at all) slams the
    # spool to its vent end.
    raw = PressureController(plant, kp_per_s=40.0, flux_floor_bar=0.0)
    assert raw.step(0.0, 0.0, 0.0, 0.08, 0.0, 1e-3) == 0.0
    assert pc.step(0.0, 0.0, 0.0, 0.08, 0.0, 1e-3) > 4.5


def test_flux_coefficients_equal_the_twins_orifice_flow(plant):
    """flux_coefficients writes twin.valve.mass_flow_kg_s out for speed: the same numbers,
    choked and subsonic, both orifices, and 0 where the flow would reverse."""
    from pam_rt.model.valve import mass_flow_kg_s

    pc = PressureController(plant, 40.0)
    v = plant.valve
    g = v.gas
    patm = g.atmosphere_bar * 1e5
    ps = v.supply_bar * 1e5 + patm
    for p_bar in np.concatenate([np.linspace(-0.5, v.supply_bar + 0.5, 401), [0.0, v.supply_bar]]):
        p = p_bar * 1e5 + patm
        cf, cv = pc.flux_coefficients(float(p_bar))
        assert cf == pytest.approx(mass_flow_kg_s(1.0, ps, p, g, v.flow.b_critical), rel=1e-12)
        assert cv == pytest.approx(mass_flow_kg_s(1.0, p, patm, g, v.flow.b_critical), rel=1e-12)
        assert (cf == 0.0) == (p >= ps) and (cv == 0.0) == (p <= patm)


@pytest.mark.parametrize("rate_hz", [1000.0, 250.0])
def test_integral_action_takes_out_a_valve_null_offset_and_leakage(plant, rate_hz):
    """A -0.1 V null offset with the leakage band x1.5, which the inversion does not
    know: proportional only, a steady pressure error of several hundredths of a bar;
    with the integral (the default 1/Ti) the rms error in the second half of each
    0.6 s plateau is below 0.01 bar."""
    from pam_rt.model.perturb import Perturb
    from pam_rt.settings.control import ControlSettings

    bad = Perturb(valve_offset_V=-0.1, leakage_scale=1.5)
    levels = (0.8, 1.6, 1.1)

    def demand(t):
        return levels[min(int(t / 0.6), 2)], 0.0

    def steady_rms(ki):
        t, p = _run_on_twin(plant, demand, 1.8, 0.8, rate_hz, ki, bad)
        want = np.array([demand(x)[0] for x in t])
        m = (t % 0.6) >= 0.3
        return float(np.sqrt(np.mean((p[m] - want[m]) ** 2)))

    assert steady_rms(ControlSettings().pressure_integral_per_s) < 0.01
    assert steady_rms(0.0) > 0.02


def test_after_a_stall_the_gain_is_at_most_one_over_the_gap_for_the_guard_time(plant):
    """A correction the next stall may hold must not overshoot if held as long as the
    last gap: for stall_guard_s after a gap, r = p_d' + min(Kp, 1/gap) e; then Kp."""
    T = 1e-3
    pc = PressureController(plant, kp_per_s=40.0, integral_step_s=T, stall_guard_s=0.002)
    off = PressureController(plant, kp_per_s=40.0, integral_step_s=T)
    e = 0.05  # bar
    for c in (pc, off):
        c.step(1.0, 0.0, 1.0, 0.6, 0.0, T)
    pc.step(1.0 + e, 0.0, 1.0, 0.6, 0.0, 0.1)  # the tick after a 100 ms gap
    off.step(1.0 + e, 0.0, 1.0, 0.6, 0.0, 0.1)
    assert pc.r_bar_s == pytest.approx(e / 0.1)
    assert off.r_bar_s == pytest.approx(40.0 * e)
    pc.step(1.0 + e, 0.0, 1.0, 0.6, 0.0, T)  # still inside the 2 ms guard
    assert pc.r_bar_s == pytest.approx(e / 0.1)
    pc.step(1.0 + e, 0.0, 1.0, 0.6, 0.0, T)  # guard over
    assert pc.r_bar_s == pytest.approx(40.0 * e)
    # a gap short enough that Kp already is below 1/gap changes nothing
    pc.step(1.0 + e, 0.0, 1.0, 0.6, 0.0, 0.02)
    assert pc.r_bar_s == pytest.approx(40.0 * e)
    with pytest.raises(ValueError, match="stall guard"):
        PressureController(plant, 40.0, integral_step_s=T, stall_guard_s=-1.0)


@pytest.mark.slow  # six 11 s runs in lockstep: about 6 s of CPU
@pytest.mark.parametrize("rate_hz", [1000.0, 250.0])
def test_shipped_cascade_holds_pressure_and_tracking_with_a_valve_offset(
        plant, sim_settings, rate_hz):
    """The shipped configuration, closed loop, with a +-0.1 V null offset and the leakage
    band x1.5: in the second half of each dwell the pressure follows its demand within
    0.01 bar rms, and the tracking (largest angle and velocity error) stays within 1.2x
    of the unperturbed rig's."""
    from pam_rt.analysis.runconfig import control_for_rate
    from pam_rt.analysis.simrun import run_sim
    from pam_rt.files.trajectory import StepSpec, TrajectorySpec
    from pam_rt.model.perturb import Perturb

    ctl = control_for_rate(sim_settings.control, rate_hz)
    spec = TrajectorySpec(name="dwells", kind="steps", start=0.6, dwell_s=2.0,
                          transition_s=2.0, lead_in_s=2.0, description="offset check",
                          steps=(StepSpec(1.1, 2.0, 1.5), StepSpec(0.4, 2.0, 1.5)))
    windows = ((3.0, 4.0), (6.5, 7.5), (10.0, 11.0))  # second halves of the dwells, s

    def run(pt):
        res = run_sim(spec, plant, ctl, rate_hz, seed=0, perturb=pt)
        m = res.metrics()
        k = np.zeros(res.t.shape, bool)
        for a, b in windows:
            k |= (res.t >= a) & (res.t < b)
        rms = float(np.sqrt(np.mean((res.p[k] - res.p_demand[k]) ** 2)))
        vel = max(m["max_velocity_error_accel"], m["max_velocity_error_decel"])
        return rms, m["max_abs_error"], vel

    _, e0, v0 = run(Perturb())
    for off in (-0.1, 0.1):
        rms, e, v = run(Perturb(valve_offset_V=off, leakage_scale=1.5))
        print(f"{rate_hz:g} Hz offset {off:+g} V: rms {rms:.4f} bar, error {e:.4f} "
              f"(nominal {e0:.4f}) rad, velocity {v:.3f} ({v0:.3f}) rad/s")
        assert rms < 0.01
        assert e < 1.2 * e0 and v < 1.2 * v0
