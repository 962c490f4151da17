"""WAITING_FOR_DEVICE on the DAQmx backend (nidaqmx 1.7.0 over the fake interpreter):
the control process's start-up open retry, and ``reset`` after a device loss re-opening
the device within ``hal.daqmx.reset_retry_s`` while the loop keeps its period.

Retries run on a virtual clock (the HAL's ``_mono``/``_sleep``, the loop's clock), so a
60 s window costs no wall time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pam_rt.hal.daqmx import DaqmxHal
from pam_rt.runtime import controlproc
from pam_rt.runtime.control_loop import EXIT_OK, EXIT_STARTUP, StopRequest
from pam_rt.runtime.lockstep import run_lockstep
from pam_rt.runtime.loop import VirtualClock
from pam_rt.runtime.shm import AckCode, Cmd
from pam_rt.runtime.supervisor import Fault, State
from pam_rt.runtime.telemetry import FLAG_OVERRUN
from tests.fake_interpreter import FakeAi, daqmx_interpreter, fail_with
from tests.helpers import script
from tests.hil import test_controlproc_daqmx as base

ABSENT = -200220  # INVALID_DEVICE_ID: the chassis is not (yet) in the system
LOST = -50800  # PAL_BUS_RESET_OCCURRED

#: The device-lost tests' fixtures: a shared-memory set, transducer volts at 0.6 rad.
shm = base.shm
healthy_v = base.healthy_v


def _absent_for(interp, attempts: int | None):
    """``create_task`` fails with ABSENT ``attempts`` times (None: always), then works."""
    absent = fail_with(ABSENT)
    n = {"calls": 0, "tasks": 0}

    def create_task(name):
        n["calls"] += 1
        if attempts is None or n["calls"] <= attempts:
            absent()
        n["tasks"] += 1
        return (f"task{n['tasks']}", True)

    interp.create_task.side_effect = create_task
    return n


# --------------------------------------------------------------------------- start-up


def _run_control_process(monkeypatch, rig_config, shm, on_sleep):
    """controlproc.main in this process on the rig configuration; the HAL's retry on a
    virtual clock, ``on_sleep(clock)`` at each retry pause."""
    clock = VirtualClock(1000.0)
    real_build = controlproc.build_hal

    def build(settings, plant, prefix=None):
        hal = real_build(settings, plant, prefix)
        hal._mono = clock.now

        def sleep(s):
            clock.advance(s)
            on_sleep(clock)

        hal._sleep = sleep
        return hal

    monkeypatch.setattr(controlproc, "build_hal", build)
    return controlproc.main(["--config", str(rig_config), "--shm-prefix", shm.prefix,
                             "--no-rt", "--attach-timeout", "2"])


def test_startup_shows_waiting_for_device_then_runs_when_the_chassis_appears(
        monkeypatch, rig_config, shm, healthy_v, capsys):
    seen = []

    def on_sleep(clock):
        st = shm.status.read(percentiles=False)
        seen.append((st["state"], st["fault"], st["fault_reason"]))
        # the loop ends after its first tick; monkeypatch puts the flag back after the
        # test (a set flag left behind ends every later loop of this worker at once)
        monkeypatch.setattr(StopRequest, "requested", True)

    with daqmx_interpreter(FakeAi(healthy_v)) as interp:
        calls = _absent_for(interp, 30)  # 30 retries: 1.5 s at retry_interval_s
        rc = _run_control_process(monkeypatch, rig_config, shm, on_sleep)
    assert rc == EXIT_OK and calls["tasks"] == 2
    assert len(seen) == 30
    assert all(s == (State.WAITING_FOR_DEVICE, Fault.NONE, seen[0][2]) for s in seen)
    assert "cDAQ1" in seen[0][2] and "open_retry_s" in seen[0][2] and str(ABSENT) in seen[0][2]
    st = shm.status.read(percentiles=False)
    assert st["state"] == State.IDLE and st["tick"] >= 0
    err = capsys.readouterr().err
    assert err.count("waiting up to 60 s") == 1  # said once, not per retry


def test_startup_gives_up_after_open_retry_s_with_one_line_naming_the_device(
        monkeypatch, rig_config, shm, capsys):
    seen = []
    with daqmx_interpreter(FakeAi()) as interp:
        _absent_for(interp, None)
        rc = _run_control_process(monkeypatch, rig_config, shm,
                                  lambda clock: seen.append(clock.now()))
    assert rc == EXIT_STARTUP
    assert 59.0 <= seen[-1] - 1000.0 <= 60.1  # the whole window, on the virtual clock
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "cannot start" in ln]
    assert len(lines) == 1
    assert "cDAQ1 not available after 60 s" in lines[0] and str(ABSENT) in lines[0]
    st = shm.status.read(percentiles=False)
    assert st["state"] == State.FAULT and st["fault"] == Fault.STARTUP
    assert "cDAQ1 not available" in st["fault_reason"]


# --------------------------------------------------------------------------- reset


def _lost_then_reset(rig_settings, plant, shm, healthy_v, back_after: int | None, n: int,
                     t_hold: float):
    """Hold, lose the device at 0.5 s, RESET at 1 s; ``back_after`` open attempts fail
    (None: all), then hold again at ``t_hold`` s. Returns (loop, records, what was
    seen: the RESET's seq, time and ack, the last HOLD's seq and ack)."""
    rate = rig_settings.loop.rate_hz
    ai = FakeAi(healthy_v)
    out = {}

    with daqmx_interpreter(ai) as interp:
        hal = DaqmxHal(rig_settings.hal.daqmx, plant.valve)

        def clock(lp):
            hal._mono = lp.clock.now

        def lose(lp):
            ai.fail_at[ai.reads] = LOST

        def reset(lp):
            _absent_for(interp, back_after)
            out["seq"] = shm.mailbox.post(Cmd.RESET, [])
            out["t_reset"] = lp.clock.now()

        def watch(lp):
            ack = shm.mailbox.read_ack()
            if "ack" not in out and ack is not None and ack[0] == out.get("seq"):
                out["ack"] = (ack[1], ack[2], lp.clock.now())

        def hold(lp):
            out["hold_seq"] = shm.mailbox.post(Cmd.HOLD, [float("nan")])

        actions = {1: clock, 3: hold, int(0.5 * rate): lose, int(1.0 * rate): reset,
                   int(t_hold * rate): hold}

        def on_tick(lp):
            script(actions)(lp)
            watch(lp)

        loop = run_lockstep(rig_settings, n, plant=plant, hal=hal, shm=shm, on_tick=on_tick)
        rec = shm.ring.drain()
        out["hold_ack"] = shm.mailbox.read_ack()
    return loop, rec, out


def test_reset_after_a_device_loss_waits_for_the_device_keeping_the_period(
        rig_settings, plant, shm, healthy_v):
    rate = rig_settings.loop.rate_hz
    interval = rig_settings.hal.daqmx.retry_interval_s
    loop, rec, out = _lost_then_reset(rig_settings, plant, shm, healthy_v, 20,
                                      int(4.0 * rate), 3.0)
    assert loop.exit_code == EXIT_OK
    k_reset = int(1.0 * rate)
    waiting = rec[rec["state"] == State.WAITING_FOR_DEVICE]
    # waiting from the tick that took the RESET (its record precedes the mailbox poll),
    # for the 20 failed attempts, one per retry interval
    assert waiting["tick"][0] == k_reset + 2
    per_try = math.ceil(interval * rate)  # ticks between attempts (tried between ticks)
    assert waiting.size == pytest.approx(20 * per_try, abs=2)
    assert np.all(waiting["fault"] == Fault.DEVICE_LOST) and np.all(np.isnan(waiting["v_p"]))
    # the RESET is answered once decided: OK, the device re-opened
    code, msg, t_ack = out["ack"]
    assert code == AckCode.OK and "re-opened" in msg
    assert t_ack - out["t_reset"] == pytest.approx(20 * per_try / rate, abs=3 / rate)
    # the loop kept its period throughout: every slot a tick, none late
    after = rec[rec["tick"] > k_reset]
    assert np.allclose(np.diff(after["t"]), 1.0 / rate)
    assert not np.any(after["flags"] & FLAG_OVERRUN) and loop.stats.missed_slots == 0
    # then IDLE, and a hold works on the new tasks
    assert rec["state"][waiting["tick"][-1] + 1] == State.IDLE
    assert out["hold_ack"][0] == out["hold_seq"] and out["hold_ack"][1] == AckCode.OK
    assert rec["state"][-1] == State.HOLD and loop.sup.fault_code == Fault.NONE


def test_reset_gives_up_after_its_window_and_latches_device_lost_again(
        rig_settings, plant, shm, healthy_v):
    rate = rig_settings.loop.rate_hz
    window = rig_settings.hal.daqmx.reset_retry_s
    assert window == 5.0  # the shipped default
    loop, rec, out = _lost_then_reset(rig_settings, plant, shm, healthy_v, None,
                                      int((1.5 + window) * rate), 1.2 + window)
    code, msg, t_ack = out["ack"]
    assert code == AckCode.REJECTED and "FAULT" in msg and "not back within 5 s" in msg
    assert t_ack - out["t_reset"] == pytest.approx(window, abs=0.1)
    assert loop.sup.state == State.FAULT and loop.sup.fault_code == Fault.DEVICE_LOST
    assert loop.sup.fault_hal_code == ABSENT and "reset_retry_s" in loop.sup.fault_reason
    k_reset = int(1.0 * rate)
    after = rec[rec["tick"] > k_reset]
    assert np.allclose(np.diff(after["t"]), 1.0 / rate) and loop.stats.missed_slots == 0
    # a hold while faulted again is refused
    assert out["hold_ack"][0] == out["hold_seq"] and out["hold_ack"][1] == AckCode.REJECTED
