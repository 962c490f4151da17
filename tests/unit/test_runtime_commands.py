"""`pam-rt latency` and `pam-rt bench loop` (short runs; numbers reported, not asserted)."""

from __future__ import annotations

import json

from pam_rt.cli import main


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
    assert set(d["rt"]) >= {"degraded", "reasons", "fifo", "mlock"}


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


def test_bench_loop_json(capsys):
    rc, d = run_json(capsys, ["bench", "loop", "--seconds", "1", "--baseline-seconds", "0.3",
                              "--no-rt", "--json"])
    assert rc == 0
    f = d["full"]
    assert f["ticks"] == 1000 and f["exit_code"] == 0 and f["hold_ack"] == "OK"
    # the loop let go at the end; on a loaded machine without RT the overrun budget may
    # have tripped, which must then be the reason
    assert f["final_state"] == "IDLE" or "overrun" in f["fault_reason"]
    assert f["exec_us"]["count"] == 1000 and f["exec_us"]["p50"] > 0
    assert d["baseline"]["lateness_us"]["count"] == 300
    # the drain process saw every record, in order
    assert d["ring"]["records_drained"] + d["ring"]["records_lost"] == 1000
    assert d["ring"]["records_lost"] == d["ring"]["overflows"] == 0 and d["ring"]["gaps"] == 0
    # the warm (back-to-back) run: closed-loop ticks only, timed, and not mixed into the
    # real-time run's histograms (which it shares with the status block)
    w = d["warm_exec_us"]
    assert w["count"] == 2800 and 0.0 < w["p50"] <= w["p99"] <= w["max"]
    assert sum(b["count"] for b in d["histogram_exec_us"]) == 1000
    assert set(d["acceptance"]) == {"zero_overruns", "zero_ring_overflows",
                                    "exec_p99_under_50us", "lateness_p99_within_1_5x_baseline"}


def test_bench_loop_refuses_a_rate_the_controller_was_not_designed_for(capsys):
    rc = main(["bench", "loop", "--seconds", "0.5", "--rate", "700", "--no-rt", "--json"])
    assert rc == 1
    assert "700" in json.loads(capsys.readouterr().out)["error"]
