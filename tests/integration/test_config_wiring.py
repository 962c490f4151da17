"""Configuration -> processes: the real daemon and control process use the loop settings
of their configuration file (histogram geometry, ring size, status refresh)."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from pam_rt.config import dump, to_mapping
from pam_rt.ipc import Client
from pam_rt.runtime.shm import StatusBlock, TelemetryRing, segment_names
from tests.helpers import (
    DAEMON_POLL_S,
    READY_TIMEOUT_S,
    START_TIMEOUT_S,
    daemon_serving,
    wait_until,
)

#: Loop settings that differ from every default (and from config/sim.yaml).
LOOP = {"hist_bins": 200, "hist_bin_us": 2.5, "ring_capacity": 4096, "status_every_ticks": 7}

_RUNNER = """
import sys
from pam_rt.manager import Manager
from pam_rt.settings import load_settings
cfg, sock, state, prefix = sys.argv[1:5]
m = Manager(cfg, load_settings(cfg), socket_path=sock, state_dir=state, shm_prefix=prefix)
sys.exit(m.run())
"""


@pytest.fixture
def daemon(tmp_path, sim_settings, shm_prefix):
    """The real daemon (real control process, virtual clock) on a non-default loop."""
    data = to_mapping(sim_settings)
    data["hal"]["sim"]["clock"] = "virtual"  # no twin process, no RT set-up
    for key, value in LOOP.items():
        assert data["loop"][key] != value
    data["loop"].update(LOOP)
    data["daemon"]["start_timeout_s"] = START_TIMEOUT_S
    cfg = tmp_path / "wiring.yaml"
    dump(data, cfg)
    sock = tmp_path / "d.sock"
    prefix = shm_prefix
    proc = subprocess.Popen([sys.executable, "-c", _RUNNER, str(cfg), str(sock),
                             str(tmp_path / "state"), prefix], stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: proc.poll() is not None or daemon_serving(sock), "the daemon",
                   READY_TIMEOUT_S, poll_s=DAEMON_POLL_S)
        assert proc.poll() is None, proc.stderr.read()
        yield sock, segment_names(prefix)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)


def _snapshot(sb: StatusBlock) -> tuple[int, int]:
    """(seqlock version, tick) of one published status record."""
    while True:
        v = sb.version
        rec = sb.read_raw()
        if rec is not None and v % 2 == 0 and sb.version == v:
            return v, int(rec["tick"][0])


def test_loop_settings_reach_the_manager_segments_and_the_control_loop(daemon):
    sock, names = daemon
    sb = StatusBlock.attach(names["status"])
    ring = TelemetryRing.attach(names["ring"])
    try:
        # the manager sized the segments from the configuration
        assert (sb.hist_bins, sb.hist_bin_us) == (LOOP["hist_bins"], LOOP["hist_bin_us"])
        assert ring.capacity == LOOP["ring_capacity"]
        # the loop counts into those histograms: the 1000 us period is beyond their
        # 500 us range, so every period sample is in the last (overflow) bin
        period = sb.hist("period")
        assert len(period) == LOOP["hist_bins"]
        wait_until(lambda: period.sum() > 50, "period samples")
        assert period[-1] == period.sum()
        with Client(sock) as c:
            st = c.request("status")
        assert st["state"] == "IDLE"
        # the loop publishes every status_every_ticks ticks (IDLE: no transitions)
        v1, tick1 = _snapshot(sb)
        wait_until(lambda: sb.version >= v1 + 6, "three more status publishes")
        v2, tick2 = _snapshot(sb)
        assert tick2 - tick1 == LOOP["status_every_ticks"] * (v2 - v1) // 2
    finally:
        sb.close()
        ring.close()
