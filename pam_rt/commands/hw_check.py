"""``pam-rt hw-check``: check the NI cDAQ rig: devices, slots, sensors, read+write round trip.

Lists the NI-DAQmx devices, checks the chassis and the two modules (type, chassis,
slot) against ``hal.daqmx``, reads each transducer once (volts and engineering units
via calibration/sensors.yaml), times ``cycles`` read+write round trips (the valve is
written its safe voltage every cycle, so nothing moves) and recommends the highest
candidate loop rate that the rate rule accepts (:mod:`pam_rt.commands._rate_rule`: the
p99 tick, round trip + ``hw_check.compute_us``, within ``margin_frac`` of the period, and
the stalls, replayed in order on the rate's grid, within the overrun budget, the largest
gap and the overrun rate the loop tolerates). The read and the write are also described
as the simulated rig's I/O model
(``hal.sim.io``) is: fixed part, jitter, stalls (:func:`pam_rt.hal.sim_io.describe`), so
``pam-rt bench loop --config config/sim_usb.yaml`` can be set to what the rig does.
Exit 0 only if everything checks out (layout, plausible readings, configured
``loop.rate_hz`` within the margin).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, Progress, TextColumn
from rich.table import Table

from pam_rt.calibration import SensorCalibration
from pam_rt.commands._args import add_command, add_config
from pam_rt.commands._common import DEFAULT_RIG_CONFIG, CommandError, add_json_flag, console, emit
from pam_rt.config import load
from pam_rt.hal.base import AI_ANGLE, AI_PRESSURE, N_AI, Hal, HalError
from pam_rt.hal.sim_io import STALL_EXCESS_US, describe
from pam_rt.model.params import Sensor, SensorsParams, ValveParams
from pam_rt.settings import load_settings
from pam_rt.settings.daqmx import DaqmxSettings

#: Cycles per progress-bar refresh (the refresh happens between timed cycles).
_PROGRESS_CHUNK = 100


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "hw-check", run, __doc__)
    add_config(p, DEFAULT_RIG_CONFIG, "rig configuration")
    p.add_argument(
        "--cycles", type=int, default=None, help="read+write cycles to time "
        "(default hal.daqmx.hw_check.cycles)"
    )
    p.add_argument("--allow-simulated", action="store_true",
                   help="accept NI simulated devices (an NI MAX import) for the rig's layout")
    p.add_argument("--as-service", action="store_true",
                   help="run inside the pam-rt unit's sandbox (systemd-run with its "
                        "properties), as root: tests the sandbox against the NI runtime")
    p.add_argument("--unit", type=Path, default=Path("/etc/systemd/system/pam-rt.service"),
                   metavar="FILE", help="unit whose sandbox --as-service uses (default: "
                   "the installed one, else the shipped one)")
    add_json_flag(p)


# --------------------------------------------------------------------------- pieces


def load_rig(config: str | Path) -> tuple[Any, DaqmxSettings, ValveParams, SensorsParams]:
    """Settings, their ``hal.daqmx`` section, valve and sensor calibration."""
    settings = load_settings(config)
    daqmx = settings.hal.daqmx
    if daqmx is None:
        raise CommandError(f"{config}: hal.daqmx: missing (this is not a rig configuration)")
    cal = Path(settings.calibration_dir)
    valve = load(cal / "valve.yaml", ValveParams)
    sensors = load(cal / "sensors.yaml", SensorsParams)
    return settings, daqmx, valve, sensors


def time_round_trips(hal: Hal, cycles: int, volts: float, progress=None, *,
                     period_s: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(read, write, read+write) seconds of ``cycles`` cycles (writes ``volts`` every
    time), one cycle per ``period_s`` on absolute deadlines like the loop's (0 = back to
    back), so the figures are those of the paced loop, not of a burst."""
    from pam_rt.runtime.loop import MonotonicClock

    buf = np.zeros(N_AI)
    dr = np.empty(cycles, dtype=np.int64)
    dw = np.empty(cycles, dtype=np.int64)
    clock = time.perf_counter_ns
    sleeper = MonotonicClock()
    start = sleeper.now()
    done = 0
    while done < cycles:
        n = min(_PROGRESS_CHUNK, cycles - done)
        for i in range(done, done + n):
            if period_s > 0.0:
                sleeper.sleep_until(start + i * period_s)
            t0 = clock()
            hal.read(buf)
            t1 = clock()
            hal.write(volts)
            dw[i] = clock() - t1
            dr[i] = t1 - t0
        done += n
        if progress is not None:
            progress(done)
    r, w = dr.astype(np.float64) * 1e-9, dw.astype(np.float64) * 1e-9
    return r, w, r + w


def round_trip_stats(dt_s: np.ndarray) -> dict[str, float]:
    """p50/p99/p99.9/max/mean in microseconds."""
    us = dt_s * 1e6
    p50, p99, p999 = np.percentile(us, [50.0, 99.0, 99.9])
    return {
        "cycles": int(us.size),
        "p50_us": float(p50),
        "p99_us": float(p99),
        "p99_9_us": float(p999),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
    }


def judge_rates(tick_s: np.ndarray, settings, hw) -> tuple[dict[float, dict], dict]:
    """The rate rule (:func:`pam_rt.commands._rate_rule.judge_samples`) for every candidate
    rate and for ``loop.rate_hz``, on ticks of busy time ``tick_s`` [s] in time order."""
    from pam_rt.commands._rate_rule import RateRule, judge_samples

    rule = RateRule.from_settings(settings, hw)
    per = {r: judge_samples(tick_s, r, rule) for r in hw.candidate_rates_hz}
    conf = settings.loop.rate_hz
    return per, per[conf] if conf in per else judge_samples(tick_s, conf, rule)


def recommend_rate(verdicts: dict[float, dict]) -> float | None:
    """Highest candidate rate the rule accepts (None if none)."""
    fits = [r for r, v in verdicts.items() if v["ok"]]
    return max(fits) if fits else None


def hw_check(
    settings, daqmx: DaqmxSettings, valve: ValveParams, sensors: SensorsParams, cycles: int,
    progress=None, *, allow_simulated: bool = False, runtime=None,
) -> dict[str, Any]:
    """Run the whole check; returns the report (``report["ok"]``). Raises HalError.

    ``runtime``: the NI runtime pre-checks (default :func:`_hw_runtime.runtime_checks`,
    run once the library has loaded); a failed one ends the check before the devices.
    Simulated devices fail the check unless ``allow_simulated``: this is the rig's
    configuration."""
    from pam_rt.commands._hw_runtime import runtime_checks
    from pam_rt.hal.daqmx import DaqmxHal
    from pam_rt.hal.daqmx_inventory import Check, check_layout, driver_version, list_devices
    from pam_rt.runtime.rt import RtError, apply_rt, revert_rt

    version = driver_version()  # HalError "driver not found" if the library does not load
    checks = [Check(c.what, c.ok, c.detail) for c in (runtime or runtime_checks)()]
    devices = list_devices() if all(c.ok for c in checks) else []
    if devices:
        checks += check_layout(daqmx, devices)
        sims = [d.name for d in devices if d.simulated]
        if sims and not allow_simulated:
            checks.append(Check("real devices", False, f"{', '.join(sims)}: simulated (an NI "
                                "MAX import) but this is the rig's configuration; connect "
                                "the chassis, or pass --allow-simulated"))
    elif all(c.ok for c in checks):
        checks += check_layout(daqmx, devices)
    report: dict[str, Any] = {
        "driver_version": version,
        "devices": [d.__dict__ for d in devices],
        "checks": [c.__dict__ for c in checks],
        "sensors": None,
        "round_trip": None,
        "configured_rate_hz": settings.loop.rate_hz,
        "recommended_rate_hz": None,
        "configured_rate_ok": None,
        "margin_frac": daqmx.hw_check.margin_frac,
        "ok": False,
    }
    if not all(c.ok for c in checks):
        return report

    raw = np.zeros(N_AI)
    cal = SensorCalibration.from_params(sensors)
    to_units = {"pressure": cal.pressure_bar, "angle": cal.angle_rad}
    with DaqmxHal(daqmx, valve) as hal:
        hal.read(raw)
        readings = {}
        for key, idx in (("pressure", AI_PRESSURE), ("angle", AI_ANGLE)):
            s: Sensor = getattr(sensors, key)
            v = float(raw[idx])
            lo, hi = s.plausible_V
            readings[key] = {
                "channel": getattr(daqmx, key).physical_channel,
                "volts": v,
                "value": to_units[key](v),
                "unit": s.unit,
                "plausible": bool(lo <= v <= hi),
                "plausible_V": [lo, hi],
            }
        try:  # the loop's RT set-up for the timing, then undone
            rep = apply_rt(settings.rt, announce=False)
        except RtError as exc:
            raise HalError(f"real-time set-up refused (rt.lock_required): {exc}") from None
        try:
            dr, dw, dt = time_round_trips(hal, cycles, hal.safe_voltage, progress,
                                          period_s=settings.period_s)
        finally:
            revert_rt(rep)
    stats = round_trip_stats(dt)
    run_s = cycles * settings.period_s
    hw = daqmx.hw_check
    verdicts, conf = judge_rates(dt + hw.compute_us * 1e-6, settings, hw)
    rec = recommend_rate(verdicts)
    rate_ok = conf["ok"]
    report.update(
        sensors=readings,
        round_trip=stats,
        read=round_trip_stats(dr),
        write=round_trip_stats(dw),
        # the quantities of the simulated rig's I/O model (hal.sim.io), measured
        io={"read": describe(dr, run_s), "write": describe(dw, run_s)},
        paced_hz=settings.loop.rate_hz,
        rt={"fifo": rep.fifo, "priority": rep.priority, "mlock": rep.mlock,
            "affinity": rep.affinity, "degraded": rep.degraded, "reasons": list(rep.reasons)},
        recommended_rate_hz=rec,
        configured_rate_ok=rate_ok,
        # the rate rule at loop.rate_hz (checks with limit / measured / ok, the replay),
        # and whether it accepts each candidate rate
        rate_rule=conf,
        candidate_rates_ok={f"{r:g}": v["ok"] for r, v in verdicts.items()},
        compute_us=hw.compute_us,
        ok=bool(rate_ok and all(r["plausible"] for r in readings.values())),
    )
    return report


# --------------------------------------------------------------------------- CLI


def _run_as_service(args: argparse.Namespace) -> int:
    """Re-run this hw-check (without --as-service) through systemd-run with the unit's
    sandbox properties; its output and exit code are hw-check's."""
    import os
    import shutil
    import subprocess
    import sys

    from pam_rt.commands._hw_runtime import as_service_argv
    from pam_rt.packaged import systemd_dir

    unit = args.unit if args.unit.is_file() else systemd_dir() / "pam-rt.service"
    if shutil.which("systemd-run") is None:
        raise CommandError("--as-service: systemd-run not found (needs systemd)")
    if os.geteuid() != 0:
        raise CommandError("--as-service must run as root (sudo ... hw-check --as-service): "
                           "systemd-run starts a system service with the unit's user")
    argv = [str(Path(sys.executable).parent / "pam-rt"), "hw-check", "--config",
            str(Path(args.config).resolve())]
    argv += ["--cycles", str(args.cycles)] if args.cycles is not None else []
    argv += ["--allow-simulated"] if args.allow_simulated else []
    argv += ["--json"] if args.json else []
    cmd = as_service_argv(unit.read_text(encoding="utf-8"), argv)
    if not args.json:
        console.print(f"running in the sandbox of {unit}", highlight=False)
    return subprocess.run(cmd).returncode


def run(args: argparse.Namespace) -> int:
    if getattr(args, "as_service", False):
        return _run_as_service(args)
    settings, daqmx, valve, sensors = load_rig(args.config)
    cycles = args.cycles if args.cycles is not None else daqmx.hw_check.cycles
    if cycles < 10:
        raise CommandError(f"--cycles must be >= 10, got {cycles}")
    show = not getattr(args, "json", False)
    try:
        if show:
            with Progress(
                TextColumn("timing read+write"), BarColumn(), TextColumn("{task.completed}"),
                console=console, auto_refresh=False, transient=True,
            ) as bar:
                task = bar.add_task("rt", total=cycles)

                def progress(done: int) -> None:
                    bar.update(task, completed=done)
                    bar.refresh()

                report = hw_check(settings, daqmx, valve, sensors, cycles, progress,
                                  allow_simulated=args.allow_simulated)
        else:
            report = hw_check(settings, daqmx, valve, sensors, cycles,
                              allow_simulated=args.allow_simulated)
    except HalError as exc:
        raise CommandError(str(exc), 2) from None
    report["config"] = str(args.config)
    emit(args, report, lambda: _render(report))
    return 0 if report["ok"] else 1


def _mark(ok: bool) -> str:
    return "[green]ok[/]" if ok else "[bold red]FAIL[/]"


def _render(r: dict[str, Any]) -> None:
    t = Table(title=f"NI-DAQmx {r['driver_version']} devices")
    for col in ("name", "product type", "category", "chassis", "slot", "simulated"):
        t.add_column(col)
    for d in r["devices"]:
        t.add_row(
            d["name"], d["product_type"], d["category"], str(d["chassis"] or ""),
            str(d["slot"] or ""), "yes" if d["simulated"] else "no",
        )
    console.print(t)
    t = Table(title=f"layout ({r['config']})")
    t.add_column("check")
    t.add_column("")
    t.add_column("found")
    for c in r["checks"]:
        t.add_row(c["what"], _mark(c["ok"]), c["detail"])
    console.print(t)
    if r["sensors"] is not None:
        t = Table(title="sensors (one reading)")
        for col in ("sensor", "channel", "volts", "value", "plausible window"):
            t.add_column(col)
        for key, s in r["sensors"].items():
            t.add_row(
                key, s["channel"], f"{s['volts']:.4f} V", f"{s['value']:.4f} {s['unit']}",
                f"{s['plausible_V'][0]}..{s['plausible_V'][1]} V  {_mark(s['plausible'])}",
            )
        console.print(t)
    if r["round_trip"] is not None:
        st = r["round_trip"]
        t = Table(title=f"{st['cycles']} cycles paced at {r.get('paced_hz', 0):g} Hz")
        t.add_column("")
        for col in ("p50", "p99", "p99.9", "max", "mean"):
            t.add_column(col, justify="right")
        for name, key in (("read", "read"), ("write", "write"), ("read+write", "round_trip")):
            s = r.get(key) or st
            t.add_row(name, *(f"{s[k]:.0f} us" for k in ("p50_us", "p99_us", "p99_9_us",
                                                          "max_us", "mean_us")))
        console.print(t)
        for name, s in (r.get("io") or {}).items():
            console.print(
                f"{name}: fixed {s['fixed_us']:.0f} us, jitter mean {s['jitter_mean_us']:.0f} "
                f"us (p99 {s['jitter_p99_us']:.0f}), {s['stalls']} stalls (> "
                f"{STALL_EXCESS_US:g} us above the fixed part)"
                + (f", {s['stall_rate_hz']:.2f} per s, largest {s['stall_max_us']:.0f} us"
                   if s["stalls"] else ""), highlight=False)
        rec = r["recommended_rate_hz"]
        pct = round(100 * r["margin_frac"])
        console.print(
            f"recommended loop rate: [bold]{rec:g} Hz[/] (p99 tick, round trip + "
            f"{r['compute_us']:g} us, <= {pct} % of the period; stalls within the overrun "
            "budget, gap and rate)" if rec
            else "[bold red]no candidate rate passes the rate rule[/]", highlight=False)
        rule = r["rate_rule"]
        rp = rule["replay"]
        console.print(
            f"configured loop.rate_hz: {r['configured_rate_hz']:g} Hz "
            f"{_mark(r['configured_rate_ok'])}: {rp['overruns']} overruns "
            f"(at most {rp['max_consecutive_overruns']} in a row), largest gap "
            f"{rp['largest_gap_s'] * 1e3:.1f} ms" + (f" -- {rule['why']}" if rule["why"] else ""),
            highlight=False)
    verdict = "[green]all good[/]" if r["ok"] else "[bold red]problems found[/]"
    console.print(f"hw-check: {verdict}")
