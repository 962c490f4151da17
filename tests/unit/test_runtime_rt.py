"""RT set-up: applied when allowed, reported as degraded (never fatal) when refused."""

from __future__ import annotations

import gc
import os

import pytest

from pam_rt.runtime.rt import RtError, apply_rt, revert_rt
from pam_rt.settings import RtSettings


def test_refusals_are_reported_as_degraded_not_fatal():
    policy0 = os.sched_getscheduler(0)
    aff0 = os.sched_getaffinity(0)
    rep = apply_rt(RtSettings(priority=0, cpu=4095, mlock=False, gc_freeze=False,
                   cpu_dma_latency_us=None),
                   announce=False)
    try:
        assert rep.degraded
        assert any("affinity" in r for r in rep.reasons)
        assert "DEGRADED" in rep.summary()
        assert not rep.fifo
    finally:
        revert_rt(rep)
    assert os.sched_getscheduler(0) == policy0
    assert os.sched_getaffinity(0) == aff0


def test_lock_required_makes_a_refusal_fatal():
    with pytest.raises(RtError, match="lock_required"):
        apply_rt(RtSettings(priority=0, cpu=4095, mlock=False, gc_freeze=False,
                            cpu_dma_latency_us=None, lock_required=True), announce=False)


def test_gc_freeze_and_revert():
    assert gc.isenabled()
    rep = apply_rt(RtSettings(priority=0, cpu=None, mlock=False, gc_freeze=True,
                   cpu_dma_latency_us=None),
                   announce=False)
    try:
        assert rep.gc_frozen and not gc.isenabled() and gc.get_freeze_count() > 0
    finally:
        revert_rt(rep)
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_fifo_when_allowed_and_reverted(capsys):
    policy0 = os.sched_getscheduler(0)
    rep = apply_rt(RtSettings(priority=10, cpu=None, mlock=False, gc_freeze=False,
                   cpu_dma_latency_us=None))
    try:
        if rep.fifo:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == 10
        else:  # an unprivileged machine: refused, said so on stderr
            assert rep.degraded and any("SCHED_FIFO" in r for r in rep.reasons)
            assert "DEGRADED" in capsys.readouterr().err
    finally:
        revert_rt(rep)
    assert os.sched_getscheduler(0) == policy0


def test_cpu_dma_latency_is_held_while_applied():
    rep = apply_rt(RtSettings(priority=0, cpu=None, mlock=False, gc_freeze=False,
                              cpu_dma_latency_us=0), announce=False)
    try:
        if rep.dma_latency_us is not None:
            assert rep.dma_latency_us == 0 and not rep.degraded
            fd = rep._dma_fd
            assert os.readlink(f"/proc/self/fd/{fd}") == "/dev/cpu_dma_latency"
        else:
            assert rep.degraded and "/dev/cpu_dma_latency" in rep.reasons[0]
    finally:
        revert_rt(rep)
    assert rep._dma_fd is None


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_keep_off_cpu_leaves_the_loop_cpu_and_reports_the_old_mask():
    from pam_rt.runtime.rt import keep_off_cpu

    before = os.sched_getaffinity(0)
    cpu = max(before)
    try:
        old = keep_off_cpu(cpu)
        assert old == before
        assert os.sched_getaffinity(0) == before - {cpu}
        assert keep_off_cpu(cpu) is None  # already off it: nothing to restore
    finally:
        os.sched_setaffinity(0, before)
    assert keep_off_cpu(None) is None and os.sched_getaffinity(0) == before


def test_rt_skip_reason_applies_rt_to_a_paced_virtual_loop_only():
    from pam_rt.runtime.rt import MAX_FIFO_VIRTUAL_SPEED, rt_skip_reason

    assert rt_skip_reason(False, 0.0) is None  # real time: always
    assert rt_skip_reason(True, 1.0) is None  # paced: it sleeps between ticks
    assert rt_skip_reason(True, MAX_FIFO_VIRTUAL_SPEED) is None
    assert "flat out" in rt_skip_reason(True, 0.0)
    assert "too fast" in rt_skip_reason(True, 2 * MAX_FIFO_VIRTUAL_SPEED)
