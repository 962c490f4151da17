"""``pam-rt hw-check``: no-driver path as a subprocess, full check over the autospec'd API."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pam_rt.cli import main
from pam_rt.commands import _hw_runtime as _hw_runtime_module
from pam_rt.commands.hw_check import recommend_rate, round_trip_stats
from tests.fake_interpreter import RIG_DEVICES, FakeAi, daqmx_interpreter, fake_devices
from tests.paths import REPO_ROOT

RIG = str(REPO_ROOT / "config" / "rig.yaml")
CANDIDATES = (1000.0, 500.0, 400.0, 250.0, 200.0, 100.0, 50.0)  # as in config/rig.yaml


def _driver_installed() -> bool:
    try:
        import nidaqmx.system

        nidaqmx.system.System.local()
        return True
    except Exception:  # noqa: BLE001 - DaqNotFoundError or a broken install
        return False


@pytest.fixture(autouse=True)
def ni_runtime_present(monkeypatch):
    """The fake interpreter stands for a machine with NI's runtime: node and services."""
    from pam_rt.commands import _hw_runtime

    real = _hw_runtime.runtime_checks
    monkeypatch.setattr(_hw_runtime, "runtime_checks",
                        lambda: real(node=Path("/"), is_active=lambda name: True))


REAL_RUNTIME_CHECKS = _hw_runtime_module.runtime_checks
NO_DRIVER = pytest.mark.skipif(_driver_installed(), reason="this machine has the NI-DAQmx driver")


@NO_DRIVER
def test_without_driver_one_clear_line_nonzero_exit_no_traceback():
    env = dict(os.environ, COLUMNS="80")  # long lines must not be wrapped onto two
    proc = subprocess.run(
        [sys.executable, "-m", "pam_rt.cli", "hw-check", "--config", RIG],
        capture_output=True, text=True, timeout=60, cwd=REPO_ROOT, env=env,
    )
    assert proc.returncode != 0
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert "NI-DAQmx driver not found" in lines[0]
    assert "python -m nidaqmx installdriver" in lines[0]
    assert "Traceback" not in proc.stderr + proc.stdout


@NO_DRIVER
def test_without_driver_json_carries_the_error(capsys):
    assert main(["hw-check", "--config", RIG, "--json"]) == 2
    cap = capsys.readouterr()
    assert "NI-DAQmx driver not found" in json.loads(cap.out)["error"]
    assert len(cap.err.strip().splitlines()) == 1


def test_full_check_over_the_autospecd_api(capsys):
    ai = FakeAi((1.0 + 0.4 * 2.0, 2.0 + 1.68 * 0.5))  # 2 bar, 0.5 rad per sensors.yaml
    with daqmx_interpreter(ai) as interp:
        fake_devices(interp, RIG_DEVICES)
        rc = main(["hw-check", "--config", RIG, "--allow-simulated", "--cycles", "50", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert all(c["ok"] for c in report["checks"])
    assert report["driver_version"] == "24.24.24"
    assert [d["name"] for d in report["devices"]] == ["cDAQ1", "cDAQ1Mod1", "cDAQ1Mod2"]
    assert report["sensors"]["pressure"]["value"] == pytest.approx(2.0)
    assert report["sensors"]["angle"]["value"] == pytest.approx(0.5)
    assert report["sensors"]["angle"]["unit"] == "rad"
    rt = report["round_trip"]
    assert rt["cycles"] == 50
    assert 0 < rt["p50_us"] <= rt["p99_us"] <= rt["p99_9_us"] <= rt["max_us"]
    # The recommendation is the highest candidate rate the rate rule accepts, and the
    # configured rate's verdict is the rule's at loop.rate_hz (250 Hz here).
    rec = report["recommended_rate_hz"]
    ok = {float(r): v for r, v in report["candidate_rates_ok"].items()}
    assert set(ok) == set(CANDIDATES)
    assert rec == recommend_rate({r: {"ok": v} for r, v in ok.items()})
    rule = report["rate_rule"]
    assert rule["rate_hz"] == report["configured_rate_hz"]
    assert report["configured_rate_ok"] == rule["ok"] == all(
        c["ok"] for c in rule["checks"].values())
    assert rule["replay"]["overruns"] >= 0 and report["compute_us"] == 150.0
    # Readings are plausible: the verdict hangs on the measured round trip only (a mock
    # call is fast, but this machine is shared).
    assert report["ok"] == report["configured_rate_ok"] and rc == (0 if report["ok"] else 1)
    # Only the safe voltage was ever written; the timed cycles all went to the driver.
    writes = {c.args[3] for c in interp.write_analog_scalar_f64.call_args_list}
    assert writes == {4.7}
    assert interp.read_analog_f64.call_count == 51
    interp.reset_device.assert_not_called()


def test_module_in_the_wrong_slot_fails_without_touching_the_outputs(capsys):
    devices = dict(RIG_DEVICES, cDAQ1Mod2=("NI 9205", "cDAQ1", 3))
    with daqmx_interpreter() as interp:
        fake_devices(interp, devices)
        rc = main(["hw-check", "--config", RIG, "--allow-simulated", "--json"])
    report = json.loads(capsys.readouterr().out)
    failed = [c for c in report["checks"] if not c["ok"]]
    assert [c["what"] for c in failed] == ["sensor input module cDAQ1Mod2 slot"]
    assert rc == 1 and not report["ok"] and report["round_trip"] is None
    interp.create_task.assert_not_called()


def test_missing_module_and_wrong_type_are_named(capsys):
    devices = {"cDAQ1": ("cDAQ-9174", None, None), "cDAQ1Mod2": ("NI 9205", "cDAQ1", 2)}
    with daqmx_interpreter() as interp:
        fake_devices(interp, devices)
        rc = main(["hw-check", "--config", RIG, "--allow-simulated"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "cDAQ-9174 (expected cDAQ-9178)" in out
    assert "valve output module cDAQ1Mod1" in out and "not found" in out


def test_rate_recommendation_is_the_highest_rate_the_rule_accepts():
    # (the rule itself on synthetic distributions: tests/unit/test_rate_rule.py)
    ok = {1000.0: False, 500.0: True, 250.0: True, 100.0: True}
    assert recommend_rate({r: {"ok": v} for r, v in ok.items()}) == 500.0
    assert recommend_rate({r: {"ok": False} for r in ok}) is None
    import numpy as np

    st = round_trip_stats(np.array([1e-3] * 999 + [5e-3]))
    assert st["p50_us"] == pytest.approx(1000.0) and st["max_us"] == pytest.approx(5000.0)
    assert 1000.0 < st["p99_9_us"] < 5000.0


def _fixed_round_trips(monkeypatch, round_trip_s: float) -> None:
    """Every timed read+write takes ``round_trip_s`` (the I/O still goes to the driver)."""
    from pam_rt.commands import hw_check

    def fixed(hal, cycles, volts, progress=None, period_s=0.0):
        for _ in range(cycles):
            hal.read(np.zeros(2))
            hal.write(volts)
        if progress is not None:
            progress(cycles)
        half = np.full(cycles, round_trip_s / 2)
        return half, half, half + half

    monkeypatch.setattr(hw_check, "time_round_trips", fixed)


def test_human_report_shows_tables_and_the_recommendation(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "160")
    _fixed_round_trips(monkeypatch, 0.3e-3)  # a machine this shared times no steady value
    ai = FakeAi((1.8, 2.84))
    with daqmx_interpreter(ai) as interp:
        fake_devices(interp, RIG_DEVICES)
        rc = main(["hw-check", "--config", RIG, "--allow-simulated", "--cycles", "20"])
    out = capsys.readouterr().out
    for text in ("NI-DAQmx 24.24.24 devices", "cDAQ-9178", "NI 9269", "NI 9205",
                 "cycles paced at 250 Hz", "p99.9", "configured loop.rate_hz: 250 Hz", "bar",
                 "rad", "recommended loop rate: 1000 Hz"):
        assert text in out, text
    assert rc == 0  # plausible readings, 0.3 ms round trips fit 250 Hz


@pytest.mark.parametrize(
    ("round_trip_s", "recommended", "rc"),
    # each round trip + hw_check.compute_us (150 us) against half of each period
    [(0.3e-3, 1000.0, 0), (0.4e-3, 500.0, 0), (1.5e-3, 250.0, 0), (3.0e-3, 100.0, 1),
     (20e-3, None, 1)],
)
def test_verdict_follows_the_measured_round_trip(capsys, monkeypatch, round_trip_s, recommended,
                                                  rc):
    import numpy as np

    from pam_rt.commands import hw_check

    def fixed(hal, cycles, volts, progress=None, period_s=0.0):
        for _ in range(cycles):
            hal.read(np.zeros(2))
            hal.write(volts)
        half = np.full(cycles, round_trip_s / 2)
        return half, half, half + half

    monkeypatch.setattr(hw_check, "time_round_trips", fixed)
    with daqmx_interpreter(FakeAi((1.8, 2.84))) as interp:
        fake_devices(interp, RIG_DEVICES)
        assert main(["hw-check", "--config", RIG, "--allow-simulated", "--cycles", "20",
                     "--json"]) == rc
    report = json.loads(capsys.readouterr().out)
    assert report["recommended_rate_hz"] == recommended
    assert report["configured_rate_ok"] == (rc == 0)  # rig.yaml runs at 250 Hz


def test_simulated_devices_fail_the_rigs_check(capsys):
    with daqmx_interpreter(FakeAi((1.8, 2.84))) as interp:
        fake_devices(interp, RIG_DEVICES)
        rc = main(["hw-check", "--config", RIG, "--cycles", "20", "--json"])
    r = json.loads(capsys.readouterr().out)
    assert rc == 1 and not r["ok"] and r["round_trip"] is None
    bad = [c for c in r["checks"] if not c["ok"]]
    assert [c["what"] for c in bad] == ["real devices"]
    assert "--allow-simulated" in bad[0]["detail"]


def test_missing_ni_runtime_pieces_are_one_line_each(monkeypatch, capsys, tmp_path):
    from pam_rt.commands import _hw_runtime

    checks = REAL_RUNTIME_CHECKS(node=tmp_path / "nipalk",
                                 is_active=lambda name: name != "nidevldu")
    bad = [c for c in checks if not c.ok]
    assert [c.what for c in bad] == [str(tmp_path / "nipalk"), "nidevldu.service"]
    assert all("\n" not in c.detail and "sudo" in c.detail for c in bad)
    monkeypatch.setattr(_hw_runtime, "runtime_checks", lambda: checks)
    with daqmx_interpreter(FakeAi((1.8, 2.84))) as interp:
        fake_devices(interp, RIG_DEVICES)
        rc = main(["hw-check", "--config", RIG, "--allow-simulated", "--json"])
    r = json.loads(capsys.readouterr().out)
    assert rc == 1 and r["devices"] == [] and r["round_trip"] is None  # stops at the runtime


def test_as_service_runs_with_the_units_sandbox():
    from pam_rt.commands._hw_runtime import as_service_argv

    unit = (REPO_ROOT / "systemd" / "pam-rt.service").read_text()
    cmd = as_service_argv(unit, ["/opt/pam-rt/venv/bin/pam-rt", "hw-check"])
    props = [cmd[i + 1] for i, a in enumerate(cmd) if a == "-p"]
    for want in ("User=pam-rt", "ProtectSystem=strict", "PrivateTmp=yes",
                 "ReadWritePaths=-/var/lib/nipal -/var/lib/nidaqmx -/var/log/nipal "
                 "-/var/local/natinst", "LimitRTPRIO=95", "CapabilityBoundingSet=",
                 "RestrictAddressFamilies=AF_UNIX AF_NETLINK AF_INET AF_INET6"):
        assert want in props, want
    assert not any(p.startswith(("ExecStart=", "Type=", "Restart=", "WatchdogSec="))
                   for p in props)
    assert cmd[:3] == ["systemd-run", "--wait", "--pipe"] and cmd[-1] == "hw-check"


def test_round_trips_are_paced_on_absolute_deadlines():
    from pam_rt.commands.hw_check import time_round_trips

    class Hal:
        def read(self, buf):
            pass

        def write(self, volts):
            pass

    t0 = time.monotonic()
    r, w, rt = time_round_trips(Hal(), 40, 4.7, period_s=0.005)
    elapsed = time.monotonic() - t0
    assert elapsed >= 39 * 0.005  # paced, not a burst (a burst takes well under 1 ms)
    assert r.shape == w.shape == rt.shape == (40,) and np.allclose(rt, r + w)


def test_reads_and_writes_are_described_as_the_simulated_io_model(capsys, monkeypatch):
    """hw-check measures what hal.sim.io models, read and write apart: fixed part,
    jitter, stalls (rate and length), over the fake interpreter."""
    from pam_rt.commands import hw_check

    rng = np.random.default_rng(1)

    def modelled(hal, cycles, volts, progress=None, period_s=0.0):
        for _ in range(cycles):
            hal.read(np.zeros(2))
            hal.write(volts)
        r = 300e-6 + rng.exponential(50e-6, cycles)
        w = np.full(cycles, 200e-6)
        r[::100] += 4e-3  # a 4 ms stall every 100th read
        return r, w, r + w

    monkeypatch.setattr(hw_check, "time_round_trips", modelled)
    with daqmx_interpreter(FakeAi((1.8, 2.84))) as interp:
        fake_devices(interp, RIG_DEVICES)
        main(["hw-check", "--config", RIG, "--allow-simulated", "--cycles", "1000", "--json"])
    io = json.loads(capsys.readouterr().out)["io"]
    rd, wr = io["read"], io["write"]
    assert rd["calls"] == wr["calls"] == 1000
    assert 300.0 <= rd["fixed_us"] < 310.0 and wr["fixed_us"] == pytest.approx(200.0)
    assert 40.0 < rd["jitter_mean_us"] < 60.0 and wr["jitter_mean_us"] == pytest.approx(0.0)
    # 10 stalls in 1000 cycles at 250 Hz (4 s): 2.5 per s, each about 4 ms above the fixed part
    assert rd["stalls"] == 10 and rd["stall_rate_hz"] == pytest.approx(2.5)
    assert 4000.0 <= rd["stall_mean_us"] < 4400.0
    assert wr["stalls"] == 0 and wr["stall_max_us"] is None
