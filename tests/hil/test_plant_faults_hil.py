"""Plant and link faults on the real daemon, the twin on the loop's clock (inside the
control process, ``hal.sim.clock: virtual``, paced at 4x real time: nothing here needs
wall time, and a host stall pauses plant and loop together): supply loss, a stuck valve,
a frozen acquisition and a persistent write error each latch FAULT with the right reason
in time (loop time), the valve sits at its safe voltage (the twin's applied voltage in
``status``), and clear -> reset -> hold brings the joint back to the hold without passing
the limits. ``sim-fault`` reaches the in-process twin through the loop's mailbox."""

from __future__ import annotations

import contextlib
import time

import numpy as np
import pytest

from pam_rt.ipc import DaemonError
from pam_rt.runtime import recorder as rec
from tests.helpers import VIRTUAL, steps_yaml

SAFE_V = 4.7  # calibration/valve.yaml safe_voltage_V
LIMIT = 1.45 + 0.1  # safety.angle_max_rad + angle_margin_rad (config/sim.yaml)
# The twin in the control process, on the loop's clock at 4x real time (VIRTUAL: the waits
# are for conditions in loop time). safety.stale_input_s stays at its default: the freeze
# case is about it.
#: Long enough to be interrupted: lead-in to 0.6 rad, then a dwell there.
HOLD06 = steps_yaml("hilhold", start=0.6, angles=[0.6], dwell_s=30.0, transition_s=1.0)

#: Attempts per case: a fault other than the one under test (STALE_INPUT, HAL) is a
#: glitch, not the fault tested (a real-time twin stalls on a loaded machine; the one on the
#: loop's clock should not, but the retry costs nothing when it does not).
TWIN_ATTEMPTS = 5

pytestmark = pytest.mark.slow


def wait(d, pred, timeout=30.0, what=""):
    t0 = time.monotonic()
    while True:
        st = d.request("status")
        if pred(st):
            return st
        assert time.monotonic() - t0 < timeout, (what, st)
        time.sleep(0.05)


def reset_and_hold(d, angle=0.6):
    """clear -> reset (-> RECOVERING -> IDLE) -> hold; the joint settles at ``angle``."""
    d.cli("sim-fault", "clear")
    d.cli("reset")
    st = wait(d, lambda s: s["state"] in ("IDLE", "FAULT") and s["theta_meas_rad"] is not None,
              what="idle")
    if st["state"] == "FAULT" or d.cli("hold", str(angle), check=False)[0] != 0:
        return None  # a twin stall latched STALE_INPUT meanwhile
    peak = 0.0
    t0 = time.monotonic()
    while True:
        st = d.request("status")
        if st["state"] == "FAULT" and st["fault"] in ("HAL", "STALE_INPUT"):
            return None  # a twin glitch on the loaded machine: not what is tested
        assert st["state"] == "HOLD", st
        peak = max(peak, st["theta_meas_rad"])
        if abs(st["theta_meas_rad"] - angle) < 0.03 and st["reference_rad"] == pytest.approx(angle):
            return peak
        assert time.monotonic() - t0 < 20, st
        time.sleep(0.05)


def start_hold_run(d, path):
    """Start the 0.6 rad trajectory and wait until it dwells there; its run id, or None
    after a twin glitch (then reset)."""
    rc, started = d.cli("start", path, check=False)
    if rc != 0:  # latched by a twin stall while idle
        d.cli("reset")
        return None
    st = wait(d, lambda s: s["state"] == "FAULT" or (
        s["state"] == "TRACKING" and (s["traj_elapsed_s"] or 0.0) >= 2.5), what="tracking")
    if st["state"] == "FAULT":
        d.cli("reset")
        return None
    return started["run_id"]


def until_no_glitch(d, case):
    """Run ``case()`` until the twin does not glitch, at most TWIN_ATTEMPTS times: it
    returns False after a glitch (a fault other than the one under test; reset, retried),
    True when it has checked its fault. Then clear -> reset -> hold must bring the joint
    back to 0.6 rad without passing 0.7 rad (a glitch there retries the case too)."""
    for _attempt in range(TWIN_ATTEMPTS):
        if not case():
            continue
        peak = reset_and_hold(d)
        if peak is None:
            continue
        assert peak < 0.7
        return
    pytest.fail(f"the twin glitched on every attempt:\n{d.log()}")


def fault_in_run(d, rid):
    """(t of the injection bound, t of the first FAULT tick, last u) from the run file."""
    wait(d, lambda s: (s["last_run"] or {}).get("id") == rid, what="run end")
    _, data = rec.load_run(d.state_dir, rid)
    k = int(np.argmax(data["state"] == 4))
    assert data["state"][k] == 4
    return data, k


@pytest.mark.parametrize("fault, args, code, reason, within_s", [
    ("supply_loss", (), "ACTUATION", "supply loss", 1.0),
    ("freeze", ("duration=0.2",), "STALE_INPUT", "frozen", 0.05),
    ("write_error", (), "DEVICE_LOST", "-201003", 0.05),
])
def test_fault_latches_in_time_safe_and_recovers(make_daemon, traj, fault, args, code, reason,
                                                 within_s):
    d = make_daemon(VIRTUAL)
    path = traj(HOLD06)

    def case() -> bool:
        rid = start_hold_run(d, path)
        if rid is None:
            return False
        t_before = d.request("status")["t_s"]
        d.cli("sim-fault", fault, *args)
        t_after = d.request("status")["t_s"]
        data, k = fault_in_run(d, rid)
        st = d.request("status")
        if st["fault"] != code and st["fault"] in ("HAL", "STALE_INPUT"):
            d.cli("sim-fault", "clear")
            d.cli("reset")
            return False  # a twin glitch first
        assert st["state"] == "FAULT" and st["fault"] == code, st
        assert reason in st["fault_reason"], st
        # injected between t_before and t_after (loop time): latched within the bound
        assert data["t"][k] - t_after <= within_s, (data["t"][k], t_before, t_after)
        assert data["t"][k] >= t_before
        assert abs(data["u"][-1] - SAFE_V) < 1e-9
        if fault != "write_error":  # a dead output cannot be confirmed by the twin
            assert st["twin"]["in_process"], st["twin"]
            assert abs(st["twin"]["u_applied_V"] - SAFE_V) < 1e-9
        assert np.nanmax(data["theta"]) < LIMIT
        return True

    until_no_glitch(d, case)


def test_stuck_valve_latches_when_the_hold_moves(make_daemon):
    d = make_daemon(VIRTUAL)

    def case() -> bool:
        if d.cli("hold", "0.6", check=False)[0] != 0:
            d.cli("reset")
            return False
        st = wait(d, lambda s: s["state"] == "FAULT"
                  or abs((s["theta_meas_rad"] or 0) - 0.6) < 0.03)
        if st["state"] == "FAULT":
            d.cli("reset")
            return False
        # on the socket, one right after the other: the loop runs 4x real time, and the
        # hold at 0.6 may find the stuck valve by itself within a CLI process's start-up
        d.request("sim-fault", name="valve_stuck", params={})
        with contextlib.suppress(DaemonError):  # FAULTED: latched already (checked below)
            d.request("hold", angle_rad=0.9)
        st = wait(d, lambda s: s["state"] == "FAULT", timeout=10, what="stuck valve")
        if st["fault"] in ("HAL", "STALE_INPUT"):
            d.cli("sim-fault", "clear")
            d.cli("reset")
            return False
        assert st["fault"] == "ACTUATION" and "stuck valve" in st["fault_reason"], st
        assert st["theta_meas_rad"] < LIMIT
        return True

    until_no_glitch(d, case)
