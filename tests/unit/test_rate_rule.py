"""The rate rule of hw-check and bench loop (pam_rt.commands._rate_rule) on synthetic tick
distributions: each case is one the old rule (p99.9 <= 0.5 x period) judged wrongly."""

from __future__ import annotations

import numpy as np
import pytest

from pam_rt.commands._rate_rule import RateRule, judge_samples, replay
from pam_rt.runtime.loop import FixedRateExecutor, TimingStats, VirtualClock

RULE = RateRule(margin_frac=0.5, overrun_budget=5, max_gap_s=0.25, max_overrun_rate_hz=1.0)
N = 100_000


def old_rule(tick_s: np.ndarray, rate_hz: float) -> bool:
    return bool(np.percentile(tick_s, 99.9) <= 0.5 / rate_hz)


def _usb_cycles(rate_hz: float, seed: int = 1) -> np.ndarray:
    """read + write as the default simulated USB model (docs/realtime.md): each call
    250 us + exponential jitter (mean 100 us) + a 3 ms stall at 0.2 per s; + 150 us of
    computation."""
    rng = np.random.default_rng(seed)
    p_stall = 0.2 / rate_hz  # per call: a Poisson process in wall time, one call per tick
    calls = 250e-6 + rng.exponential(100e-6, (N, 2)) + 3e-3 * (rng.random((N, 2)) < p_stall)
    return calls.sum(axis=1) + 150e-6


def test_usb_stalls_at_250_hz_are_tolerated_though_they_fill_the_p999():
    """The case that made the old rule wrong: one 3 ms stall overruns at most one tick."""
    x = _usb_cycles(250.0)
    assert not old_rule(x, 250.0)  # p99.9 ~ 3.9 ms > 2 ms
    v = judge_samples(x, 250.0, RULE)
    assert v["ok"], v["why"]
    assert v["replay"]["max_consecutive_overruns"] <= 2
    assert v["checks"]["tick_p99_s"]["measured"] < 2e-3


def test_usb_at_1_khz_has_no_headroom():
    v = judge_samples(_usb_cycles(1000.0), 1000.0, RULE)
    assert not v["ok"] and "p99 tick" in v["why"]


def test_a_tail_between_p99_and_p999_below_the_period_costs_nothing():
    x = np.full(N, 300e-6)
    x[::200] = 700e-6  # 0.5 % of the ticks at 0.7 ms: over half the period, under one
    assert not old_rule(x, 1000.0)
    v = judge_samples(x, 1000.0, RULE)
    assert v["ok"] and v["replay"]["overruns"] == 0, v


def test_rare_long_stalls_are_a_timing_gap_the_p999_does_not_see():
    x = np.full(N, 200e-6)
    x[np.arange(1, 21) * 4000] = 0.3  # 20 stalls of 300 ms: 0.02 % of the ticks
    assert old_rule(x, 1000.0)
    v = judge_samples(x, 1000.0, RULE)
    assert not v["ok"] and not v["checks"]["largest_gap_s"]["ok"]
    assert "loop.max_gap_s" in v["why"]


def test_stalls_too_frequent_for_the_allowed_overrun_rate():
    x = np.full(N, 200e-6)
    x[np.arange(90) * 1100 + 7] = 2.5e-3  # 0.09 %: each overruns its tick and the next
    assert old_rule(x, 1000.0)
    v = judge_samples(x, 1000.0, RULE)
    assert v["replay"]["overruns"] == 180
    assert not v["ok"] and not v["checks"]["overrun_rate_hz"]["ok"], v
    assert v["checks"]["overrun_rate_hz"]["measured"] == pytest.approx(1.8, rel=0.01)


def test_a_cluster_of_overruns_reaching_the_budget_fails():
    x = np.full(N, 200e-6)
    x[5000:5005] = 1.5e-3  # five slow ticks in a row: FAULT OVERRUN on the rig
    assert old_rule(x, 1000.0)
    v = judge_samples(x, 1000.0, RULE)
    assert v["replay"]["max_consecutive_overruns"] >= RULE.overrun_budget
    assert not v["ok"] and "loop.overrun_budget" in v["why"]
    x[5002:5004] = 200e-6  # broken up (the late ticks catch up): runs below the budget
    v = judge_samples(x, 1000.0, RULE)
    assert v["ok"] and v["replay"]["max_consecutive_overruns"] < RULE.overrun_budget, v


@pytest.mark.parametrize("seed", [3, 4])
def test_replay_counts_as_the_executor_does(seed):
    """The replay against the loop's own FixedRateExecutor, ticks taking their time on a
    virtual clock: the same overruns, missed slots and largest gap."""
    rng = np.random.default_rng(seed)
    x = rng.exponential(300e-6, 3000) + 4e-3 * (rng.random(3000) < 0.01)
    clock = VirtualClock()
    st = TimingStats()
    ex = FixedRateExecutor(1e-3, clock, stats=st)
    ex.start(0.0)
    run = max_run = 0
    for xi in x:
        ex.wait()
        clock.advance(float(xi))
        if ex.done():
            run += 1
            max_run = max(max_run, run)
        else:
            run = 0
    r = replay(x, 1000.0)
    assert r["overruns"] == st.overruns and r["missed_slots"] == st.missed_slots
    assert r["max_consecutive_overruns"] == max_run
    assert r["largest_gap_s"] == pytest.approx(st.largest_gap_s)
