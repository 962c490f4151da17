"""Test helpers of the real-time set-up (beside tests/helpers.py)."""

from __future__ import annotations

import os


def fifo_allowed() -> bool:
    """Whether this process may take SCHED_FIFO (root or RLIMIT_RTPRIO); left as it was."""
    try:
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, old[0], old[1])
        return True
    except OSError:
        return False
