"""The twin process and RemoteSimHal: real time, fault injection, liveness, shutdown."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from pam_rt.hal.base import HalError, HalFault
from pam_rt.hal.sim_remote import TWIN_STALE_S
from pam_rt.twin import process as twin_process
from tests.helpers import wait_until
from tests.rt_helpers import fifo_allowed


@pytest.fixture
def twin(start_twin, shm_prefix):
    p, hal = start_twin(shm_prefix, stderr=subprocess.DEVNULL)
    return p, hal, shm_prefix


def _heartbeat(hal) -> int:
    return hal.plant_state()["heartbeat"]


def _twin_steps(hal, n: int = 3) -> None:
    """Until the twin's loop went round ``n`` more times (it has taken what was written)."""
    hb = _heartbeat(hal)
    wait_until(lambda: _heartbeat(hal) >= hb + n, f"{n} twin loop iterations")


def _stopped(pid: int) -> bool:
    """Whether the process is stopped (SIGSTOP has taken effect)."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0] in ("T", "t")


def test_runs_in_real_time_and_applies_the_command(twin, sim_settings):
    p, hal, _ = twin
    w0 = time.monotonic()
    s0 = hal.plant_state()
    s1 = wait_until(lambda: (s := hal.plant_state())["t"] - s0["t"] >= 0.5 and s,
                    "0.5 s of plant time")
    # real time: the plant never runs ahead of the wall clock (s0 may be one twin step
    # old, and one step advances the plant by at most max_advance_s)
    wall = time.monotonic() - w0
    assert s1["t"] - s0["t"] <= wall + sim_settings.hal.sim.max_advance_s
    assert s1["heartbeat"] - s0["heartbeat"] > 500  # inner loop at ~4 kHz
    hal.write(8.0)
    s2 = wait_until(lambda: (s := hal.plant_state())["u_applied"] == 8.0
                    and s["p_bar"] > s1["p_bar"] + 0.5 and s, "the valve to fill the muscle")
    out = np.zeros(2)
    hal.read(out)
    assert out[0] == pytest.approx(1.0 + 0.4 * s2["p_bar"], abs=0.05)  # sensors.yaml map


def _read(hal) -> np.ndarray:
    out = np.zeros(2)
    hal.read(out)
    return out


def test_fault_injection_through_shared_memory(twin):
    _, hal, _ = twin
    out = np.zeros(2)
    hal.inject("open_wire_angle", volts=9.5)
    wait_until(lambda: _read(hal)[1] == 9.5, "the open wire on the angle input")
    hal.clear_faults("open_wire_angle")
    wait_until(lambda: _read(hal)[1] < 5.2, "the angle input to read the joint again")
    hal.inject("read_error", count=2)
    for _ in range(2):
        with pytest.raises(HalFault) as ei:
            hal.read(out)
        assert ei.value.code == -201003
    hal.read(out)  # the count is used up
    hal.inject("write_error")
    assert not hal.write_safe()
    hal.clear_faults()
    assert hal.write_safe()
    hal.inject("valve_stuck")
    hal.write(9.0)
    _twin_steps(hal)
    assert hal.valve_voltage() != 9.0
    with pytest.raises(ValueError, match="unknown fault"):
        hal.inject("gremlins")


def test_a_frozen_twin_is_a_hal_fault(twin):
    p, hal, _ = twin
    out = np.zeros(2)
    hal.read(out)
    _twin_steps(hal)  # so that the next read sees the heartbeat move: the watch restarts
    p.send_signal(signal.SIGSTOP)
    wait_until(lambda: _stopped(p.pid), "the twin to stop")
    t0 = time.monotonic()

    def declared_gone() -> bool:
        try:
            hal.read(out)
        except HalFault as exc:
            assert "stopped responding" in str(exc)
            return True
        return False

    wait_until(declared_gone, "the frozen twin to be declared gone", poll_s=0.005)
    # declared gone after TWIN_STALE_S without a heartbeat, not before
    assert time.monotonic() - t0 >= TWIN_STALE_S
    # no snapshot while it is stopped: SIGSTOP may have caught it in the middle of writing
    # its state block, which then never reads as stable (seen once in CI)
    p.send_signal(signal.SIGCONT)
    _twin_steps(hal)  # it runs again
    hal.read(out)  # alive again: no fault


def test_sigterm_exits_0_and_unlinks(twin):
    p, hal, prefix = twin
    p.send_signal(signal.SIGTERM)
    assert p.wait(30) == 0
    assert not os.path.exists(f"/dev/shm/{prefix}_twin")
    with pytest.raises(HalFault, match="stopped"):
        hal.read(np.zeros(2))


def test_attach_without_a_twin_is_a_clear_error(sim_config, shm_prefix):
    with pytest.raises(HalError, match="not running"):
        twin_process.attach_remote(sim_config, shm_prefix, timeout_s=0.1)


@pytest.mark.skipif(not fifo_allowed(), reason="SCHED_FIFO not allowed here")
def test_the_twin_process_runs_at_its_own_fifo_priority_and_says_so(twin, sim_settings):
    """It plays hardware no scheduler pauses: hal.sim.priority, published in the segment."""
    p, hal, _ = twin
    assert os.sched_getscheduler(p.pid) == os.SCHED_FIFO
    assert os.sched_getparam(p.pid).sched_priority == sim_settings.hal.sim.priority
    assert hal.plant_state()["rt_priority"] == sim_settings.hal.sim.priority


def test_a_twin_process_priority_of_0_keeps_the_default_scheduler(start_twin, shm_prefix,
                                                                  sim_settings, tmp_path):
    from pam_rt.config import dump, to_mapping

    data = to_mapping(sim_settings)
    data["hal"]["sim"]["priority"] = 0
    dump(data, tmp_path / "cfs.yaml")
    p, hal = start_twin(shm_prefix, tmp_path / "cfs.yaml", stderr=subprocess.DEVNULL)
    assert os.sched_getscheduler(p.pid) == os.SCHED_OTHER
    assert hal.plant_state()["rt_priority"] == 0


def _frozen_reader(prefix: str, sim_settings):
    """A reader as the control process's: it waits for a twin the host froze."""
    return twin_process.attach_remote(None, prefix, timeout_s=10.0, settings=sim_settings,
                                      frozen_wait=True)


def test_a_read_waits_for_a_twin_the_host_froze_and_returns_its_fresh_sample(
        twin, sim_settings):
    """As a read of the rig's hardware blocks rather than return an old sample: the loop
    sees one stalled tick, not frozen inputs (which it would latch as STALE_INPUT)."""
    p, observer, prefix = twin
    hal = _frozen_reader(prefix, sim_settings)
    try:
        out = np.zeros(2)
        hal.read(out)
        hb = _heartbeat(observer)
        freeze_s = 0.05
        t0 = time.monotonic()
        p.send_signal(signal.SIGSTOP)
        cont = threading.Timer(freeze_s, p.send_signal, (signal.SIGCONT,))
        cont.start()
        wait_until(lambda: _stopped(p.pid), "the twin to stop", poll_s=0.001)
        # reads further apart than hal.sim.frozen_twin_after_s: the first may still find
        # the sample the twin published last before it froze (fresh), then one blocks
        # until the twin steps again
        apart = sim_settings.hal.sim.frozen_twin_after_s + 0.002
        for _ in range(2):
            time.sleep(apart)
            hal.read(out)
        waited = time.monotonic() - t0
        cont.join()
        assert freeze_s * 0.9 <= waited < sim_settings.hal.sim.frozen_twin_wait_s
        assert _heartbeat(observer) > hb and hal.frozen_waits >= 1
        assert hal.frozen_wait_max_s > 0.01
    finally:
        hal.close()


def test_a_read_waits_once_for_a_stopped_twin_then_no_more(twin, sim_settings):
    p, _, prefix = twin
    hal = _frozen_reader(prefix, sim_settings)
    try:
        out = np.zeros(2)
        hal.read(out)
        p.send_signal(signal.SIGSTOP)
        wait_until(lambda: _stopped(p.pid), "the twin to stop")
        t0 = time.monotonic()
        apart = sim_settings.hal.sim.frozen_twin_after_s + 0.002
        for _ in range(2):  # (as above) one of them waits frozen_twin_wait_s, in vain
            time.sleep(apart)
            hal.read(out)
        assert time.monotonic() - t0 >= sim_settings.hal.sim.frozen_twin_wait_s
        time.sleep(apart)
        t0 = time.monotonic()
        hal.read(out)  # a twin that stays stopped costs no further waits
        assert time.monotonic() - t0 < 0.05 and hal.frozen_waits == 1
    finally:
        p.send_signal(signal.SIGCONT)
        hal.close()


def test_a_short_hiccup_of_the_twin_costs_the_read_no_wait(twin, sim_settings):
    """A sample younger than hal.sim.frozen_twin_after_s is returned at once (a busy host
    delays the twin by a few ms: only the sample's age grows, the loop does not overrun)."""
    p, observer, prefix = twin
    hal = _frozen_reader(prefix, sim_settings)
    try:
        out = np.zeros(2)
        hal.read(out)
        _twin_steps(observer)  # so that the next read sees the heartbeat move
        p.send_signal(signal.SIGSTOP)
        wait_until(lambda: _stopped(p.pid), "the twin to stop", poll_s=0.001)
        slept = 0.0
        hal.read(out)  # the frozen sample is new to this reader: its age counts from here
        for _ in range(2):  # ticks 1.2 ms apart: more than 3 twin steps, 2.4 ms in all
            t0 = time.monotonic()
            time.sleep(0.0012)
            slept += time.monotonic() - t0
            hal.read(out)
        if slept >= sim_settings.hal.sim.frozen_twin_after_s:
            pytest.skip(f"this host stalled the test itself longer than the threshold "
                        f"({slept * 1e3:.1f} ms)")
        assert hal.frozen_waits == 0
    finally:
        p.send_signal(signal.SIGCONT)
        hal.close()
