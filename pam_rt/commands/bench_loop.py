"""``pam-rt bench loop``: the full control tick on the simulated rig, in real time, against
the empty tick in the same run.

As the daemon runs it: the twin in its own process (real time), the telemetry ring
drained by a second process every ``daemon.drain_interval_s`` (as the manager does), RT
set-up applied when allowed, the configuration's simulated I/O time (``hal.sim.io``).
The full tick (RemoteSimHal read, calibration, supervisor, cascade in HOLD, write,
telemetry record, status, mailbox) and the empty tick alternate in blocks of
``--block-seconds`` on one deadline grid, so both see the same host; after each empty
block, a burst of the same full tick back to back in lockstep (the twin in process)
measures its warm-cache cost on that same host.

Reported, with pass/fail marks against the targets (docs/realtime.md), never asserted:
lateness p99 full/empty <= 1.2, overrun rate full <= empty + 0.1 per s, execution time
p99 real time/warm <= 2.5, no ring overflow and no lost record; the missed slots and the
largest gap of each kind of tick; the read and write calls' time (fixed part, jitter,
stalls).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing as mp
import os
import signal
import subprocess
import uuid
from pathlib import Path

from rich.table import Table

from pam_rt.commands._bench_loop_run import (
    HOLD_ANGLE_RAD,
    WarmBursts,
    drain_main,
    io_summary,
    run_interleaved,
)
from pam_rt.commands._common import CommandError, console, emit
from pam_rt.commands.latency import (
    HIST_BIN_US,
    HIST_BINS,
    _rt_line,
    add_timing_args,
    buckets,
    check_timing_args,
    load_timing_settings,
    phase_summary,
    render_histogram,
    rt_begin,
    rt_end,
    tick_kind,
)
from pam_rt.runtime.loop import TimingStats

#: Targets (docs/realtime.md), reported next to the measurement.
TARGET_LATENESS_RATIO = 1.2
TARGET_OVERRUN_EXCESS_HZ = 0.1
TARGET_EXEC_COLD_OVER_WARM = 2.5
#: Default length of one block of full or empty ticks, s.
BLOCK_S = 0.5
#: Longest wait for the drain process to attach to the ring before the measurement, s.
DRAIN_ATTACH_TIMEOUT_S = 20.0


def register_bench(bsub: argparse._SubParsersAction) -> None:
    p = bsub.add_parser(
        "loop",
        help="full tick on the simulated rig at the loop rate, interleaved with the empty tick",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    add_timing_args(p, seconds=10.0)
    p.add_argument("--block-seconds", type=float, default=None, metavar="S",
                   help=f"length of one block of full or empty ticks (default {BLOCK_S:g}, "
                        "at most half of --seconds); --seconds is the whole run, half of it "
                        "each kind")
    p.add_argument("--controller", default=None, metavar="FILE",
                   help="controller YAML instead of control.controller (one designed for "
                        "--rate)")
    # SUPPRESS: do not override a --json given before the target (pam-rt bench --json loop)
    p.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                   help="print the result as JSON on stdout")
    p.set_defaults(func=run)


def _settings(args):
    settings, rate, spin = load_timing_settings(args)
    if settings.hal.backend != "sim":
        raise CommandError(f"{args.config}: bench loop runs on the simulated rig (hal.backend: "
                           f"sim), not {settings.hal.backend!r}")
    ls = dataclasses.replace(settings.loop, rate_hz=rate, spin_us=spin,
                             hist_bin_us=HIST_BIN_US, hist_bins=HIST_BINS)
    settings = dataclasses.replace(settings, loop=ls)
    if args.controller is not None:
        path = Path(args.controller)
        if not path.is_file():
            raise CommandError(f"--controller: no such file: {args.controller}")
        ctl = dataclasses.replace(settings.control, controller=str(path.absolute()))
        settings = dataclasses.replace(settings, control=ctl)
    return settings, rate, spin


def run(args) -> int:
    check_timing_args(args)
    block_s = args.block_seconds
    if block_s is None:
        block_s = min(BLOCK_S, args.seconds / 2)
    if not (math.isfinite(block_s) and 0.05 <= block_s <= args.seconds / 2):
        raise CommandError(f"--block-seconds must be within 0.05..{args.seconds / 2:g} (half "
                           f"of --seconds), got {block_s:g}")
    settings, rate, spin = _settings(args)

    from pam_rt.model.params import load_plant
    from pam_rt.runtime.control_loop import ControlLoop
    from pam_rt.runtime.loop import MonotonicClock
    from pam_rt.runtime.shm import AckCode, Cmd, ShmSet
    from pam_rt.twin import process as twin_process

    plant = load_plant(settings.calibration_dir)
    try:  # fail early and clearly if the controller does not fit the rate
        from pam_rt.control.factory import build_cascade

        cascade = build_cascade(plant, settings.control, 1.0 / rate)
        warm_cascade = build_cascade(plant, settings.control, 1.0 / rate)  # its own state
    except Exception as exc:  # noqa: BLE001 - ControllerError / ConfigError, one line
        raise CommandError(f"cannot build the controller at {rate:g} Hz: {exc} (--controller "
                           "FILE: one designed for that rate, see pam-rt synth)") from None

    block = max(1, int(round(block_s * rate)))
    blocks = max(1, int(round(args.seconds / 2 / block_s)))
    n_full = block * blocks
    prefix = f"pambench_{os.getpid()}_{uuid.uuid4().hex[:6]}"
    shm = ShmSet.create(prefix, settings.loop)
    empty = TimingStats(HIST_BIN_US, HIST_BINS)
    twin = hal = drain = stop = warm = None
    try:
        twin = subprocess.Popen(twin_process.command(args.config, prefix),
                                stderr=subprocess.DEVNULL)
        hal = twin_process.attach_remote(None, prefix, timeout_s=20.0, settings=settings,
                                         safe_on_open=True, io=True, frozen_wait=True)
        ctx = mp.get_context("fork")  # before the RT set-up: the child must not inherit it
        stop = ctx.Event()
        attached = ctx.Event()
        parent, child = ctx.Pipe(duplex=False)
        drain = ctx.Process(target=drain_main,
                            args=(shm.ring.name, settings.daemon.drain_interval_s, stop, child,
                                  settings.rt.cpu, attached),
                            daemon=True)
        drain.start()
        if not getattr(args, "json", False):
            console.print(f"bench loop: {args.seconds:g} s at {rate:g} Hz, full and empty "
                          f"tick alternating every {block / rate:g} s, a warm burst after each "
                          "empty block (twin process + drain process running) ...",
                          highlight=False)
        if not attached.wait(DRAIN_ATTACH_TIMEOUT_S):
            raise CommandError(f"the drain process did not attach to the ring within "
                               f"{DRAIN_ATTACH_TIMEOUT_S:g} s")
        warm = WarmBursts(settings, plant, warm_cascade, blocks)
        rep = rt_begin(settings, args.no_rt)
        rt_info = rep.as_dict()
        try:
            loop = ControlLoop(settings, plant, hal, shm, MonotonicClock(), cascade=cascade,
                               rt_report=rep)
            seq = shm.mailbox.post(Cmd.HOLD, [HOLD_ANGLE_RAD])
            rc = run_interleaved(loop, empty, block, blocks, warm)
            st = loop.stats
            full = {
                "lateness_us": phase_summary(st.lateness),
                "exec_us": phase_summary(st.exec),
                "period_us": phase_summary(st.period),
                "io_read_us": phase_summary(st.io_read),
                "io_write_us": phase_summary(st.io_write),
                **tick_kind(st, 1.0 / rate),
                "final_state": loop.sup.state.name,
                "fault_reason": loop.sup.fault_reason,
                "exit_code": rc,
            }
            ack = shm.mailbox.read_ack()
            full["hold_ack"] = None if ack is None or ack[0] != seq else AckCode(ack[1]).name
            io = io_summary(st, n_full / rate, hal)
            hist_late, hist_exec = buckets(st.lateness), buckets(st.exec)
            stop.set()
            drained = parent.recv() if parent.poll(10.0) else None
            drain.join(5)
        finally:
            rt_end(rep)
    finally:
        if warm is not None:
            warm.close()
        if stop is not None:
            stop.set()
        if hal is not None:
            hal.close()
        if twin is not None:
            twin.send_signal(signal.SIGTERM)
            try:
                twin.wait(5)
            except subprocess.TimeoutExpired:
                twin.kill()
                twin.wait()
        if drain is not None and drain.is_alive():
            drain.terminate()
        shm.close()

    data = {
        "rate_hz": rate,
        "seconds": args.seconds,
        "block_s": block / rate,
        "blocks": blocks,
        "spin_us": spin,
        "config": str(args.config),
        "controller": settings.control.controller,
        "io_model": settings.hal.sim.io.enabled,
        "rt": rt_info,
        "empty": {"lateness_us": phase_summary(empty.lateness),
                  "period_us": phase_summary(empty.period), **tick_kind(empty, 1.0 / rate)},
        "full": full,
        #: the same tick back to back in lockstep (no sleep between ticks), one burst
        #: after each empty block
        "warm": warm.summary(),
        "io": io,
        "ring": _ring(drained, n_full, blocks),
        #: ticks flagged as overrun in the telemetry (first 50): where the misses happened
        "overrun_ticks": None if drained is None else drained["overrun_ticks"],
        "histogram_lateness_us": hist_late,
        "histogram_exec_us": hist_exec,
    }
    data["ratios"], data["targets"] = _judge(data)
    data["rate_rule"] = _rate_rule(data, settings)
    emit(args, data, lambda: render(data))
    return 0


def _ring(drained: dict | None, n_full: int, blocks: int) -> dict:
    if drained is None:
        return {"overflows": None, "records_drained": None, "records_lost": None,
                "max_consecutive_overruns": None,
                "gaps": None, "unexpected_gaps": None, "max_batch": None, "fault_ticks": None}
    return {"overflows": drained["overflows"], "records_drained": drained["records"],
            "max_consecutive_overruns": drained["max_consecutive_overruns"],
            # full ticks run with a fault latched (valve safe, no cascade): a host that
            # froze the twin process for safety.stale_input_s ends the closed loop early
            "fault_ticks": drained["fault_ticks"],
            "records_lost": n_full - drained["records"], "gaps": drained["gaps"],
            # every empty block between two full ones makes one gap in the ticks
            "unexpected_gaps": drained["gaps"] - (blocks - 1),
            "max_batch": drained["max_batch"]}


def _rate_rule(d: dict, settings) -> dict:
    """hw-check's acceptance rule (:mod:`pam_rt.commands._rate_rule`) on what the full
    tick's loop counted itself: does this rate fit the (simulated) rig's tick?"""
    from pam_rt.commands._rate_rule import RateRule, judge_rate
    from pam_rt.settings.daqmx import HwCheckSettings

    f = d["full"]
    hw = settings.hal.daqmx.hw_check if settings.hal.daqmx is not None else HwCheckSettings()
    consecutive = d["ring"].get("max_consecutive_overruns")
    return judge_rate(d["rate_hz"], f["exec_us"]["p99"] * 1e-6, f["overrun_rate_hz"] or 0.0,
                      consecutive if consecutive is not None else f["overruns"],
                      f["largest_gap_s"] or 0.0, RateRule.from_settings(settings, hw))


def _div(a, b):
    return a / b if a is not None and b else None


def _judge(d: dict) -> tuple[dict, dict]:
    """The ratios, and each target as {limit, measured, met}."""
    e, f, w, r = d["empty"], d["full"], d["warm"], d["ring"]
    late = _div(f["lateness_us"]["p99"], e["lateness_us"]["p99"])
    over = _div(f["overrun_rate_hz"], e["overrun_rate_hz"])
    cold = _div(f["exec_us"]["p99"], w["exec_us"]["p99"])
    ratios = {"lateness_p99_full_over_empty": late, "overrun_rate_full_over_empty": over,
              "exec_p99_cold_over_warm": cold}
    limit_over = (e["overrun_rate_hz"] or 0.0) + TARGET_OVERRUN_EXCESS_HZ
    lost = (r["overflows"], r["records_lost"])
    targets = {
        "lateness_p99_full_over_empty": {"limit": TARGET_LATENESS_RATIO, "measured": late,
                                         "met": late is not None
                                         and late <= TARGET_LATENESS_RATIO},
        "overrun_rate_hz": {"limit": limit_over, "measured": f["overrun_rate_hz"],
                            "met": (f["overrun_rate_hz"] or 0.0) <= limit_over},
        "exec_p99_cold_over_warm": {"limit": TARGET_EXEC_COLD_OVER_WARM, "measured": cold,
                                    "met": cold is not None
                                    and cold <= TARGET_EXEC_COLD_OVER_WARM},
        "ring_overflows_and_lost_records": {"limit": 0, "measured": list(lost),
                                            "met": lost == (0, 0)},
    }
    return ratios, targets


def _ok(b: bool) -> str:
    return "[green]yes[/]" if b else "[bold red]no[/]"


def _f(x, fmt: str = ".2f") -> str:
    return "n/a" if x is None else format(x, fmt)


def render(data: dict) -> None:
    console.print(_rt_line(data["rt"]))
    e, f, w = data["empty"], data["full"], data["warm"]
    t = Table(title=f"bench loop at {data['rate_hz']:g} Hz: {data['seconds']:g} s, "
                    f"{data['blocks']} blocks of {data['block_s']:g} s of each tick")
    t.add_column("us")
    for c in ("p50", "p99", "p99.9", "max"):
        t.add_column(c, justify="right")
    rows = [
        ("lateness, empty tick", e["lateness_us"]),
        ("lateness, full tick", f["lateness_us"]),
        ("execution time, full tick", f["exec_us"]),
        ("  of which read", f["io_read_us"]),
        ("  of which write", f["io_write_us"]),
        ("execution time, back to back (warm)", w["exec_us"]),
        ("period, empty tick", e["period_us"]),
        ("period, full tick", f["period_us"]),
    ]
    for name, s in rows:
        t.add_row(name, *(f"{s[k]:.1f}" for k in ("p50", "p99", "p999", "max")))
    console.print(t)
    k = Table(title="each kind of tick")
    for c in ("", "ticks", "overruns", "per s", "missed slots", "largest gap"):
        k.add_column(c, justify="right" if c else "left")
    for name, s in (("empty", e), ("full", f)):
        gap = s["largest_gap_s"]
        k.add_row(name, str(s["ticks"]), str(s["overruns"]), _f(s["overrun_rate_hz"], ".3f"),
                  str(s["missed_slots"]), f"{_f(gap and gap * 1e3, '.1f')} ms")
    console.print(k)
    console.print(f"full tick ended in {f['final_state']}"
                  + (f" ({f['fault_reason']}; {data['ring']['fault_ticks']} ticks run in "
                     "FAULT)" if f["fault_reason"] else "")
                  + f"; warm: {w['ticks']} ticks in lockstep in {w['bursts']} bursts, "
                  f"{w['discarded']} discarded, {w['count']} closed-loop ticks timed, ended in "
                  f"{w['end_state']} (the twin's own work, p50 {w['plant_us']['p50']:.1f} us, "
                  "taken out)",
                  highlight=False)
    io = data["io"]
    if data["io_model"]:
        for name in ("read", "write"):
            s = io[name]
            console.print(
                f"{name}: fixed {_f(s['fixed_us'], '.0f')} us, jitter mean "
                f"{_f(s['jitter_mean_us'], '.0f')} us (p99 {_f(s['jitter_p99_us'], '.0f')}), "
                f"{s['stalls']} stalls (the model drew {s['model_stalls']}), largest "
                f"{_f(s['stall_max_us'], '.0f')} us above the fixed part", highlight=False)
    r = data["ring"]
    console.print(
        f"ring: {r['records_drained']} records drained, {r['records_lost']} lost, "
        f"overflows {r['overflows']}, unexpected gaps {r['unexpected_gaps']}", highlight=False)
    tt = Table(title="targets")
    tt.add_column("target")
    tt.add_column("measured", justify="right")
    tt.add_column("met")
    a = data["targets"]
    x = a["lateness_p99_full_over_empty"]
    tt.add_row("lateness p99 full / empty <= 1.2", f"{_f(x['measured'])} x", _ok(x["met"]))
    x = a["overrun_rate_hz"]
    tt.add_row(f"overrun rate <= empty + 0.1 /s ({x['limit']:.3f} /s)",
               f"{_f(x['measured'], '.3f')} /s", _ok(x["met"]))
    x = a["exec_p99_cold_over_warm"]
    tt.add_row("exec p99 real time / warm <= 2.5", f"{_f(x['measured'])} x", _ok(x["met"]))
    x = a["ring_overflows_and_lost_records"]
    tt.add_row("ring overflows / lost records = 0", "{} / {}".format(*x["measured"]),
               _ok(x["met"]))
    console.print(tt)
    rr = data["rate_rule"]
    console.print(f"rate rule (as hw-check): {data['rate_hz']:g} Hz "
                  + ("[green]fits[/]" if rr["ok"] else f"[bold red]does not fit[/]: {rr['why']}"))
    render_histogram(data["histogram_exec_us"], "execution time (full tick)")
