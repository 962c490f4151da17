"""The daemon under SIGHUP and on a full disk (a real small tmpfs as its state directory).

SIGHUP never kills it: from IDLE a valid changed configuration is applied and said so,
an invalid one or one changed while a trajectory runs is refused with a journal line;
SIGTERM in the middle of a run still leaves the run's header complete and true. A full
disk during a run suspends recording (once, said in status and the journal), the loop
goes on, recording resumes at a record boundary, and the header lists the gap.
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from pam_rt.config import dump, load_raw
from pam_rt.runtime import recorder as rec
from tests.conftest import Daemon
from tests.helpers import VIRTUAL
from tests.hil.test_daemon_hil import LONG, SAFE_V
from tests.paths import SIM_CONFIG

#: ~16 s of loop time (8 s of wall time at 2x): long enough to fill the disk, see the
#: suspension and free it.
SLOW = """\
name: hilslow
kind: steps
start: 0.3
dwell_s: 3.0
transition_s: 1.0
steps:
  - angle: 0.5
  - angle: 0.35
  - angle: 0.6
  - angle: 0.4
"""


def _wait(cond, timeout=30.0, what="condition"):
    t0 = time.monotonic()
    while True:
        v = cond()
        if v:
            return v
        assert time.monotonic() - t0 < timeout, f"no {what} within {timeout} s"
        time.sleep(0.05)


def _edit_config(d, **dotted):
    cfg = load_raw(d.config)
    for key, value in dotted.items():
        node = cfg
        *parents, last = key.split(".")
        for k in parents:
            node = node.setdefault(k, {})
        node[last] = value
    dump(cfg, d.config)


def _hup_and_wait(d, needle: str) -> str:
    n0 = d.log().count("SIGHUP:")
    d.proc.send_signal(signal.SIGHUP)
    line = _wait(lambda: [ln for ln in d.log().splitlines() if "SIGHUP:" in ln][n0:],
                 what="SIGHUP journal line")[0]
    assert needle in line, line
    assert d.proc.poll() is None, "SIGHUP killed the daemon"
    return line


@pytest.mark.slow
def test_sighup_reloads_from_idle_refuses_otherwise_and_runs_end_complete(make_daemon, traj):
    d = make_daemon({**VIRTUAL, "loop.virtual_speed": 2.0})  # SLOW takes ~8 s
    assert d.request("status")["state"] == "IDLE"
    _hup_and_wait(d, "nothing changed")
    _edit_config(d, **{"daemon.run_tail_s": 0.5})
    _hup_and_wait(d, "reloaded: daemon.run_tail_s 0.25 -> 0.5")
    good = d.config.read_text()
    d.config.write_text(good + "\nloop: [not, a, mapping\n")
    _hup_and_wait(d, "invalid")
    d.config.write_text(good)  # a valid file again...
    _edit_config(d, **{"loop.rate_hz": 500.0})  # ...but the loop section changed
    _hup_and_wait(d, "loop changed, which needs a restart")
    assert d.request("status")["rate_hz"] == 1000.0
    _edit_config(d, **{"loop.rate_hz": 1000.0, "daemon.run_tail_s": 1.0})
    _, started = d.cli("start", traj(SLOW))
    _wait(lambda: d.request("status")["state"] == "TRACKING", what="TRACKING")
    _hup_and_wait(d, "the loop is TRACKING")
    assert d.request("status")["state"] == "TRACKING"  # the run goes on
    d.proc.send_signal(signal.SIGTERM)
    assert d.proc.wait(30) == 0
    header, data = rec.load_run(d.state_dir, started["run_id"])
    assert header["complete"] is True and header["gaps"] == []
    assert np.all(np.diff(data["tick"].astype(np.int64)) == 1)
    assert header["final_valve_V"] == pytest.approx(SAFE_V, abs=0.05) \
        if header.get("final_valve_V") is not None else True


def test_shutdown_verb_mid_run_leaves_the_header_complete(make_daemon, traj):
    d = make_daemon(VIRTUAL)
    _, started = d.cli("start", traj(LONG))
    _wait(lambda: d.request("status")["state"] == "TRACKING", what="TRACKING")
    d.cli("shutdown")
    assert d.proc.wait(30) == 0
    header, _ = rec.load_run(d.state_dir, started["run_id"])
    assert header["complete"] is True and header["end_time"]


def _fill(path) -> None:
    """Write ``path`` until the file system is full."""
    with open(path, "wb") as f:
        chunk = b"\0" * 65536
        while True:
            try:
                f.write(chunk)
                f.flush()
            except OSError as exc:
                assert exc.errno == errno.ENOSPC, exc
                break
        with contextlib.suppress(OSError):
            f.close()


@pytest.fixture
def tmpfs_daemon(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    (tmp_path / "d").mkdir()
    d = Daemon(tmp_path / "d", SIM_CONFIG, {**VIRTUAL, "loop.virtual_speed": 2.0})
    d.state_dir.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(d.state_dir)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {r.stderr.strip()}")
    try:
        yield d.start()
    finally:
        d.stop()
        subprocess.run(["umount", "-l", str(d.state_dir)], check=False)


@pytest.mark.slow
def test_full_disk_during_a_run(tmpfs_daemon, traj):
    d = tmpfs_daemon
    filler = d.state_dir / "filler"
    _, started = d.cli("start", traj(SLOW))
    rid = started["run_id"]
    _wait(lambda: (d.request("status").get("run") or {}).get("n_ticks", 0) > 500, what="recording")
    _fill(filler)
    st = _wait(lambda: (s := d.request("status"))["recording"] and
               s["recording"]["state"] == "suspended" and s, what="suspension")
    assert st["recording"]["reason"] == "No space left on device"
    assert st["state"] == "TRACKING"  # control goes on
    tick0, overruns0 = st["tick"], st["overruns"]
    st2 = _wait(lambda: (s := d.request("status"))["tick"] > tick0 + 1000 and s,
                what="ticks while suspended")
    assert st2["overruns"] == overruns0 and st2["state"] == "TRACKING"  # keeps its period
    filler.unlink()
    _wait(lambda: d.request("status")["recording"]["state"] == "recording", what="resumption")
    _wait(lambda: d.request("status")["run"]["n_ticks"] > st["run"]["n_ticks"] + 500,
          what="more ticks")
    _fill(filler)  # full again, until the run has ended: its final header must still fit
    end = _wait(lambda: (d.request("status")["last_run"] or {}).get("id") == rid
                and d.request("status")["last_run"], timeout=60, what="end of the run")
    assert end["complete"] is False and end["lost_ticks"] > 0
    log = d.log()
    assert log.count("recording suspended") == 2, log  # once per incident
    assert log.count("recording resumed") == 1, log
    assert "closing run" not in log, log

    header, data = rec.load_run(d.state_dir, rid)
    size = (rec.runs_dir(d.state_dir) / rid / rec.TICKS_NAME).stat().st_size
    assert size % header["record_bytes"] == 0 and size // header["record_bytes"] == len(data)
    assert header["complete"] is False and header["end_state"] == "HOLD" and header["end_time"]
    first, second = header["gaps"]
    ticks = data["tick"].astype(np.int64)
    steps = np.diff(ticks)
    assert np.all(steps >= 1) and np.count_nonzero(steps != 1) == 1  # aligned, one hole
    k = int(np.flatnonzero(steps != 1)[0])
    assert (ticks[k] + 1, ticks[k + 1] - 1) == (first["first_tick"], first["last_tick"])
    assert second["first_tick"] == ticks[-1] + 1  # lost to the end of the run
    assert header["lost_ticks"] == sum(g["last_tick"] - g["first_tick"] + 1
                                       for g in (first, second))
    assert header["n_ticks"] == len(data)
    period = 1.0 / header["rate_hz"]
    dt = np.diff(data["t"])[steps == 1]
    assert np.allclose(dt, period, rtol=1e-6), "the loop kept its period through it all"

    # a start on the full disk is refused and leaves nothing behind
    before = sorted(p.name for p in rec.runs_dir(d.state_dir).iterdir())
    rc, out = d.cli("start", traj(SLOW, "again.yaml"), check=False)
    assert rc == 1 and "STORAGE" in out["error"] and "No space left" in out["error"]
    assert sorted(p.name for p in rec.runs_dir(d.state_dir).iterdir()) == before
    filler.unlink()
    d.cli("abort")
    _wait(lambda: abs((d.request("status")["valve_V"] or 0) - SAFE_V) < 0.05, what="safe valve")
