"""The control process as a real subprocess, with the twin in its own process."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from pam_rt.config import dump, to_mapping
from pam_rt.runtime.shm import TELEMETRY_DTYPE, AckCode, Cmd, ShmSet
from pam_rt.runtime.supervisor import Fault, State
from pam_rt.twin import process as twin_process
from tests.helpers import READY_TIMEOUT_S, wait_until
from tests.rt_helpers import fifo_allowed


@pytest.fixture
def safe_v(plant) -> float:
    return plant.valve.safe_voltage_V


@pytest.fixture
def rig(shm_prefix, start_twin, sim_config, sim_settings):
    """Shared memory + twin process + an observer connection to the twin."""
    shm = ShmSet.create(shm_prefix, dataclasses.replace(sim_settings.loop, ring_capacity=8192))
    procs = []
    try:
        _, observer = start_twin(shm_prefix)

        def start_control(config=sim_config):
            p = subprocess.Popen([sys.executable, "-m", "pam_rt.runtime.controlproc",
                                  "--config", str(config), "--shm-prefix", shm_prefix])
            procs.append(p)
            # a control process's start-up, CPU-starved on a loaded host (as in a daemon)
            wait_until(lambda: shm.status.read().get("pid") == p.pid, "the loop to start",
                       READY_TIMEOUT_S)
            return p

        buf = np.empty(4096, TELEMETRY_DTYPE)

        def drain():
            while shm.ring.read_into(buf):
                pass

        yield shm, observer, start_control, drain
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        shm.close()


def hold_and_wait_controlling(shm, observer, safe_v, angle=0.4):
    seq = shm.mailbox.post(Cmd.HOLD, [angle])
    assert shm.mailbox.wait_ack(seq, 30.0)[0] == AckCode.OK
    wait_until(lambda: abs(observer.commanded_voltage() - safe_v) > 0.05,
               "the loop to drive the valve")
    assert shm.status.read()["state"] == State.HOLD


def test_sigterm_exits_0_with_the_safe_voltage_last(rig, safe_v):
    shm, observer, start_control, drain = rig
    p = start_control()
    assert observer.commanded_voltage() == pytest.approx(safe_v)  # safe at start-up
    hold_and_wait_controlling(shm, observer, safe_v)
    drain()
    p.send_signal(signal.SIGTERM)
    assert p.wait(30) == 0
    assert observer.commanded_voltage() == pytest.approx(safe_v)
    assert observer.valve_voltage() == pytest.approx(safe_v)
    st = shm.status.read()  # the last status says the loop let go of the valve
    assert st["state"] == State.IDLE and st["u"] == pytest.approx(safe_v)


def test_kill_9_twin_keeps_the_last_voltage_until_someone_writes_safe(rig, safe_v, sim_config):
    shm, observer, start_control, drain = rig
    p = start_control()
    hold_and_wait_controlling(shm, observer, safe_v)
    p.send_signal(signal.SIGKILL)
    p.wait(30)
    last = observer.commanded_voltage()
    assert last != pytest.approx(safe_v)
    t0 = observer.plant_state()["t"]
    wait_until(lambda: observer.plant_state()["t"] >= t0 + 0.3, "0.3 s of plant time")
    # like the NI 9269: the output holds the dead loop's last command
    assert observer.valve_voltage() == pytest.approx(last)
    assert observer.plant_state()["running"]
    # the manager's fallback connection
    fallback = twin_process.attach_remote(sim_config, shm.prefix, timeout_s=30)
    assert fallback.write_safe()
    wait_until(lambda: observer.valve_voltage() == pytest.approx(safe_v), "the safe voltage")
    fallback.close()


def test_shutdown_command_and_virtual_clock_process(rig, tmp_path, sim_settings, safe_v):
    shm, observer, start_control, drain = rig
    data = to_mapping(sim_settings)
    data["hal"]["sim"]["clock"] = "virtual"
    data["loop"]["virtual_speed"] = 0.0  # flat out, throttled only by the ring
    cfg = tmp_path / "virtual.yaml"
    dump(data, cfg)
    p = start_control(cfg)
    seq = shm.mailbox.post(Cmd.HOLD, [0.3])
    assert shm.mailbox.wait_ack(seq, 30.0)[0] == AckCode.OK

    def drained_past(t_s: float) -> bool:
        drain()
        return shm.status.read()["t"] >= t_s

    wait_until(lambda: drained_past(2.0), "2 s of virtual time")
    policy = os.sched_getscheduler(p.pid)
    assert shm.ring.overflows == 0  # back-pressure instead of losing records
    st = shm.status.read()  # virtual time and the loop's own wall clock, one record
    t_before, wall = st["t"], st["wall_updated"] - st["wall_started"]
    seq = shm.mailbox.post(Cmd.SHUTDOWN)
    assert shm.mailbox.wait_ack(seq, 30.0)[0] == AckCode.OK
    drain()
    assert p.wait(30) == 0
    assert t_before > wall  # virtual time ran faster than the wall clock
    # the virtual-clock process drove its own in-process twin, not the twin process
    assert observer.commanded_voltage() == pytest.approx(safe_v)
    # flat out it never sleeps: no FIFO (it would starve its CPU), and the status says so
    assert policy == os.SCHED_OTHER
    assert st["rt_degraded"] == 0 and "not applied" in st["rt_reasons"]
    assert "flat out" in st["rt_reasons"]


@pytest.mark.skipif(not fifo_allowed(), reason="SCHED_FIFO not allowed here")
def test_a_paced_virtual_clock_loop_gets_its_rt_priority(rig, tmp_path, sim_settings):
    """Paced (loop.virtual_speed 1.0: the demo's default) the loop sleeps between ticks,
    so it takes rt.priority as on the rig: a CPU hog can no longer stretch its wall time."""
    shm, _, start_control, drain = rig
    data = to_mapping(sim_settings)
    data["hal"]["sim"]["clock"] = "virtual"
    data["loop"]["virtual_speed"] = 1.0
    cfg = tmp_path / "paced.yaml"
    dump(data, cfg)
    p = start_control(cfg)
    wait_until(lambda: shm.status.read()["t"] > 0.0 and not drain(), "the loop to tick")
    assert os.sched_getscheduler(p.pid) == os.SCHED_FIFO
    assert os.sched_getparam(p.pid).sched_priority == sim_settings.rt.priority
    st = shm.status.read()
    assert st["rt_degraded"] == 0 and st["rt_reasons"] == ""
    p.send_signal(signal.SIGTERM)
    drain()
    assert p.wait(30) == 0


def test_a_controller_that_does_not_fit_refuses_to_start_with_safe_output(
        rig, tmp_path, sim_settings, safe_v):
    shm, observer, _, _ = rig
    observer.write(6.0)  # something not safe on the valve before the control process
    data = to_mapping(sim_settings)
    data["loop"]["rate_hz"] = 500.0  # the controller was designed for 1 kHz
    cfg = tmp_path / "bad.yaml"
    dump(data, cfg)
    p = subprocess.Popen([sys.executable, "-m", "pam_rt.runtime.controlproc", "--config",
                          str(cfg), "--shm-prefix", shm.prefix], stderr=subprocess.PIPE)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 1
    assert b"cannot start" in err
    assert observer.commanded_voltage() == pytest.approx(safe_v)  # safe at start-up anyway
    st = shm.status.read()
    assert st["state"] == State.FAULT and st["fault"] == Fault.STARTUP
    assert "cannot start" in st["fault_reason"] and st["pid"] == p.pid
