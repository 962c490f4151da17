"""Feedforward: nominal model inverse, scheduled static map + local model, its derivative."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pam_rt.control.errors import ControllerError
from pam_rt.control.feedforward import (
    NominalFeedforward,
    ScheduledFeedforward,
    make_feedforward,
)
from pam_rt.files.model_set import midrange


def test_nominal_is_the_model_inverse(model_set):
    ff = NominalFeedforward(0.003, 0.045, 2.5)
    assert ff.eval(0.8, 0.5, -2.0, 1e-3) == pytest.approx(0.003 * -2.0 + 0.045 * 0.5 + 2.5 * 0.8)
    assert ff.u_ff_dot == pytest.approx(0.045 * -2.0 + 2.5 * 0.5)
    mid = midrange(model_set)
    j, c, k = mid.j, mid.c, mid.k
    assert (j, c, k) == pytest.approx((0.00295, 0.04445, 2.56375))
    # The model set states its nominal (the paper's rounded k); without one: midrange.
    assert make_feedforward("nominal", model_set=model_set).k == pytest.approx(2.5638)
    bare = dataclasses.replace(model_set, nominal=None)
    assert make_feedforward("nominal", model_set=bare).k == pytest.approx(2.56375)
    assert make_feedforward("none").eval(1.0, 1.0, 1.0, 1e-3) == 0.0


def test_scheduled_passes_through_the_static_map_and_interpolates_the_models(model_set):
    ff = ScheduledFeedforward(model_set)
    sm = model_set.static_map
    for th, p in zip(sm.theta, sm.p_bar, strict=True):
        assert ff.eval(th, 0.0, 0.0, 1e-3) == pytest.approx(p, abs=1e-12)
    # Monotone map -> monotone feedforward at rest (PCHIP does not overshoot).
    ths = np.linspace(0.0, 1.6, 400)
    ps = np.array([ff.static(t)[0] for t in ths])
    assert np.all(np.diff(ps) >= -1e-12)
    # At a model's range centre the local j, c are that model's.
    m = model_set.models[4]
    mid = 0.5 * (m.theta[0] + m.theta[1])
    assert ff.local(mid) == pytest.approx((m.j, m.c))
    ps_mid = ff.static(mid)[0]
    assert ff.eval(mid, 0.4, 3.0, 1e-3) == pytest.approx(ps_mid + m.j * 3.0 + m.c * 0.4)


def test_scheduled_derivative_matches_the_trajectory_chain_rule(model_set):
    ff = ScheduledFeedforward(model_set)
    # r(t) = 0.7 + 0.3 sin t: d/dt p_ff = p_static'(r) r' + c(r) r'' (+ the r''' and
    # dj/dr, dc/dr terms that the docstring leaves out: small).
    t = np.linspace(0.0, 6.0, 6001)
    r, rd, rdd = 0.7 + 0.3 * np.sin(t), 0.3 * np.cos(t), -0.3 * np.sin(t)
    p = np.empty_like(t)
    pdot = np.empty_like(t)
    for i in range(t.size):
        p[i] = ff.eval(r[i], rd[i], rdd[i], 1e-3)
        pdot[i] = ff.u_ff_dot
    num = np.gradient(p, t)
    assert np.max(np.abs(num - pdot)) < 0.02 * np.max(np.abs(num))


def test_scheduled_without_static_map_is_a_clear_error(model_set):
    bare = dataclasses.replace(model_set, static_map=None)
    with pytest.raises(ControllerError, match="static pressure-angle map"):
        make_feedforward("scheduled", model_set=bare, source="ms.yaml")
    with pytest.raises(ControllerError, match="needs a model set"):
        make_feedforward("scheduled")
    with pytest.raises(ControllerError, match="unknown feedforward"):
        make_feedforward("magic", model_set=model_set)


def test_hysteresis_compensation_sign_and_saturation(plant, model_set):
    from pam_rt.control.feedforward import HysteresisCompensation

    hc = HysteresisCompensation(plant, 1e-3)
    assert hc.step(0.7, 0.0, 1.0, 1e-3) == (0.0, 0.0)  # at rest from reset: nothing
    # Climbing (muscle shortening): the element takes tension away -> more pressure,
    # saturating at h (the twin's element at this contraction and pressure) over dF/dp.
    for _ in range(2000):
        dp, _ = hc.step(0.7, 0.5, 1.0, 1e-3)
    from pam_rt.model.mechanism import contraction_m
    from pam_rt.model.muscle import dahl_sigma_h

    kappa = 100.0 * contraction_m(0.7, plant.mechanism) / plant.muscle.nominal_length_m
    _, h = dahl_sigma_h(plant.muscle.hysteresis, kappa, 1.0)
    assert hc.f_h == pytest.approx(-h, rel=1e-3)
    assert dp > 0.0
    for _ in range(2000):  # descending: the sign flips
        dp, _ = hc.step(0.7, -0.5, 1.0, 1e-3)
    assert dp < 0.0 and hc.f_h > 0.0
    hc.reset()
    assert hc.f_h == 0.0
    ff = make_feedforward("scheduled", model_set=model_set,
                          hysteresis=HysteresisCompensation(plant, 1e-3))
    plain = make_feedforward("scheduled", model_set=model_set)
    for _ in range(500):
        a = ff.eval(0.7, 0.5, 0.0, 1e-3)
        b = plain.eval(0.7, 0.5, 0.0, 1e-3)
    assert a > b
    with pytest.raises(ControllerError, match="needs feedforward 'scheduled'"):
        make_feedforward("nominal", model_set=model_set,
                         hysteresis=HysteresisCompensation(plant, 1e-3))


@pytest.mark.parametrize("n", [2, 10, 100, 250])
def test_hysteresis_one_step_of_n_periods_equals_n_steps(plant, n):
    """Over a gap with the reference held the Dahl element's Euler steps compose in
    closed form: one step of n T equals n steps of T (to rounding: q^n against n
    multiplications, 1e-9 N)."""
    from pam_rt.control.feedforward import HysteresisCompensation

    gap, ref = HysteresisCompensation(plant, 1e-3), HysteresisCompensation(plant, 1e-3)
    for h in (gap, ref):
        for _ in range(50):
            h.step(0.7, 0.5, 1.0, 1e-3)  # climbing: F_h heads for -h
    for _ in range(n):
        want = ref.step(0.7, -0.4, 1.2, 1e-3)  # then descending
    got = gap.step(0.7, -0.4, 1.2, n * 1e-3)
    assert gap.f_h == pytest.approx(ref.f_h, abs=1e-9)
    assert got[0] == pytest.approx(want[0], abs=1e-9)
    one = HysteresisCompensation(plant, 1e-3)
    for _ in range(50):
        one.step(0.7, 0.5, 1.0, 1e-3)
    one.step(0.7, -0.4, 1.2, 1e-3)
    assert abs(one.f_h - ref.f_h) > 0.01 * (n - 1) / n  # one period is not the gap


def test_hysteresis_gain_scales_the_compensation_and_not_the_element(plant):
    """``feedforward_hysteresis_gain`` g cancels the fraction g of the modelled force: the
    element itself (F_h) evolves as at full gain, the pressure and its rate are g times
    the full ones; a gain outside 0..1.5 is refused."""
    from pam_rt.control.feedforward import HysteresisCompensation

    full, half = HysteresisCompensation(plant, 1e-3), HysteresisCompensation(plant, 1e-3, 0.5)
    off = HysteresisCompensation(plant, 1e-3, 0.0)
    for rd in [0.5] * 300 + [-0.4] * 30:  # a climb, then the start of a descent
        a, ad = full.step(0.9, rd, 1.3, 1e-3)
        b, bd = half.step(0.9, rd, 1.3, 1e-3)
        c, _ = off.step(0.9, rd, 1.3, 1e-3)
    assert half.f_h == full.f_h and full.f_h != 0.0
    assert b == pytest.approx(0.5 * a, rel=1e-12) and bd == pytest.approx(0.5 * ad, rel=1e-12)
    assert abs(a) > 1e-3 and c == 0.0
    for bad in (-0.1, 1.6):
        with pytest.raises(ValueError, match="gain"):
            HysteresisCompensation(plant, 1e-3, bad)
