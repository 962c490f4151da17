"""Actuation and stale-input watches, and the supervisor's RECOVERING state (pure logic)."""

from __future__ import annotations

import math

from pam_rt.runtime.plant_watch import (
    CAUSE_NO_FILL,
    CAUSE_NO_VENT,
    CAUSE_NONE,
    CAUSE_SUPPLY_LOSS,
    ActuationWatch,
    StaleWatch,
)

DT = 0.001


def watch():
    return ActuationWatch(5.0, True, deflection_V=1.5, error_bar=0.5, response_bar=0.1,
                          time_s=0.3)


def feed(w, n, u, p_d, p_of_k, t0=0.0):
    """n ticks; returns (tick, cause) of the first trip or (None, 0)."""
    for k in range(n):
        c = w.update(t0 + k * DT, u, p_d, p_of_k(k))
        if c:
            return k, c
    return None, CAUSE_NONE


def test_filling_with_the_pressure_falling_is_supply_loss_after_the_window():
    k, c = feed(watch(), 2000, 10.0, 3.0, lambda k: max(1.0 - 0.002 * k, 0.0))
    assert c == CAUSE_SUPPLY_LOSS and 300 <= k <= 302


def test_filling_with_the_pressure_flat_is_a_stuck_valve_or_leak():
    _, c = feed(watch(), 2000, 9.0, 3.0, lambda k: 1.0)
    assert c == CAUSE_NO_FILL


def test_venting_with_the_pressure_flat_is_a_stuck_valve():
    _, c = feed(watch(), 2000, 0.0, 0.0, lambda k: 2.0)
    assert c == CAUSE_NO_VENT


def test_a_plant_that_answers_never_trips_even_slowly():
    # rising 0.1 bar every 0.25 s (a weak but working supply) restarts the window
    _, c = feed(watch(), 5000, 10.0, 3.0, lambda k: 0.5 + 0.0004 * k)
    assert c == CAUSE_NONE


def test_small_error_or_small_deflection_is_no_episode():
    assert feed(watch(), 2000, 10.0, 1.4, lambda k: 1.0)[1] == CAUSE_NONE  # error 0.4 bar
    assert feed(watch(), 2000, 6.4, 3.0, lambda k: 1.0)[1] == CAUSE_NONE  # 1.4 V deflection


def test_an_interrupted_episode_starts_over():
    w = watch()
    assert feed(w, 250, 10.0, 3.0, lambda k: 1.0)[1] == CAUSE_NONE
    w.update(0.25, 5.0, 3.0, 1.0)  # the command leaves the fill end: episode over
    assert feed(w, 250, 10.0, 3.0, lambda k: 1.0, t0=0.251)[1] == CAUSE_NONE


def test_fill_side_below_mirrors_the_command():
    w = ActuationWatch(5.0, False, 1.5, 0.5, 0.1, 0.3)
    assert feed(w, 2000, 0.0, 3.0, lambda k: 1.0)[1] == CAUSE_NO_FILL


def test_stale_watch_needs_both_channels_repeating_longer_than_the_window():
    s = StaleWatch(0.02)
    assert not any(s.update(k * DT, 1.0, 2.0) for k in range(21))  # 20 ms: not yet
    assert s.update(0.021, 1.0, 2.0)
    s = StaleWatch(0.02)
    # one channel moving is enough
    assert not any(s.update(k * DT, 1.0, 2.0 + (k % 2) * 1e-4) for k in range(100))
    s.reset()
    assert not s.update(0.0, math.nan, math.nan) and not s.update(1.0, math.nan, math.nan)


def test_stale_watch_forgives_a_sample_read_again_across_a_stall():
    """The tick after a 35 ms tick runs at once (skip policy): 35 ms later in loop time, a
    few us in wall time, it may read the same sample. A frozen one repeats every tick."""
    from pam_rt.runtime.plant_watch import STALE_MIN_REPEATS

    s = StaleWatch(0.02)
    assert not s.update(6.074, 1.035, 2.167)
    assert not s.update(6.109, 1.035, 2.167)  # one repeat across the stall
    assert not s.update(6.110, 1.036, 2.167)  # and then the samples move on
    s = StaleWatch(0.02)  # frozen across the same stall: caught at the third repeat
    hits = [s.update(t, 1.0, 2.0) for t in (6.074, 6.109, 6.110, 6.111)]
    assert hits == [False] + [k >= STALE_MIN_REPEATS for k in range(1, 4)]


# ---------------------------------------------------------------- the supervisor's use
from pam_rt.calibration import SensorCalibration  # noqa: E402
from pam_rt.model.params import load_plant  # noqa: E402
from pam_rt.runtime.supervisor import Fault, State, Supervisor  # noqa: E402
from pam_rt.settings import LoopSettings, SafetySettings  # noqa: E402
from tests.paths import REPO_ROOT  # noqa: E402

CAL = SensorCalibration.from_params(load_plant(REPO_ROOT / "calibration").sensors)
VP, VA = CAL.pressure_volts(1.0), CAL.angle_volts(0.6)


def sup_at(theta):
    s = Supervisor(SafetySettings(recovery_timeout_s=1.0), LoopSettings(), CAL)
    s.update(0.0, VP, CAL.angle_volts(theta), theta, 1.0, False)
    return s


def test_reset_above_the_soft_limit_recovers_then_idles_and_commands_wait():
    s = sup_at(1.5)
    s.fault(Fault.HAL, "x")
    ok, msg = s.command_reset(1.5)
    assert ok and s.state == State.RECOVERING and "RECOVERING" in msg
    assert not s.command_hold(0.01, 1.5, 0.6)[0] and not s.command_start(0.01, 1.5, None)[0]
    assert s.command_abort()[0] and s.state == State.RECOVERING  # output already safe
    s.update(0.1, VP, VA, 1.6, 1.0, False)  # past max + margin: not charged while venting
    assert s.state == State.RECOVERING and not s.closed_loop
    s.update(0.2, VP, VA, 1.44, 1.0, False)
    assert s.state == State.IDLE


def test_recovery_that_does_not_come_back_latches_with_what_to_do():
    s = sup_at(1.57)
    s.fault(Fault.ANGLE_LIMIT, "x")
    s.command_reset(1.57)
    for k in range(30):
        s.update(0.1 * k, VP, VA, 1.57, 1.0, False)
    assert s.state == State.FAULT and "by hand" in s.fault_reason


def test_reset_inside_the_limits_is_plain_idle():
    s = sup_at(0.6)
    s.fault(Fault.HAL, "x")
    assert s.command_reset(0.6)[0] and s.state == State.IDLE


def test_supervisor_latches_actuation_and_stale_input_with_reasons():
    s = sup_at(0.6)
    s.command_hold(0.0, 0.6)
    for k in range(400):
        s.update(k * DT, VP + 1e-4 * (k % 3), VA, 0.6, 1.0, False)
        s.check_actuation(k * DT, 10.0, 3.0, 1.0)
    assert s.fault_code == Fault.ACTUATION and "stuck valve or a leak" in s.fault_reason
    s = sup_at(0.6)
    for k in range(30):
        s.check_inputs(k * DT, VP, VA)
    assert s.fault_code == Fault.STALE_INPUT and "0.02 s" in s.fault_reason


def test_the_window_counts_from_when_the_command_left_the_dead_band():
    """A stuck valve while the demand moves away: the command leaves the dead band with a
    small error that grows; the fault comes as soon as the error passes its threshold,
    the window having run since the command left the band (not from the error)."""
    w = ActuationWatch(5.0, True, deflection_V=0.3, error_bar=0.15, response_bar=0.1,
                       time_s=0.2)
    # the error grows 0.5 bar/s from 0 with the command out of the band
    k, c = feed(w, 2000, 5.5, 0.0, lambda k: -0.0005 * k)
    assert c == CAUSE_SUPPLY_LOSS and k == 301  # the first tick with error > 0.15 bar
    # the error passes its threshold before the window is over: the window decides
    w = ActuationWatch(5.0, True, deflection_V=0.3, error_bar=0.15, response_bar=0.1,
                       time_s=0.2)
    k, c = feed(w, 2000, 5.5, 0.0, lambda k: -0.16 - 0.0001 * k)
    assert c == CAUSE_NO_FILL and k == 200
    # the command in the dead band: no episode, however large the error
    assert feed(w, 2000, 5.2, 3.0, lambda k: 1.0)[1] == CAUSE_NONE
