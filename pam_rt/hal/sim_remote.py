"""The twin in its own process, seen through the HAL: :class:`RemoteSimHal`.

``pam_rt.twin.process`` runs the twin in real time and owns one shared-memory segment,
``<prefix>_twin``. That process plays the hardware: the NI 9269 keeps its last output
when the program driving it dies, and so does the twin process (it keeps applying the
last commanded valve voltage). Any number of :class:`RemoteSimHal` clients may attach:
the control process drives the valve through one; the manager keeps another for its
fallback safe write after the control process died.

Segment layout (8-byte words, then two text areas), shared by both sides:

======  ===================  =====================================================
word    name                 meaning
======  ===================  =====================================================
0       magic                layout version
1       pid                  twin process id
2       ready                0 starting, 1 running, 2 stopped
3       heartbeat            twin loop iterations (advances every ~0.25 ms)
4       sensor_seq           seqlock over words 5-7 and 10-13
5, 6    v_p, v_theta         transducer volts, as the NI 9205 would read them
7       t_plant              plant time of that sample, s
8       u_cmd                valve voltage last commanded by a client, V
9       u_count              reserved
10      u_applied            voltage the simulated valve really applies, V
11-13   theta, omega, p_bar  plant state (rad, rad/s, bar gauge), for tests
14, 15  read_err, write_err  injected HAL errors still to raise (-1 = until cleared)
16-19   fault_req_seq, fault_ack_seq, fault_ack_code, fault_lock
20      shutdown             a client asks the twin process to exit
21      rt_priority          the twin's SCHED_FIFO priority (0: default scheduler)
22      substep_ns           the twin loop's step, ns
======  ===================  =====================================================

Then a fault request (JSON ``{"op": "inject"|"clear", "name": ..., "kw": {...}}``) and
the twin's acknowledgement text.
"""

from __future__ import annotations

import json
import math
import mmap
import os
import struct
import time

import numpy as np

from pam_rt.hal.base import AI_ANGLE, AI_PRESSURE, Hal, HalError, HalFault, clamped_volts
from pam_rt.hal.sim_faults import FAULT_NAMES, FaultParamError, check_fault
from pam_rt.hal.sim_io import IoModel
from pam_rt.settings.sim import IoSettings

try:
    import _posixshmem
except ImportError:  # pragma: no cover - non-POSIX
    _posixshmem = None

__all__ = ["RemoteSimHal", "twin_segment_name", "TwinLayout", "TWIN_STALE_CODE", "TWIN_STALE_S"]

#: HalFault code when the twin process stops responding (as NI's "device lost").
TWIN_STALE_CODE = -201003
#: A twin whose loop has not advanced for this long is declared gone, s. Generous: a
#: virtual machine can stall a vCPU for 50-150 ms now and then (docs/realtime.md; the
#: twin then resumes and catches up); a dead twin is still caught within half a second.
TWIN_STALE_S = 0.5
#: A heartbeat unchanged for this many of the twin's steps means its process is not
#: running (frozen by the host), not merely between two steps.
FROZEN_AFTER_STEPS = 3
#: How often a read waiting for a frozen twin looks again, s.
FROZEN_POLL_S = 5e-5


def twin_segment_name(prefix: str) -> str:
    return f"{prefix}_twin"


class TwinLayout:
    """Word indices and sizes of the twin segment (see the module docstring)."""

    MAGIC_VALUE = 0x50414D5457494E01
    MAGIC, PID, READY, HEARTBEAT, SENSOR_SEQ = 0, 1, 2, 3, 4
    V_P, V_THETA, T_PLANT = 5, 6, 7
    U_CMD, U_COUNT, U_APPLIED = 8, 9, 10
    THETA, OMEGA, P_BAR = 11, 12, 13
    READ_ERR, WRITE_ERR = 14, 15
    FAULT_REQ_SEQ, FAULT_ACK_SEQ, FAULT_ACK_CODE, FAULT_LOCK = 16, 17, 18, 19
    SHUTDOWN = 20
    #: The twin's SCHED_FIFO priority (0: the default scheduler), its step in ns.
    RT_PRIORITY, SUBSTEP_NS = 21, 22
    WORDS = 32
    REQ_OFF = WORDS * 8
    REQ_BYTES = 2048
    ACK_OFF = REQ_OFF + REQ_BYTES
    ACK_BYTES = 512
    SIZE = ACK_OFF + ACK_BYTES


_unpack_q = struct.Struct("<q").unpack_from
_pack_d = struct.Struct("<d").pack_into
#: ready, heartbeat, sensor_seq, v_p, v_theta (words 2..6)
_unpack_head = struct.Struct("<qqqdd").unpack_from
_OFF_READY = TwinLayout.READY * 8
_OFF_SEQ = TwinLayout.SENSOR_SEQ * 8
_OFF_READ_ERR = TwinLayout.READ_ERR * 8
_OFF_WRITE_ERR = TwinLayout.WRITE_ERR * 8
_OFF_U_CMD = TwinLayout.U_CMD * 8


class _Mapping:
    """An attached (not owned) POSIX shared-memory segment."""

    def __init__(self, name: str):
        if _posixshmem is None:  # pragma: no cover
            raise OSError("POSIX shared memory not available")
        fd = _posixshmem.shm_open("/" + name, os.O_RDWR, mode=0o600)
        try:
            self.mm = mmap.mmap(fd, os.fstat(fd).st_size)
        finally:
            os.close(fd)
        self.buf = memoryview(self.mm)

    def close(self) -> None:
        # no explicit unmap: views into it would dangle; it goes with the last view
        self.buf = None
        self.mm = None


class RemoteSimHal(Hal):
    """HAL backend talking to the twin process ``pam_rt.twin.process``.

    ``prefix``: the daemon's shm prefix; ``safe_voltage`` [V] and ``v_min``/``v_max``
    from calibration/valve.yaml. ``open()`` attaches (waiting up to ``attach_timeout_s``
    for the twin to run) and, if ``safe_on_open``, writes the safe voltage. ``read``
    never blocks; it raises :class:`HalFault` when the twin's loop has not advanced for
    ``stale_s`` (the process died or hangs) or when a ``read_error`` is injected.
    ``io``: ``hal.sim.io``; when enabled, every read and write blocks for a simulated USB
    round trip (:mod:`pam_rt.hal.sim_io`) and the data changes hands halfway through.
    ``frozen_wait_s`` (``hal.sim.frozen_twin_wait_s``; the control process's): a read that
    finds the twin's heartbeat unchanged for ``frozen_after_s`` (``hal.sim.
    frozen_twin_after_s``) and :data:`FROZEN_AFTER_STEPS` of its steps (its process
    frozen by the host) waits up to ``frozen_wait_s`` for the next sample, as a read of
    the rig's hardware blocks rather than return an old sample; one that waited in vain
    does not wait again until the heartbeat moves (a stopped twin is caught as above).
    ``frozen_waits`` counts the waits, ``frozen_wait_max_s`` is the longest.
    """

    name = "sim-remote"

    def __init__(
        self,
        prefix: str,
        safe_voltage: float,
        v_min: float = 0.0,
        v_max: float = 10.0,
        *,
        stale_s: float = TWIN_STALE_S,
        attach_timeout_s: float = 10.0,
        safe_on_open: bool = True,
        io: IoSettings | None = None,
        frozen_wait_s: float = 0.0,
        frozen_after_s: float = 0.005,
    ):
        super().__init__()
        self.prefix = prefix
        self.safe_voltage = float(safe_voltage)
        self._v_min, self._v_max = float(v_min), float(v_max)
        self.stale_s = float(stale_s)
        self.attach_timeout_s = float(attach_timeout_s)
        self.safe_on_open = safe_on_open
        self._map: _Mapping | None = None
        self._buf = None
        self._vp = self._va = math.nan
        self._last_read = 0.0
        #: Reads that found the twin mid-update and returned its previous sample.
        self.unstable_reads = 0
        self.f: np.ndarray | None = None
        self.i: np.ndarray | None = None
        self._hb = -1
        self._hb_t = 0.0
        self._mono = time.monotonic
        #: Simulated I/O time of the reads and writes (None: off).
        self.io = IoModel.from_settings(io)
        self.frozen_wait_s = float(frozen_wait_s)
        self.frozen_after_s = float(frozen_after_s)
        self._frozen_after_s = math.inf  # with the twin's step, at open
        self._gave_up = False
        self.frozen_waits = 0
        self.frozen_wait_max_s = 0.0

    # -------------------------------------------------------------- lifecycle
    def open(self) -> None:
        name = twin_segment_name(self.prefix)
        deadline = time.monotonic() + self.attach_timeout_s
        L = TwinLayout
        while True:
            try:
                m = _Mapping(name)
                f = np.ndarray((L.WORDS,), np.float64, buffer=m.buf)
                i = f.view(np.int64)
                if int(i[L.MAGIC]) == L.MAGIC_VALUE and int(i[L.READY]) == 1:
                    break
                del f, i
                m.close()
            except (FileNotFoundError, ValueError):
                pass  # not there yet, or created but not yet sized (mmap of an empty file)
            if time.monotonic() >= deadline:
                raise HalError(
                    f"twin process (shared memory {name!r}) not running after "
                    f"{self.attach_timeout_s:g} s"
                )
            time.sleep(0.01)
        self._map, self.f, self.i = m, f, i
        self._buf = m.buf
        self._req = np.ndarray((L.REQ_BYTES,), np.uint8, buffer=m.buf, offset=L.REQ_OFF)
        self._ack = np.ndarray((L.ACK_BYTES,), np.uint8, buffer=m.buf, offset=L.ACK_OFF)
        self._hb = int(i[L.HEARTBEAT])
        self._hb_t = time.monotonic()
        step_s = int(i[L.SUBSTEP_NS]) * 1e-9
        self._frozen_after_s = (max(FROZEN_AFTER_STEPS * step_s, self.frozen_after_s)
                                if step_s > 0 else math.inf)
        self._open = True
        if self.safe_on_open:
            self.write(self.safe_voltage)

    def close(self) -> None:
        """Write the safe voltage (best effort) and detach. The twin keeps running."""
        if self._map is None:
            self._open = False
            return
        self.write_safe()
        self._open = False
        self.f = self.i = self._req = self._ack = self._buf = None
        self._map.close()
        self._map = None

    # -------------------------------------------------------------- per tick
    def read(self, out) -> None:
        """Latest transducer volts into out[0:2]; never blocks."""
        buf = self._buf
        if buf is None:
            raise HalError("RemoteSimHal.read() before open()")
        io = self.io
        if io is not None:
            io.begin_read()
        # struct reads: one C call per group of words, far cheaper than numpy items
        if _unpack_q(buf, _OFF_READ_ERR)[0] != 0:
            self._consume_error(TwinLayout.READ_ERR, "read")
        ready, hb, s1, vp, va = _unpack_head(buf, _OFF_READY)
        if ready != 1:
            raise HalFault("twin process stopped", code=TWIN_STALE_CODE)
        now = self._mono()
        if hb == self._hb and now - self._hb_t > self._frozen_after_s and self.frozen_wait_s:
            hb, s1, vp, va, now = self._wait_unfrozen(buf, hb, s1, vp, va, now)
        if hb != self._hb or now - self._last_read > 0.5 * self.stale_s:
            # (a reader that was itself stalled -- the whole machine froze -- restarts the
            # watch instead of blaming the twin)
            if hb != self._hb:
                self._gave_up = False
            self._hb = hb
            self._hb_t = now
        elif now - self._hb_t > self.stale_s:
            raise HalFault(
                f"twin process stopped responding (no update for {now - self._hb_t:.3f} s)",
                code=TWIN_STALE_CODE,
            )
        self._last_read = now
        # a few tries; many only before the first sample (there is no previous one yet)
        for _ in range(3 if self._vp == self._vp else 10000):
            if not s1 & 1 and _unpack_q(buf, _OFF_SEQ)[0] == s1:
                self._vp = vp
                self._va = va
                break
            ready, hb, s1, vp, va = _unpack_head(buf, _OFF_READY)
        else:
            # the twin was preempted mid-update: use its previous sample (<= one twin
            # step old) rather than wait; a twin that stays stuck is caught as stale above
            self.unstable_reads += 1
        out[AI_PRESSURE] = self._vp
        out[AI_ANGLE] = self._va
        if io is not None:
            io.end()

    def _wait_unfrozen(self, buf, hb, s1, vp, va, now):
        """The twin has not stepped for a while: wait (sleeping) for its next sample, up to
        ``frozen_wait_s``, unless a wait already ran out since it last stepped."""
        if self._gave_up:
            return hb, s1, vp, va, now
        t0 = now
        end = now + self.frozen_wait_s
        mono = self._mono
        while now < end:
            time.sleep(FROZEN_POLL_S)
            r, h, s1, vp, va = _unpack_head(buf, _OFF_READY)
            now = mono()
            if h != hb or r != 1:
                hb = h
                break
        else:
            self._gave_up = True  # stopped, not frozen: the stale watch takes it from here
        self.frozen_waits += 1
        if now - t0 > self.frozen_wait_max_s:
            self.frozen_wait_max_s = now - t0
        return hb, s1, vp, va, now

    def _consume_error(self, word: int, what: str) -> None:
        i = self.i
        e = int(i[word])
        if e > 0:
            i[word] = e - 1
        raise HalFault(
            f"DAQmx error {TWIN_STALE_CODE} during {what} (simulated): device cannot be "
            "accessed; check the USB cable, the chassis power and USB autosuspend",
            code=TWIN_STALE_CODE,
            device_lost=True,  # a simulated USB loss (a stalled twin process is HAL)
        )

    def write(self, volts: float) -> None:
        """Command the valve (clamped to v_min..v_max). May raise HalFault."""
        buf = self._buf
        if buf is None:
            raise HalError("RemoteSimHal.write() before open()")
        if _unpack_q(buf, _OFF_WRITE_ERR)[0] != 0:
            self.write_confirmed = False
            self._consume_error(TwinLayout.WRITE_ERR, "write")
        v = clamped_volts(volts, self._v_min, self._v_max)
        io = self.io  # (a refused value or a lost device fails at once, without the trip)
        if io is not None:
            io.begin_write()
        _pack_d(buf, _OFF_U_CMD, v)
        self.last_written = v
        self.write_confirmed = True
        if io is not None:
            io.end()

    # -------------------------------------------------------------- observation
    def valve_voltage(self) -> float:
        """The voltage the simulated valve applies now, V."""
        return float(self.f[TwinLayout.U_APPLIED])

    def commanded_voltage(self) -> float:
        """The voltage last written by any client, V."""
        return float(self.f[TwinLayout.U_CMD])

    def plant_state(self) -> dict:
        """Twin state (consistent snapshot): t, theta, omega, p_bar, u_applied, u_cmd."""
        L, f, i = TwinLayout, self.f, self.i
        for _ in range(10000):
            s1 = int(i[L.SENSOR_SEQ])
            if s1 & 1:
                continue
            d = {
                "t": float(f[L.T_PLANT]),
                "theta": float(f[L.THETA]),
                "omega": float(f[L.OMEGA]),
                "p_bar": float(f[L.P_BAR]),
                "u_applied": float(f[L.U_APPLIED]),
                "u_cmd": float(f[L.U_CMD]),
                "v_p": float(f[L.V_P]),
                "v_theta": float(f[L.V_THETA]),
                "heartbeat": int(i[L.HEARTBEAT]),
                "pid": int(i[L.PID]),
                "running": int(i[L.READY]) == 1,
                "rt_priority": int(i[L.RT_PRIORITY]),
            }
            if int(i[L.SENSOR_SEQ]) == s1:
                return d
        raise HalError("twin state block never stable")

    # -------------------------------------------------------------- faults
    def _request(self, req: dict, timeout_s: float = 2.0) -> str:
        L, i = TwinLayout, self.i
        if i is None:
            raise HalError("RemoteSimHal not open")
        raw = json.dumps(req).encode()
        if len(raw) >= L.REQ_BYTES:
            raise ValueError("fault request too large")
        i[L.FAULT_LOCK] = i[L.FAULT_LOCK] + 1
        self._req[: len(raw)] = np.frombuffer(raw, np.uint8)
        self._req[len(raw)] = 0
        seq = int(i[L.FAULT_REQ_SEQ]) + 1
        i[L.FAULT_REQ_SEQ] = seq
        i[L.FAULT_LOCK] = i[L.FAULT_LOCK] + 1
        deadline = time.monotonic() + timeout_s
        while int(i[L.FAULT_ACK_SEQ]) < seq:
            if time.monotonic() > deadline:
                raise HalError(
                    f"twin process did not answer the fault request within {timeout_s} s"
                )
            time.sleep(0.001)
        msg = bytes(self._ack).split(b"\0", 1)[0].decode("utf-8", "replace")
        if int(i[L.FAULT_ACK_CODE]) != 0:
            raise ValueError(msg)
        return msg

    def inject(self, name: str, **kw) -> None:
        """Switch on a twin fault (the names of :meth:`pam_rt.hal.sim.SimHal.inject`).

        The request is checked here first (:func:`pam_rt.hal.sim_faults.check_fault`):
        a bad name or a value outside its range raises :class:`FaultParamError` and
        nothing reaches the twin process.
        """
        self._request({"op": "inject", "name": name, "kw": check_fault(name, kw)})

    def clear_faults(self, name: str | None = None) -> None:
        if name is not None and name not in FAULT_NAMES:
            raise FaultParamError(name, None, f"known: {', '.join(FAULT_NAMES)}")
        self._request({"op": "clear", "name": name, "kw": {}})

    def request_shutdown(self) -> None:
        """Ask the twin process to exit (as SIGTERM does)."""
        self.i[TwinLayout.SHUTDOWN] = 1
