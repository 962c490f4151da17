"""`pam-rt latency` and `pam-rt bench loop` (short runs; numbers reported, not asserted)."""

from __future__ import annotations

import json

import pytest

from pam_rt.cli import main
from pam_rt.config import dump, load_raw
from tests.paths import REPO_ROOT, with_checkout_paths


def run_json(capsys, argv):
    rc = main(argv)
    out = capsys.readouterr().out
    return rc, json.loads(out)


def test_latency_json(capsys):
    rc, d = run_json(capsys, ["latency", "--seconds", "0.3", "--rate", "500", "--json"])
    assert rc == 0
    assert d["rate_hz"] == 500.0
    assert d["lateness_us"]["count"] == 150
    assert 0.0 <= d["lateness_us"]["p50"] <= d["lateness_us"]["p99"] <= d["lateness_us"]["max"]
    assert sum(b["count"] for b in d["histogram_lateness_us"]) == 150
    # lateness stays below a period under the skip policy: the period's max shows a stall
    assert d["largest_gap_s"] == max(d["period_us"]["max"] * 1e-6, 1 / 500.0)
    assert d["ticks"] == 150 and d["overrun_rate_hz"] == pytest.approx(d["overruns"] / 0.3)
    assert set(d["rt"]) >= {"degraded", "reasons", "fifo", "mlock"}
    # a stall shows in the largest gap (>= one period) and the period max, never in lateness
    assert d["largest_gap_s"] >= 0.002 - 1e-12
    assert d["period_max_us"] == d["period_us"]["max"]


def test_latency_rejects_bad_arguments(capsys):
    assert main(["latency", "--seconds", "-1", "--json"]) == 1
    assert "--seconds" in json.loads(capsys.readouterr().out)["error"]


def test_latency_refuses_a_spin_the_kernel_would_throttle(capsys):
    assert main(["latency", "--seconds", "0.2", "--spin-us", "950", "--json"]) == 1
    assert "throttled" in json.loads(capsys.readouterr().out)["error"]


def test_latency_human_output(capsys):
    assert main(["latency", "--seconds", "0.2", "--no-rt"]) == 0
    out = capsys.readouterr().out
    assert "wake-up lateness" in out and "histogram" in out and "RT degraded" in out
    assert "largest gap" in out and "period max" in out


def _bench_config(path, tmp_path) -> str:
    """``path`` with an overrun budget a loaded machine cannot trip: without RT (--no-rt),
    with a CPU hog on each CPU, the loop overruns, which is the host's doing, not the
    bench's, and the only right end is then still the loop letting go (IDLE).
    safety.stale_input_s stays as configured: the twin process runs at its own FIFO
    priority (hal.sim.priority), and a read waits for a twin the host froze
    (hal.sim.frozen_twin_wait_s) instead of returning frozen inputs."""
    cfg = with_checkout_paths(load_raw(path))
    cfg["loop"]["overrun_budget"] = 100000
    dump(cfg, tmp_path / "bench.yaml")
    return str(tmp_path / "bench.yaml")


def test_bench_loop_json(capsys, tmp_path, sim_config):
    rc, d = run_json(capsys, ["bench", "loop", "--seconds", "2", "--block-seconds", "0.25",
                              "--config", _bench_config(sim_config, tmp_path), "--no-rt",
                              "--json"])
    assert rc == 0
    f, e = d["full"], d["empty"]
    # interleaved: 4 blocks of 250 full ticks, each followed by 250 empty ticks
    assert d["blocks"] == 4 and d["block_s"] == 0.25
    assert f["ticks"] == e["ticks"] == 1000
    assert f["exit_code"] == 0 and f["hold_ack"] == "OK"
    assert f["final_state"] == "IDLE" and f["fault_reason"] == "", f
    assert f["exec_us"]["count"] == 1000 and f["exec_us"]["p50"] > 0
    assert e["lateness_us"]["count"] == 1000 and f["lateness_us"]["count"] == 1000
    # every wake-up but the first has a period, across the block boundaries too, except
    # the first after each of the 3 warm bursts between blocks (the bench's own work)
    assert f["period_us"]["count"] + e["period_us"]["count"] == 1999 - 3
    assert f["io_read_us"]["count"] == f["io_write_us"]["count"] == 1000
    for kind in (e, f):
        assert kind["overrun_rate_hz"] == pytest.approx(kind["overruns"] / 1.0)
        assert kind["largest_gap_s"] >= 1e-3 and kind["missed_slots"] >= 0
    # the drain process saw every record, in order: one jump per empty block in between
    r = d["ring"]
    assert r["records_drained"] + r["records_lost"] == 1000
    assert r["records_lost"] == r["overflows"] == 0 and r["gaps"] == 3
    assert r["unexpected_gaps"] == 0 and r["fault_ticks"] == 0
    # a tick the telemetry flags as late is one the loop counted as an overrun
    assert len(d["overrun_ticks"]) <= min(50, f["overruns"])
    # the warm (back-to-back) run in lockstep, one burst after each empty block (the same
    # host as the real-time blocks): a consistent plant, so every tick after the discarded
    # ones (the hold settling, the first few of each burst) is a closed-loop tick, timed,
    # and the loop still holds at the end
    w = d["warm"]
    assert (w["bursts"], w["per_burst"], w["discarded"]) == (4, 750, 200 + 4 * 3), w
    # (a burst is cut at BURST_MAX_S: a loaded host may not fit 750 ticks in it)
    assert 200 + 4 * 10 <= w["ticks"] <= 200 + 4 * 750, w
    assert w["count"] == w["ticks"] - w["discarded"], w
    assert w["end_state"] == "HOLD" and w["fault_reason"] == "", w
    assert 0.0 < w["exec_us"]["p50"] <= w["exec_us"]["p99"] <= w["exec_us"]["max"]
    assert sum(b["count"] for b in d["histogram_exec_us"]) == 1000
    ratios = d["ratios"]
    assert ratios["lateness_p99_full_over_empty"] == pytest.approx(
        f["lateness_us"]["p99"] / e["lateness_us"]["p99"])
    assert ratios["exec_p99_cold_over_warm"] == pytest.approx(
        f["exec_us"]["p99"] / w["exec_us"]["p99"])
    t = d["targets"]
    assert set(t) == {"lateness_p99_full_over_empty", "overrun_rate_hz",
                      "exec_p99_cold_over_warm", "ring_overflows_and_lost_records"}
    assert t["overrun_rate_hz"]["limit"] == pytest.approx(e["overrun_rate_hz"] + 0.1)
    assert t["overrun_rate_hz"]["met"] == (f["overrun_rate_hz"] <= e["overrun_rate_hz"] + 0.1)
    assert t["ring_overflows_and_lost_records"]["met"] is True
    assert d["io_model"] is False and d["io"]["model"] is False
    # hw-check's rate rule on the loop's own counts (reported, not a target here)
    rr = d["rate_rule"]
    assert rr["rate_hz"] == 1000.0 and set(rr["checks"]) == {
        "tick_p99_s", "max_consecutive_overruns", "largest_gap_s", "overrun_rate_hz"}
    assert rr["checks"]["tick_p99_s"]["measured"] == pytest.approx(f["exec_us"]["p99"] * 1e-6)
    assert 0 <= r["max_consecutive_overruns"] <= f["overruns"]
    assert rr["checks"]["max_consecutive_overruns"]["measured"] == r["max_consecutive_overruns"]
    assert rr["ok"] == all(c["ok"] for c in rr["checks"].values())


@pytest.mark.slow
def test_bench_loop_on_the_simulated_usb_rig(capsys, tmp_path):
    """config/sim_usb.yaml at its 250 Hz: the read and write calls take their round trip,
    shown as phases of the tick and described as the I/O model is."""
    cfg = _bench_config(REPO_ROOT / "config" / "sim_usb.yaml", tmp_path)
    rc, d = run_json(capsys, ["bench", "loop", "--seconds", "1", "--block-seconds", "0.1",
                              "--config", cfg, "--no-rt", "--json"])
    assert rc == 0 and d["rate_hz"] == 250.0 and d["io_model"] is True
    f = d["full"]
    assert f["ticks"] == 125 and (f["final_state"], f["fault_reason"]) == ("IDLE", ""), f
    # the fixed part of each call (250 us) is spent where the driver spends it
    assert f["io_read_us"]["p50"] >= 250.0 and f["io_write_us"]["p50"] >= 250.0
    assert f["exec_us"]["p50"] >= 500.0
    for name in ("read", "write"):
        assert d["io"][name]["fixed_us"] >= 245.0 and d["io"][name]["calls"] == 125
        assert d["io"][name]["model_stalls"] >= 0
    w = d["warm"]
    # each burst cut at BURST_MAX_S (a lockstep tick pays its simulated round trips, and
    # without RT each of its sleeps may wait behind the host's load for 10-30 ms)
    assert w["bursts"] == 5 and w["count"] == w["ticks"] - w["discarded"] >= 5, w
    assert w["end_state"] == "HOLD", w


def test_bench_loop_refuses_a_rate_the_controller_was_not_designed_for(capsys):
    rc = main(["bench", "loop", "--seconds", "0.5", "--rate", "700", "--no-rt", "--json"])
    assert rc == 1
    err = json.loads(capsys.readouterr().out)["error"]
    assert "700" in err and "--controller" in err


def test_bench_loop_refuses_a_block_longer_than_half_the_run(capsys):
    rc = main(["bench", "loop", "--seconds", "1", "--block-seconds", "0.6", "--no-rt",
               "--json"])
    assert rc == 1
    assert "--block-seconds" in json.loads(capsys.readouterr().out)["error"]
