"""The cascade: construction checks, bumpless start, per-tick attributes, no allocation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pam_rt.config import ConfigError
from pam_rt.control.cascade import STATE_VECTOR_LEN, Cascade
from pam_rt.control.errors import ControllerError
from pam_rt.control.factory import build_cascade
from pam_rt.settings.control import ControlSettings as _ControlSettings
from tests.paths import REPO_ROOT

C250 = "config/controllers/paper_M8_250hz.yaml"


def ControlSettings(**kw):  # noqa: N802 - the settings with the checkout's files as defaults
    """ControlSettings whose default files are the checkout's (the dataclass's defaults are
    relative to a configuration's folder)."""
    kw.setdefault("controller", str(REPO_ROOT / "config/controllers/paper_M8_1000hz.yaml"))
    kw.setdefault("model_set", str(REPO_ROOT / "calibration/model_set.yaml"))
    return _ControlSettings(**kw)


@pytest.mark.parametrize("outer", ["hinf", "pid"])
@pytest.mark.parametrize("ff", ["none", "nominal", "scheduled"])
def test_builds_every_combination_and_starts_bumpless(plant, outer, ff):
    c = build_cascade(plant, ControlSettings(outer=outer, feedforward=ff), 1e-3)
    assert c.feedforward_mode == ff and c.outer_kind == outer
    theta, p = 0.6, 1.05
    c.reset(theta, p)
    u = c.step(theta, 0.0, 0.0, theta, p, 1e-3)
    assert c.p_demand == pytest.approx(p, abs=1e-9)
    assert c.u_valve == u
    assert u == pytest.approx(c.inner.hold_volts(p, theta), abs=0.02)
    assert not c.saturated
    assert math.isfinite(c.omega_est) and math.isfinite(c.p_demand_dot)


def test_wrong_rate_is_refused_before_anything_runs(plant):
    with pytest.raises(ControllerError, match="sample_time_s"):
        build_cascade(plant, ControlSettings(), 1.0 / 250.0)
    build_cascade(plant, ControlSettings(controller=C250), 1.0 / 250.0)


def test_feedforward_the_model_set_cannot_support(model_set, plant):
    bare = dataclasses.replace(model_set, static_map=None)
    with pytest.raises(ControllerError, match="static pressure-angle map"):
        build_cascade(plant, ControlSettings(feedforward="scheduled"), 1e-3, model_set=bare)
    with pytest.raises(ControllerError) as ei:
        build_cascade(plant, ControlSettings(feedforward="scheduled", model_set="nope.yaml"), 1e-3)
    assert "nope.yaml" in str(ei.value) and "file not found" in str(ei.value)
    with pytest.raises(ConfigError, match="file not found"):
        build_cascade(plant, ControlSettings(controller="config/controllers/none.yaml"), 1e-3)


def test_cascade_takes_loaded_objects_and_reads_no_file(plant, model_set):
    from pam_rt.files.controller import load_controller_file

    cf = load_controller_file(REPO_ROOT / "config" / "controllers" / "paper_M8_1000hz.yaml")
    nowhere = ControlSettings(feedforward="scheduled", controller="nowhere/c.yaml",
                              model_set="nowhere/ms.yaml")
    c = Cascade(plant, nowhere, 1e-3, controller=cf, model_set=model_set)
    assert c.controller_file is cf and c.model_set is model_set
    with pytest.raises(ControllerError, match="nowhere/c.yaml: outer 'hinf' needs its"):
        Cascade(plant, nowhere, 1e-3, model_set=model_set)
    with pytest.raises(ControllerError, match="nowhere/ms.yaml"):  # scheduled needs the set
        Cascade(plant, nowhere, 1e-3, controller=cf)


def test_demand_is_clamped_and_flagged(plant):
    s = ControlSettings(pressure_max_bar=1.5)
    c = build_cascade(plant, s, 1e-3)
    c.reset(0.3, 0.6)
    for _ in range(3000):
        c.step(1.4, 0.0, 0.0, 0.3, 0.6, 1e-3)  # the arm is "blocked" far below the target
    assert c.saturated and c.p_demand == 1.5
    assert c.p_demand_dot == 0.0
    assert c.u_valve > 5.5  # the inner loop fills towards 1.5 bar from 0.6 bar


def test_state_vector_and_no_allocation_per_tick(plant):
    import tracemalloc

    c = build_cascade(plant, ControlSettings(feedforward="scheduled"), 1e-3)
    c.reset(0.5, 0.9)
    out = np.zeros(STATE_VECTOR_LEN)
    n = c.state_vector(out)
    assert n == 6  # Ks (3) + W1 + velocity filter (2)
    assert np.all(np.isnan(out[n:]))
    assert out[4] == pytest.approx(0.5)  # filter angle state
    pid = build_cascade(plant, ControlSettings(outer="pid"), 1e-3)
    pid.reset(0.5, 0.9)
    assert pid.state_vector(out) == 4
    for k in range(200):
        c.step(0.5, 0.0, 0.0, 0.5 + 1e-4 * k, 0.9, 1e-3)
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    for k in range(5000):
        c.step(0.5 + 1e-5 * k, 0.01, 0.0, 0.5, 0.9 + 1e-5 * k, 1e-3)
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in snap1.compare_to(snap0, "filename") if s.size_diff > 0)
    assert grown < 4096


def test_the_shipped_cascade_allocates_nothing_per_tick(plant, sim_settings):
    """config/sim.yaml's cascade: the hysteresis compensation and the active damping are
    on, and the tick still allocates nothing (a motion that moves the Dahl element)."""
    import tracemalloc

    from pam_rt.analysis.runconfig import control_for_rate

    ctl = control_for_rate(sim_settings.control, 1000.0)
    assert ctl.feedforward_hysteresis and ctl.damping_bar_s_per_rad > 0.0
    c = build_cascade(plant, ctl, 1e-3)
    c.reset(0.5, 0.9)
    for k in range(200):
        c.step(0.5 + 1e-4 * k, 0.1, 0.0, 0.5, 0.9, 1e-3)
    assert c.ff.hysteresis.f_h != 0.0
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    for k in range(5000):
        c.step(0.52 - 1e-5 * k, -0.01, 0.0, 0.52, 0.9 + 1e-5 * k, 1e-3)
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in snap1.compare_to(snap0, "filename") if s.size_diff > 0)
    assert grown < 4096


@pytest.mark.parametrize("outer", ["hinf", "pid"])
def test_pack_states_writes_what_state_vector_fills(plant, outer):
    c = build_cascade(plant, ControlSettings(outer=outer, feedforward="scheduled"), 1e-3)
    c.reset(0.4, 0.8)
    for k in range(300):
        c.step(0.5, 0.01, 0.0, 0.4 + 2e-4 * k, 0.8 + 1e-3 * k, 1e-3)
    want = np.full(STATE_VECTOR_LEN, np.nan)
    n = c.state_vector(want)
    buf = bytearray(8 * (STATE_VECTOR_LEN + 2))  # an offset, and a guard word after
    got = np.frombuffer(buf, np.float64)
    got[:] = np.nan
    c.pack_states(memoryview(buf), 8)
    assert np.array_equal(got[1:1 + n], want[:n]) and np.all(np.isfinite(want[:n]))
    assert np.all(np.isnan(got[1 + n:]))  # nothing written past its entries


@pytest.mark.parametrize("p_bar", [0.9, 0.1])
@pytest.mark.parametrize("outer", ["hinf", "pid"])
def test_active_damping_lowers_the_demand_by_kv_times_the_velocity_error(plant, outer, p_bar):
    """Two cascades fed the same samples: the damped one's feedforward (the demand's
    part ahead of the clamp) is lower by exactly kv (omega_est - r'), faded linearly
    below damping_fade_bar (0.2 bar) towards atmosphere, and so is its demand; the PID
    outer loop is left alone (its derivative gain is its own velocity term)."""
    kv = 0.03
    plain = build_cascade(plant, ControlSettings(outer=outer, feedforward="scheduled"), 1e-3)
    damped = build_cascade(plant, ControlSettings(outer=outer, feedforward="scheduled",
                                                  damping_bar_s_per_rad=kv), 1e-3)
    for c in (plain, damped):
        c.reset(0.5, p_bar)
    rd = 0.2
    for k in range(300):  # the arm runs ahead of a slow reference
        th = 0.5 + 0.3e-3 * k
        r = 0.5 + rd * 1e-3 * k
        plain.step(r, rd, 0.0, th, p_bar, 1e-3)
        damped.step(r, rd, 0.0, th, p_bar, 1e-3)
    assert damped.omega_est == pytest.approx(plain.omega_est, abs=1e-12)
    assert damped.omega_est > rd + 0.08  # the estimate has caught up with the 0.3 rad/s
    if outer == "pid":
        assert damped.u_ff == plain.u_ff and damped.p_demand == plain.p_demand
        return
    kv_eff = kv * min(1.0, p_bar / 0.2)
    assert damped.u_ff - plain.u_ff == pytest.approx(-kv_eff * (damped.omega_est - rd),
                                                     rel=1e-9)
    if not (plain.saturated or damped.saturated):
        assert damped.p_demand < plain.p_demand - 0.5 * kv_eff * (damped.omega_est - rd)


@pytest.mark.slow  # two 9 s runs in lockstep at 250 Hz: about 3 s of CPU
def test_shipped_inner_loop_is_damped_enough_not_to_ring_with_the_arm(plant, sim_settings):
    """A descent onto 0.248 rad with a strong, low-friction muscle and a small valve (the
    ±20 % corner where the arm's mode is fastest and least damped): the shipped inner
    gains (Kp 80, 1/Ti 40: damping ratio 0.71) settle, where the earlier pair (Kp 40,
    1/Ti 80: 0.35, resonant at 9 Hz) rings with the arm against the fast outer loop."""
    from pam_rt.analysis.runconfig import control_for_rate
    from pam_rt.analysis.simrun import run_sim
    from pam_rt.files.trajectory import StepSpec, TrajectorySpec
    from pam_rt.model.perturb import Perturb

    ctl = control_for_rate(sim_settings.control, 250.0)
    kp, ki = ctl.pressure_gain_per_s, ctl.pressure_integral_per_s
    assert kp / (2.0 * math.sqrt(kp * ki)) > 0.6
    spec = TrajectorySpec(name="descent", kind="steps", start=1.255, dwell_s=1.5,
                          transition_s=2.0, steps=(StepSpec(0.248, 3.0, 2.37),),
                          lead_in_s=2.0, description="strong-corner descent")
    corner = Perturb(force_scale=1.2, friction_scale=0.8, valve_area_scale=0.8)

    def ss(c):
        m = run_sim(spec, plant, c, 250.0, seed=0, perturb=corner).metrics()
        return max(m["steady_state_rel_error"]), m["max_overshoot"]

    ss_new, ov_new = ss(ctl)
    ss_old, ov_old = ss(dataclasses.replace(ctl, pressure_gain_per_s=40.0,
                                            pressure_integral_per_s=80.0))
    print(f"shipped: ss {ss_new:.4f}, overshoot {ov_new:.4f}; "
          f"Kp 40 / Ki 80: ss {ss_old:.4f}, overshoot {ov_old:.4f}")
    assert ss_new < 0.005 and ov_new < 0.01
    assert ss_old > 0.02
