"""Switching the controller at run time on the real daemon (the twin in the control
process, virtual clock): ``status`` and ``controller show`` say what the loop runs;
``controller load`` switches an IDLE loop, validated as at start-up, and refuses a
controller for another rate or a loop that is tracking, changing nothing."""

from __future__ import annotations

import os
import signal

import pytest

from pam_rt.ipc import DaemonError
from tests.helpers import wait_until
from tests.paths import REPO_ROOT

CONTROLLERS = REPO_ROOT / "config" / "controllers"
#: Long enough to be still tracking when the load arrives.
LONG = """\
name: long
kind: steps
start: 0.3
dwell_s: 60.0
transition_s: 1.0
steps:
  - angle: 0.5
"""


@pytest.fixture
def d(make_daemon):
    return make_daemon({"hal.sim.clock": "virtual"})


def load(d, name: str):
    """``controller-load`` as the CLI sends it (the file's text); the answer or the error."""
    path = CONTROLLERS / f"{name}.yaml"
    try:
        return d.request("controller-load", text=path.read_text(), source=str(path))
    except DaemonError as exc:
        return exc


@pytest.mark.slow
def test_controller_load_switches_an_idle_loop_and_refuses_what_it_must(d):
    st = d.request("status")
    assert st["controller"]["file"] == str(CONTROLLERS / "fast_M1_w40_1000hz.yaml")
    assert st["controller"]["outer"] == "hinf" and st["controller"]["rate_hz"] == 1000.0
    assert st["controller"]["feedforward"] == "scheduled"
    _, shown = d.cli("controller", "show")
    c = shown["controller"]
    assert c["name"] and c["order"] > 0 and c["sample_time_s"] == 0.001
    assert set(c["nominal_model"]) == {"j_bar_s2_per_rad", "c_bar_s_per_rad", "k_bar_per_rad"}

    # a controller designed for 250 Hz: refused with the reason, the old one runs on
    err = load(d, "paper_M8_250hz")
    assert isinstance(err, DaemonError) and err.code == "INVALID_CONTROLLER"
    assert "0.004" in err.message and "paper_M8_250hz.yaml" in err.message
    assert "\n" not in err.message
    assert d.request("status")["controller"]["file"] == st["controller"]["file"]

    # the paper's own 1 kHz design: loaded (by the CLI) without a restart, and it holds
    _, out = d.cli("controller", "load", "paper_M8_1000hz")
    assert out["controller"]["source"] == str(CONTROLLERS / "paper_M8_1000hz.yaml")
    now = d.request("status")
    assert now["control_pid"] == st["control_pid"] and now["state"] == "IDLE"
    assert now["controller"]["source"] == str(CONTROLLERS / "paper_M8_1000hz.yaml")
    assert now["controller"]["name"] != c["name"]
    d.request("hold", angle_rad=0.5)
    wait_until(lambda: abs((d.request("status")["theta_meas_rad"] or 0.0) - 0.5) < 0.03,
               "the hold at 0.5 rad on the new controller")
    assert d.request("status")["state"] == "HOLD"

    # while tracking: refused, nothing changes
    d.request("abort")
    d.request("start", trajectory=LONG)
    d.wait_state("TRACKING")
    err = load(d, "fast_M1_w10_1000hz")
    assert isinstance(err, DaemonError) and err.code == "NOT_ALLOWED"
    assert "IDLE only" in err.message
    now = d.request("status")
    assert now["state"] == "TRACKING"
    assert now["controller"]["source"] == str(CONTROLLERS / "paper_M8_1000hz.yaml")

    # a new control process (reset after it died) starts with the loaded controller
    d.request("abort")
    os.kill(now["control_pid"], signal.SIGKILL)
    d.wait_state("FAULT")
    d.request("reset")
    d.wait_state("IDLE")
    with open(f"/proc/{d.request('status')['control_pid']}/cmdline", "rb") as f:
        argv = f.read().split(b"\0")
    loaded = d.request("controller-show")["controller"]["file"]
    assert b"--controller" in argv and loaded.encode() in argv
