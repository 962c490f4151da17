"""Does a loop rate fit the tick? The acceptance rule of ``pam-rt hw-check`` and of
``pam-rt bench loop`` (one rule, so the rig and the simulated rig are judged alike).

The old rule ("p99.9 of the I/O round trip <= half the period") mixed two questions and
answered both badly: one 3 ms USB stall in a thousand calls rejected 250 Hz although it
overruns a single tick, and a stall rarer than one in a thousand passed unseen however
long it was. The rule asks them apart:

1. **Headroom**: the tick's p99 busy time (I/O + computation) is at most
   ``margin_frac`` x the period: the common tick leaves the rest of its period free.
2. **Stalls the loop tolerates**, from the ticks replayed in order on the rate's deadline
   grid with the loop's skip policy (:func:`replay`): a tick longer than one period
   overruns (and, longer than two, the next tick finds missed slots and overruns too);
   the longest run of consecutive overruns stays below ``loop.overrun_budget`` (which
   would latch FAULT OVERRUN); the largest gap between two served deadlines stays below
   ``loop.max_gap_s`` (FAULT TIMING_GAP); and the overruns per second stay at most
   ``max_overrun_rate_hz``.

The rule is a pure function of measured quantities: ``hw-check`` replays its timed
read+write cycles plus the tick's computation (``hal.daqmx.hw_check.compute_us``);
``bench loop`` feeds what its loop counted itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RateRule", "replay", "judge_rate", "judge_samples"]


@dataclass(frozen=True)
class RateRule:
    """The limits (see the module docstring): ``margin_frac`` of the period for the p99
    tick, ``overrun_budget`` consecutive overruns (``loop.overrun_budget``), ``max_gap_s``
    [s] (``loop.max_gap_s``), ``max_overrun_rate_hz`` [1/s]."""

    margin_frac: float = 0.5
    overrun_budget: int = 5
    max_gap_s: float = 0.25
    max_overrun_rate_hz: float = 1.0

    @classmethod
    def from_settings(cls, settings, hw_check) -> RateRule:
        """From a configuration (``loop``) and its ``hal.daqmx.hw_check`` section (or the
        defaults of :class:`~pam_rt.settings.daqmx.HwCheckSettings`)."""
        return cls(margin_frac=hw_check.margin_frac,
                   overrun_budget=settings.loop.overrun_budget,
                   max_gap_s=settings.loop.max_gap_s,
                   max_overrun_rate_hz=hw_check.max_overrun_rate_hz)


def replay(tick_s: np.ndarray, rate_hz: float) -> dict:
    """Replay ticks of busy time ``tick_s`` [s] (in the order they ran) on the deadline
    grid of ``rate_hz`` with the skip policy, as :class:`~pam_rt.runtime.loop.
    FixedRateExecutor` serves them: a tick starts at its deadline or, if the previous one
    ran past it, at once in the latest slot whose deadline has passed (the rest missed).

    Returns ``overruns`` (ticks that ended past the next deadline or found missed slots,
    as the executor counts them), ``max_consecutive_overruns``, ``missed_slots``,
    ``largest_gap_s`` (between two served deadlines) and ``duration_s`` (the grid time
    the ticks took).
    """
    period = 1.0 / rate_hz
    x = np.asarray(tick_s, dtype=np.float64)
    deadline = 0.0
    end_prev = 0.0
    overruns = run = max_run = missed_total = 0
    largest = period
    nxt = 0.0
    for i in range(x.size):
        wake = nxt if end_prev <= nxt else end_prev
        late = wake - nxt
        missed = int(late / period) if late >= period else 0
        deadline = nxt + missed * period
        if i:
            gap = (1 + missed) * period
            if gap > largest:
                largest = gap
        missed_total += missed
        nxt = deadline + period
        end_prev = wake + x[i]
        if end_prev > nxt or missed:
            overruns += 1
            run += 1
            if run > max_run:
                max_run = run
        else:
            run = 0
    return {"overruns": overruns, "max_consecutive_overruns": max_run,
            "missed_slots": missed_total, "largest_gap_s": largest,
            "duration_s": max(nxt, end_prev)}


def judge_rate(rate_hz: float, tick_p99_s: float, overrun_rate_hz: float,
               max_consecutive_overruns: int, largest_gap_s: float, rule: RateRule) -> dict:
    """The rule on measured quantities: ``{"ok", "checks": {name: {"limit", "measured",
    "ok"}}, "why"}`` (``why``: the failed checks, worded; empty when ok)."""
    period = 1.0 / rate_hz
    checks = {
        "tick_p99_s": (rule.margin_frac * period, tick_p99_s,
                       f"p99 tick {tick_p99_s * 1e3:.2f} ms > {rule.margin_frac:g} x the "
                       f"{period * 1e3:g} ms period"),
        "max_consecutive_overruns": (rule.overrun_budget - 1, max_consecutive_overruns,
                                     f"{max_consecutive_overruns} consecutive overruns reach "
                                     f"loop.overrun_budget {rule.overrun_budget}"),
        "largest_gap_s": (rule.max_gap_s, largest_gap_s,
                          f"a {largest_gap_s * 1e3:.1f} ms gap reaches loop.max_gap_s "
                          f"{rule.max_gap_s * 1e3:g} ms"),
        "overrun_rate_hz": (rule.max_overrun_rate_hz, overrun_rate_hz,
                            f"{overrun_rate_hz:.2f} overruns per s > "
                            f"{rule.max_overrun_rate_hz:g} per s"),
    }
    out = {}
    why = []
    for name, (limit, measured, text) in checks.items():
        ok = measured < limit if name == "largest_gap_s" else measured <= limit
        out[name] = {"limit": limit, "measured": measured, "ok": bool(ok)}
        if not ok:
            why.append(text)
    return {"rate_hz": rate_hz, "ok": not why, "checks": out, "why": "; ".join(why)}


def judge_samples(tick_s: np.ndarray, rate_hz: float, rule: RateRule) -> dict:
    """:func:`judge_rate` on ticks of busy time ``tick_s`` [s] in the order they ran,
    replayed on the rate's grid (:func:`replay`, whose figures are included)."""
    x = np.asarray(tick_s, dtype=np.float64)
    r = replay(x, rate_hz)
    rate = r["overruns"] / r["duration_s"] if r["duration_s"] > 0 else 0.0
    verdict = judge_rate(rate_hz, float(np.percentile(x, 99)) if x.size else 0.0, rate,
                         r["max_consecutive_overruns"], r["largest_gap_s"], rule)
    verdict["replay"] = r
    return verdict
