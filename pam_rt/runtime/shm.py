"""Shared memory between the control process and the manager: ring, mailbox, status.

Three POSIX shared-memory segments per daemon, named ``<prefix>_tlm``, ``<prefix>_mbx``
and ``<prefix>_st`` so daemons (and parallel tests) with different prefixes never
collide. The *creator* (the manager, or a test/bench) owns and unlinks them; the control
process only attaches. Attaching does not register the segment with Python's resource
tracker (which would unlink it when the attaching process exits).

- :class:`TelemetryRing`: one fixed-size record (:data:`TELEMETRY_DTYPE`) per tick,
  single writer (the loop) and single reader (the manager). The writer never blocks:
  it fills a preallocated staging record in place and commits it with one memmove and
  one counter store. A reader that falls more than ``capacity`` records behind loses
  the oldest ones; they are counted in ``overflows`` (kept in the segment, so the loop
  can publish it), never silently dropped.
- :class:`Mailbox`: the manager posts one command at a time (``post(cmd, payload) ->
  seq``); the loop calls ``poll()`` once per tick without blocking, then ``ack(seq,
  code, message)``; the manager waits with ``wait_ack(seq, timeout)``.
- :class:`StatusBlock`: a seqlock-protected snapshot of the loop's state and timing
  written every few ticks by the loop and read at any time by the manager.

All fields of the records are 8 bytes wide so the loop can write them through a float64
and an int64 view of the same staging buffer with precomputed indices (no allocation).
x86-64 stores of aligned 8-byte words are atomic and not reordered with other stores,
which is what the commit counters and the seqlock rely on.
"""

from __future__ import annotations

import ctypes
import enum
import mmap
import os
import struct
import threading
import time
from multiprocessing import resource_tracker

import numpy as np

try:  # CPython's POSIX shm primitives (what SharedMemory itself uses)
    import _posixshmem
except ImportError:  # pragma: no cover - non-POSIX
    _posixshmem = None

__all__ = [
    "TELEMETRY_DTYPE",
    "TLM",
    "TLM_HEAD",
    "TLM_TAIL",
    "TLM_TAIL_OFFSET",
    "TLM_X",
    "TLM_X_OFFSET",
    "STATUS_LIVE",
    "ST",
    "N_CTRL_STATES",
    "STATUS_DTYPE",
    "Cmd",
    "AckCode",
    "TelemetryRing",
    "Mailbox",
    "StatusBlock",
    "HIST_PHASES",
    "ShmSet",
    "segment_names",
]

#: Number of controller states carried in each telemetry record.
N_CTRL_STATES = 8

#: One tick of telemetry. Times in s, angles in rad (omega: estimated velocity, rad/s),
#: pressures in bar gauge (p_demand: outer-loop demand; u_ff: feedforward pressure, bar),
#: u: valve voltage in V, timing in us; p_demand/omega/u_ff/x are NaN while open loop.
#: ``state``/``fault`` are :class:`pam_rt.runtime.supervisor.State` /
#: ``Fault`` codes; ``flags`` bit 0 = outer loop saturated (anti-windup active), bit 1 =
#: this tick missed a deadline (skipped slots, or past the next deadline when published).
#: ``v_p``/``v_theta`` are the raw transducer volts.
TELEMETRY_DTYPE = np.dtype(
    [
        ("tick", "<i8"),
        ("t", "<f8"),
        ("state", "<i8"),
        ("fault", "<i8"),
        ("flags", "<i8"),
        ("r", "<f8"),
        ("rd", "<f8"),
        ("rdd", "<f8"),
        ("theta", "<f8"),
        ("omega", "<f8"),
        ("p", "<f8"),
        ("p_demand", "<f8"),
        ("u", "<f8"),
        ("u_ff", "<f8"),
        ("v_p", "<f8"),
        ("v_theta", "<f8"),
        ("x", "<f8", (N_CTRL_STATES,)),
        ("lateness_us", "<f8"),
        ("exec_us", "<f8"),
        ("period_us", "<f8"),
    ]
)

#: Telemetry field -> index into the staging record's float64/int64 views (``x`` is the
#: first of N_CTRL_STATES consecutive slots).
TLM = {name: TELEMETRY_DTYPE.fields[name][1] // 8 for name in TELEMETRY_DTYPE.names}

#: The fields before ``x`` (tick .. v_theta) as one struct: the loop writes them with a
#: single ``pack_into`` call into ``TelemetryRing.stage_buf`` (much cheaper than one
#: numpy item assignment per field).
TLM_HEAD = struct.Struct("<qdqqq" + "d" * 11)
#: lateness_us, exec_us, period_us at byte offset TLM_TAIL_OFFSET.
TLM_TAIL = struct.Struct("<ddd")
TLM_TAIL_OFFSET = TELEMETRY_DTYPE.fields["lateness_us"][1]
assert TLM_HEAD.size == TELEMETRY_DTYPE.fields["x"][1]
#: Byte offset of the controller states ``x`` (the loop writes them with the cascade's
#: ``pack_states``, or all NaN with TLM_X while the loop is open).
TLM_X_OFFSET = TELEMETRY_DTYPE.fields["x"][1]
TLM_X = struct.Struct(f"<{N_CTRL_STATES}d")
assert TLM_TAIL_OFFSET + TLM_TAIL.size == TELEMETRY_DTYPE.itemsize

_REASON_BYTES = 160
_RT_REASONS_BYTES = 320
_ACK_MSG_BYTES = 240

#: The status block's record. Timing stats in us; ``*_p999`` is the 99.9th percentile.
STATUS_DTYPE = np.dtype(
    [
        # written by the loop at every publish, in this order (STATUS_LIVE: one pack_into)
        ("state", "<i8"),
        ("fault", "<i8"),
        ("tick", "<i8"),
        ("t", "<f8"),
        ("wall_updated", "<f8"),
        ("period_last", "<f8"),
        ("period_max", "<f8"),
        ("lateness_last", "<f8"),
        ("lateness_max", "<f8"),
        ("exec_last", "<f8"),
        ("exec_max", "<f8"),
        ("overruns", "<i8"),
        ("overruns_consecutive", "<i8"),
        ("missed_slots", "<i8"),
        ("ring_overflows", "<i8"),
        ("traj_elapsed", "<f8"),
        ("traj_duration", "<f8"),
        ("theta", "<f8"),
        ("p", "<f8"),
        ("u", "<f8"),
        ("r", "<f8"),
        # written once at start
        ("pid", "<i8"),
        ("rate_hz", "<f8"),
        ("wall_started", "<f8"),
        ("rt_degraded", "<i8"),
        # filled by StatusBlock.read from the shared histograms
        ("period_p50", "<f8"),
        ("period_p99", "<f8"),
        ("period_p999", "<f8"),
        ("lateness_p50", "<f8"),
        ("lateness_p99", "<f8"),
        ("lateness_p999", "<f8"),
        ("exec_p50", "<f8"),
        ("exec_p99", "<f8"),
        ("exec_p999", "<f8"),
        # set on transitions
        ("fault_reason", f"S{_REASON_BYTES}"),
        ("rt_reasons", f"S{_RT_REASONS_BYTES}"),
    ]
)

#: The loop's per-publish fields (state .. r, the head of STATUS_DTYPE) as one struct,
#: written into ``StatusBlock.stage_buf`` at offset 0.
STATUS_LIVE = struct.Struct("<qqqd" + "d" * 7 + "qqqq" + "d" * 6)
assert STATUS_LIVE.size == STATUS_DTYPE.fields["pid"][1]

#: Status field -> index into float64/int64 views (numeric fields only). The
#: ``*_p50/_p99/_p999`` fields are filled by :meth:`StatusBlock.read` from the shared
#: histograms, not by the loop.
ST = {
    name: STATUS_DTYPE.fields[name][1] // 8
    for name in STATUS_DTYPE.names
    if STATUS_DTYPE.fields[name][0].kind in "fi"
}


class Cmd(enum.IntEnum):
    """Mailbox commands (manager -> loop)."""

    NONE = 0
    #: payload[0] = angle, rad (NaN = hold where it is now).
    HOLD = 1
    #: payload = packed trajectory (``Trajectory.to_array()``).
    START = 2
    #: soft stop: ramp down to the lower soft limit, vent, IDLE.
    STOP = 3
    #: immediate safe output, IDLE.
    ABORT = 4
    #: clear a latched FAULT (-> IDLE).
    RESET = 5
    #: zero the max values of the timing statistics.
    RESET_TIMING = 6
    #: leave the loop (safe output, exit 0).
    SHUTDOWN = 7


class AckCode(enum.IntEnum):
    """Result of a command as acknowledged by the loop."""

    OK = 0
    #: the command is not allowed in the current state (message says why).
    REJECTED = 1
    #: the payload could not be decoded.
    BAD_PAYLOAD = 2
    #: unknown command number.
    UNKNOWN = 3
    #: a newer command replaced this one before the loop read it.
    SUPERSEDED = 4
    #: wait_ack gave up.
    TIMEOUT = 5


def segment_names(prefix: str) -> dict[str, str]:
    """The segment names of a daemon prefix (no leading slash)."""
    if not prefix or "/" in prefix or len(prefix) > 200:
        raise ValueError(f"shm prefix must be a non-empty name without '/', got {prefix!r}")
    return {"ring": f"{prefix}_tlm", "mailbox": f"{prefix}_mbx", "status": f"{prefix}_st"}


# --------------------------------------------------------------------------- segments


class _Segment:
    """A shared-memory segment: created (owned: unlinked by ``unlink``) or attached.

    ``close`` never unmaps explicitly: numpy views into ``buf`` do not pin the buffer, so
    unmapping under them would leave dangling arrays (a segfault on the next access).
    The mapping goes away when the last view does (it holds the mmap object alive).
    """

    def __init__(self, name: str, size: int = 0, create: bool = False):
        if _posixshmem is None:  # pragma: no cover
            raise OSError("POSIX shared memory not available")
        self.name = name
        self.owner = create
        flags = os.O_RDWR | (os.O_CREAT | os.O_EXCL if create else 0)
        fd = _posixshmem.shm_open("/" + name, flags, mode=0o600)
        try:
            if create:
                try:
                    os.ftruncate(fd, size)
                except OSError:
                    _posixshmem.shm_unlink("/" + name)
                    raise
            else:
                size = os.fstat(fd).st_size
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        if create:
            # crash cleanup: the resource tracker unlinks it if this process dies
            resource_tracker.register("/" + name, "shared_memory")
        self.buf = memoryview(mm)
        self.size = size
        #: Base address for ctypes.memmove.
        self.addr = ctypes.addressof(ctypes.c_char.from_buffer(mm))
        self._unlinked = False

    def close(self) -> None:
        self.buf = None

    def unlink(self) -> None:
        if self.owner and not self._unlinked:
            self._unlinked = True
            try:
                _posixshmem.shm_unlink("/" + self.name)
            except FileNotFoundError:
                pass
            resource_tracker.unregister("/" + self.name, "shared_memory")


def _wait_attach(name: str, timeout_s: float) -> _Segment:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return _Segment(name)
        except FileNotFoundError:
            if time.monotonic() >= deadline:
                raise FileNotFoundError(f"shared memory segment {name!r} does not exist") from None
            time.sleep(0.005)


class _Base:
    _seg: _Segment

    @property
    def name(self) -> str:
        return self._seg.name

    def close(self) -> None:
        """Drop this process's mapping (the owner also unlinks)."""
        for attr in list(vars(self)):
            if isinstance(getattr(self, attr), np.ndarray):
                setattr(self, attr, None)
        self._seg.close()
        if self._seg.owner:
            self._seg.unlink()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- ring

_RING_MAGIC = 0x50414D544C4D0001  # "PAMTLM" v1
# header words (int64)
_R_MAGIC, _R_CAP, _R_RECSIZE, _R_WRITTEN, _R_READ, _R_OVERFLOWS = range(6)
_R_HDR_WORDS = 8


class TelemetryRing(_Base):
    """Single-writer single-reader ring of :data:`TELEMETRY_DTYPE` records.

    Writer (the loop), per tick, allocation-free::

        f, i = ring.f8, ring.i8          # float64 / int64 views of the staging record
        i[TLM["tick"]] = tick; f[TLM["theta"]] = theta; ...
        ring.commit()

    Reader (the manager): ``n = ring.read_into(buf)`` (``buf`` a TELEMETRY_DTYPE array)
    or ``ring.drain()``. ``written`` counts committed records, ``overflows`` the records
    the reader lost because it lagged more than ``capacity`` behind.
    """

    def __init__(self, seg: _Segment):
        self._seg = seg
        self._hdr = np.ndarray((_R_HDR_WORDS,), np.int64, buffer=seg.buf)
        if int(self._hdr[_R_MAGIC]) != _RING_MAGIC:
            raise ValueError(f"shared memory {seg.name!r} is not a telemetry ring")
        if int(self._hdr[_R_RECSIZE]) != TELEMETRY_DTYPE.itemsize:
            raise ValueError(f"telemetry ring {seg.name!r} has another record layout")
        self.capacity = int(self._hdr[_R_CAP])
        off = _R_HDR_WORDS * 8
        self._recs = np.ndarray((self.capacity,), TELEMETRY_DTYPE, buffer=seg.buf, offset=off)
        self._rec_addr = seg.addr + off
        self._size = TELEMETRY_DTYPE.itemsize
        # Staging record for the writer; f8/i8 are two views of the same bytes.
        self._stage = np.zeros(1, TELEMETRY_DTYPE)
        self.f8 = self._stage.view(np.float64)
        self.i8 = self._stage.view(np.int64)
        #: The staging record's bytes (for TLM_HEAD/TLM_TAIL.pack_into).
        self.stage_buf = memoryview(self._stage.view(np.uint8))
        #: The staging record's controller states (float64[N_CTRL_STATES] view).
        self.x = self.f8[TLM["x"] : TLM["x"] + N_CTRL_STATES]
        self.x[:] = np.nan  # slots a controller does not use stay NaN
        self._stage_addr = self._stage.ctypes.data
        self._w = int(self._hdr[_R_WRITTEN])
        self._memmove = ctypes.memmove

    @classmethod
    def create(cls, name: str, capacity: int) -> TelemetryRing:
        if capacity < 2:
            raise ValueError("ring capacity must be >= 2")
        size = _R_HDR_WORDS * 8 + capacity * TELEMETRY_DTYPE.itemsize
        seg = _Segment(name, size, create=True)
        hdr = np.ndarray((_R_HDR_WORDS,), np.int64, buffer=seg.buf)
        hdr[:] = 0
        hdr[_R_CAP] = capacity
        hdr[_R_RECSIZE] = TELEMETRY_DTYPE.itemsize
        hdr[_R_MAGIC] = _RING_MAGIC
        del hdr
        return cls(seg)

    @classmethod
    def attach(cls, name: str, timeout_s: float = 0.0) -> TelemetryRing:
        return cls(_wait_attach(name, timeout_s))

    # ---------------------------------------------------------------- writer
    @property
    def staged(self) -> np.ndarray:
        """The staging record as a structured array of length 1 (for tests and tools)."""
        return self._stage

    def commit(self) -> None:
        """Publish the staging record. Never blocks; O(1), allocation-free."""
        w = self._w
        slot = self._rec_addr + (w % self.capacity) * self._size
        self._memmove(slot, self._stage_addr, self._size)
        w += 1
        self._w = w
        # the store that makes the record visible: numpy's aligned int64 store, one
        # instruction (struct's "<q" packs byte by byte: a reader could see it torn)
        self._hdr[_R_WRITTEN] = w

    # ---------------------------------------------------------------- reader
    @property
    def written(self) -> int:
        return int(self._hdr[_R_WRITTEN])

    @property
    def read_count(self) -> int:
        return int(self._hdr[_R_READ])

    @property
    def overflows(self) -> int:
        """Records lost because the reader lagged by more than ``capacity``."""
        return int(self._hdr[_R_OVERFLOWS])

    @property
    def pending(self) -> int:
        return self.written - self.read_count

    def read_into(self, buf: np.ndarray) -> int:
        """Copy the oldest unread records into ``buf`` (TELEMETRY_DTYPE); returns how many."""
        cap = self.capacity
        r = int(self._hdr[_R_READ])
        w = int(self._hdr[_R_WRITTEN])
        lost = 0
        if w - r > cap - 1:
            # The slot of record w is being written now, so only the last cap-1 are stable.
            lost = w - (cap - 1) - r
            r += lost
        n = min(w - r, len(buf))
        if n > 0:
            i0 = r % cap
            first = min(n, cap - i0)
            buf[:first] = self._recs[i0 : i0 + first]
            if n > first:
                buf[first:n] = self._recs[: n - first]
            # The writer may have lapped us during the copy: drop what it overwrote.
            w2 = int(self._hdr[_R_WRITTEN])
            oldest_ok = w2 - (cap - 1)
            if r < oldest_ok:
                bad = min(oldest_ok - r, n)
                lost += bad
                n -= bad
                if n > 0:
                    buf[:n] = buf[bad : bad + n].copy()
                r += bad
            r += n
        if lost:
            self._hdr[_R_OVERFLOWS] = int(self._hdr[_R_OVERFLOWS]) + lost
        self._hdr[_R_READ] = r
        return n

    def drain(self, max_records: int | None = None) -> np.ndarray:
        """All unread records (up to ``max_records``) as a new array."""
        n = self.pending
        if max_records is not None:
            n = min(n, max_records)
        buf = np.empty(max(min(n, self.capacity), 0), TELEMETRY_DTYPE)
        k = self.read_into(buf)
        return buf[:k]


# --------------------------------------------------------------------------- mailbox

_MBX_MAGIC = 0x50414D4D42580001
(
    _M_MAGIC,
    _M_PAYCAP,
    _M_WLOCK,  # odd while the manager writes a command
    _M_SEQ,
    _M_CMD,
    _M_LEN,
    _M_ALOCK,  # odd while the loop writes an ack
    _M_ACKSEQ,
    _M_ACKCODE,
    _M_ACKLEN,
) = range(10)
_M_HDR_WORDS = 16
_M_MSG_OFF = _M_HDR_WORDS * 8
_M_PAY_OFF = _M_MSG_OFF + _ACK_MSG_BYTES


class Mailbox(_Base):
    """One-slot command mailbox, manager -> loop, with an acknowledgement back.

    Manager: ``seq = mbx.post(Cmd.START, traj.to_array())``, then
    ``code, message = mbx.wait_ack(seq, timeout_s)``.

    Commands posted before the loop attached are not executed (they are acknowledged
    REJECTED): post only after the loop runs (its status block shows its pid).

    Loop, once per tick: ``cmd = mbx.poll()`` -> ``None`` or a :class:`Cmd` value; the
    payload is ``mbx.payload[:mbx.payload_len]`` (a copy private to the loop, taken under
    the write lock so it is never torn); then ``mbx.ack(mbx.seq, code, message)``.
    """

    def __init__(self, seg: _Segment):
        self._seg = seg
        self._hdr = np.ndarray((_M_HDR_WORDS,), np.int64, buffer=seg.buf)
        if int(self._hdr[_M_MAGIC]) != _MBX_MAGIC:
            raise ValueError(f"shared memory {seg.name!r} is not a mailbox")
        self.payload_capacity = int(self._hdr[_M_PAYCAP])
        self._pay_shared = np.ndarray(
            (self.payload_capacity,), np.float64, buffer=seg.buf, offset=_M_PAY_OFF
        )
        self._msg = np.ndarray((_ACK_MSG_BYTES,), np.uint8, buffer=seg.buf, offset=_M_MSG_OFF)
        self._pay_addr = seg.addr + _M_PAY_OFF
        #: Loop side: private copy of the last polled payload.
        self.payload = np.zeros(self.payload_capacity, np.float64)
        self._payload_addr = self.payload.ctypes.data
        self.payload_len = 0
        self.seq = int(self._hdr[_M_SEQ])
        self._last_seen = self.seq
        self._post_lock = threading.Lock()
        self._memmove = ctypes.memmove
        self._buf = seg.buf
        self._unpack_lock_seq = struct.Struct("<qq").unpack_from
        if not seg.owner and self.seq > int(self._hdr[_M_ACKSEQ]):
            # Left by a previous loop that died before acknowledging it: a new loop must
            # not act on a stale command (a START from minutes ago), but it answers it.
            self.ack(self.seq, AckCode.REJECTED,
                     "posted before this control process started; not executed")

    @classmethod
    def create(cls, name: str, payload_capacity: int = 16384) -> Mailbox:
        size = _M_PAY_OFF + payload_capacity * 8
        seg = _Segment(name, size, create=True)
        hdr = np.ndarray((_M_HDR_WORDS,), np.int64, buffer=seg.buf)
        hdr[:] = 0
        hdr[_M_PAYCAP] = payload_capacity
        hdr[_M_MAGIC] = _MBX_MAGIC
        del hdr
        return cls(seg)

    @classmethod
    def attach(cls, name: str, timeout_s: float = 0.0) -> Mailbox:
        return cls(_wait_attach(name, timeout_s))

    # ---------------------------------------------------------------- manager
    def post(self, cmd: int, payload=()) -> int:
        """Post a command; returns its sequence number. Replaces an unread command."""
        data = np.asarray(payload, dtype=np.float64).ravel()
        if data.size > self.payload_capacity:
            raise ValueError(
                f"payload of {data.size} values exceeds the mailbox capacity "
                f"({self.payload_capacity})"
            )
        with self._post_lock:
            h = self._hdr
            h[_M_WLOCK] = int(h[_M_WLOCK]) + 1  # odd: writing
            self._pay_shared[: data.size] = data
            h[_M_CMD] = int(cmd)
            h[_M_LEN] = data.size
            seq = int(h[_M_SEQ]) + 1
            h[_M_SEQ] = seq
            h[_M_WLOCK] = int(h[_M_WLOCK]) + 1  # even: done
            return seq

    def wait_ack(self, seq: int, timeout_s: float = 1.0) -> tuple[int, str]:
        """Wait until the loop acknowledged ``seq``: ``(AckCode, message)``."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = self.read_ack()
            if got is not None:
                aseq, code, msg = got
                if aseq == seq:
                    return code, msg
                if aseq > seq:
                    return AckCode.SUPERSEDED, "a newer command replaced it before the loop read it"
            if time.monotonic() >= deadline:
                return AckCode.TIMEOUT, f"no acknowledgement from the loop within {timeout_s:g} s"
            time.sleep(0.0005)

    def read_ack(self) -> tuple[int, int, str] | None:
        """The last acknowledgement ``(seq, code, message)``, or None while it is written."""
        h = self._hdr
        for _ in range(100):
            l1 = int(h[_M_ALOCK])
            if l1 & 1:
                continue
            aseq, code, n = int(h[_M_ACKSEQ]), int(h[_M_ACKCODE]), int(h[_M_ACKLEN])
            msg = bytes(self._msg[: max(0, min(n, _ACK_MSG_BYTES))]).decode("utf-8", "replace")
            if int(h[_M_ALOCK]) == l1:
                return aseq, code, msg
        return None

    # ---------------------------------------------------------------- loop
    def poll(self) -> Cmd | None:
        """Non-blocking: a new command (payload copied into ``self.payload``) or None."""
        l1, seq = self._unpack_lock_seq(self._buf, _M_WLOCK * 8)  # one C call per tick
        if seq == self._last_seen:
            return None
        if l1 & 1:
            return None  # being written: take it next tick
        h = self._hdr
        cmd = int(h[_M_CMD])
        n = int(h[_M_LEN])
        if n < 0 or n > self.payload_capacity:
            n = 0
        self._memmove(self._payload_addr, self._pay_addr, n * 8)
        if h[_M_WLOCK] != l1:
            return None  # overwritten while copying: retry next tick
        self._last_seen = seq
        self.seq = int(seq)
        self.payload_len = n
        try:
            return Cmd(cmd)
        except ValueError:
            return Cmd.NONE  # unknown: the loop acks UNKNOWN

    def ack(self, seq: int, code: int, message: str = "") -> None:
        """Acknowledge command ``seq`` (loop side). Not per tick: only after a command."""
        h = self._hdr
        raw = message.encode("utf-8", "replace")[:_ACK_MSG_BYTES]
        h[_M_ALOCK] = int(h[_M_ALOCK]) + 1
        self._msg[: len(raw)] = np.frombuffer(raw, np.uint8)
        h[_M_ACKLEN] = len(raw)
        h[_M_ACKCODE] = int(code)
        h[_M_ACKSEQ] = int(seq)
        h[_M_ALOCK] = int(h[_M_ALOCK]) + 1


# --------------------------------------------------------------------------- status

_ST_MAGIC = 0x50414D5354530002
# header words: magic, seqlock counter, record size, hist bins, hist bin width (f8 bits)
_S_HDR_WORDS = 8
#: Phases whose histograms live in the status block, in this order.
HIST_PHASES = ("period", "lateness", "exec")


class StatusBlock(_Base):
    """Seqlock-protected status snapshot (writer: the loop; readers: anyone).

    Writer: set numeric fields through ``sb.f8[ST[name]]`` / ``sb.i8[ST[name]]`` (or
    ``set_text``) on the private staging record, then ``publish()``. Reader:
    ``read() -> dict`` (a consistent snapshot; text fields decoded to str).

    The block also holds the loop's three timing histograms (``hist(phase)``: int64
    arrays the loop counts into directly, bins ``hist_bin_us`` wide); ``read()``
    computes the ``<phase>_p50/_p99/_p999`` percentiles and ``<phase>_count`` from them,
    so the loop never has to.
    """

    def __init__(self, seg: _Segment):
        self._seg = seg
        self._hdr = np.ndarray((_S_HDR_WORDS,), np.int64, buffer=seg.buf)
        if int(self._hdr[0]) != _ST_MAGIC or int(self._hdr[2]) != STATUS_DTYPE.itemsize:
            raise ValueError(f"shared memory {seg.name!r} is not a status block of this layout")
        self.hist_bins = int(self._hdr[3])
        self.hist_bin_us = float(self._hdr[4:5].view(np.float64)[0])
        off = _S_HDR_WORDS * 8
        self._shared = np.ndarray((1,), STATUS_DTYPE, buffer=seg.buf, offset=off)
        self._shared_addr = seg.addr + off
        hoff = off + STATUS_DTYPE.itemsize
        hoff += (-hoff) % 8
        self._hists = np.ndarray(
            (len(HIST_PHASES), self.hist_bins), np.int64, buffer=seg.buf, offset=hoff
        )
        self._stage = np.zeros(1, STATUS_DTYPE)
        self.f8 = self._stage.view(np.float64)
        self.i8 = self._stage.view(np.int64)
        #: The staging record's bytes (for STATUS_LIVE.pack_into).
        self.stage_buf = memoryview(self._stage.view(np.uint8))
        self._stage_addr = self._stage.ctypes.data
        self._snap = np.zeros(1, STATUS_DTYPE)
        self._snap_addr = self._snap.ctypes.data
        self._size = STATUS_DTYPE.itemsize
        self._memmove = ctypes.memmove

    @classmethod
    def create(cls, name: str, hist_bins: int = 5000, hist_bin_us: float = 1.0) -> StatusBlock:
        if hist_bins < 2 or not hist_bin_us > 0:
            raise ValueError("hist_bins must be >= 2 and hist_bin_us > 0")
        off = _S_HDR_WORDS * 8 + STATUS_DTYPE.itemsize
        off += (-off) % 8
        seg = _Segment(name, off + len(HIST_PHASES) * hist_bins * 8, create=True)
        hdr = np.ndarray((_S_HDR_WORDS,), np.int64, buffer=seg.buf)
        hdr[:] = 0
        hdr[2] = STATUS_DTYPE.itemsize
        hdr[3] = hist_bins
        hdr[4:5].view(np.float64)[0] = hist_bin_us
        hdr[0] = _ST_MAGIC
        del hdr
        return cls(seg)

    @classmethod
    def attach(cls, name: str, timeout_s: float = 0.0) -> StatusBlock:
        return cls(_wait_attach(name, timeout_s))

    def hist(self, phase: str) -> np.ndarray:
        """The shared int64 histogram of ``phase`` (period, lateness, exec)."""
        return self._hists[HIST_PHASES.index(phase)]

    def set_text(self, field: str, text: str) -> None:
        """Set a text field of the staging record (fault_reason, rt_reasons). Not per tick."""
        self._stage[field][0] = text.encode("utf-8", "replace")[: STATUS_DTYPE[field].itemsize]

    def publish(self) -> None:
        """Copy the staging record to shared memory under the seqlock."""
        h = self._hdr
        h[1] = h[1] + 1  # odd: write in progress
        self._memmove(self._shared_addr, self._stage_addr, self._size)
        h[1] = h[1] + 1

    @property
    def version(self) -> int:
        """Seqlock counter: even = stable, increases by 2 per publish."""
        return int(self._hdr[1])

    def read_raw(self, retries: int = 10000) -> np.ndarray | None:
        """A consistent copy of the record (structured array of length 1) or None."""
        h = self._hdr
        for i in range(retries):
            s1 = int(h[1])
            if s1 & 1:
                if i > 100:
                    time.sleep(0)
                continue
            self._memmove(self._snap_addr, self._shared_addr, self._size)
            if int(h[1]) == s1:
                return self._snap.copy()
        return None

    def percentiles(self, phase: str, max_us: float) -> dict:
        """p50/p99/p999 and count of a phase from its shared histogram, us."""
        from pam_rt.runtime.loop import hist_quantile

        hist = self.hist(phase).copy()
        b = self.hist_bin_us
        return {
            "p50": hist_quantile(hist, b, max_us, 0.50),
            "p99": hist_quantile(hist, b, max_us, 0.99),
            "p999": hist_quantile(hist, b, max_us, 0.999),
            "count": int(hist.sum()),
        }

    def read(self, percentiles: bool = True) -> dict:
        """A consistent snapshot as a plain dict ({} if the writer never let go)."""
        rec = self.read_raw()
        if rec is None:
            return {}
        out = {}
        for name in STATUS_DTYPE.names:
            v = rec[name][0]
            if isinstance(v, bytes | np.bytes_):
                out[name] = bytes(v).decode("utf-8", "replace")
            elif STATUS_DTYPE.fields[name][0].kind == "i":
                out[name] = int(v)
            else:
                out[name] = float(v)
        if percentiles:
            for ph in HIST_PHASES:
                for k, v in self.percentiles(ph, out[f"{ph}_max"]).items():
                    out[f"{ph}_{k}"] = v
        out["version"] = self.version
        return out


# --------------------------------------------------------------------------- together


class ShmSet:
    """The three segments of one daemon (``prefix``)."""

    def __init__(self, ring: TelemetryRing, mailbox: Mailbox, status: StatusBlock, prefix: str):
        self.ring = ring
        self.mailbox = mailbox
        self.status = status
        self.prefix = prefix

    @classmethod
    def create(
        cls,
        prefix: str,
        ring_capacity: int,
        payload_capacity: int = 16384,
        hist_bins: int = 5000,
        hist_bin_us: float = 1.0,
    ) -> ShmSet:
        """Create the three segments (pass ``loop.hist_bins``/``loop.hist_bin_us``)."""
        names = segment_names(prefix)
        ring = TelemetryRing.create(names["ring"], ring_capacity)
        try:
            mbx = Mailbox.create(names["mailbox"], payload_capacity)
            try:
                st = StatusBlock.create(names["status"], hist_bins, hist_bin_us)
            except BaseException:
                mbx.close()
                raise
        except BaseException:
            ring.close()
            raise
        return cls(ring, mbx, st, prefix)

    @classmethod
    def attach(cls, prefix: str, timeout_s: float = 0.0) -> ShmSet:
        names = segment_names(prefix)
        return cls(
            TelemetryRing.attach(names["ring"], timeout_s),
            Mailbox.attach(names["mailbox"], timeout_s),
            StatusBlock.attach(names["status"], timeout_s),
            prefix,
        )

    def close(self) -> None:
        for part in (self.ring, self.mailbox, self.status):
            try:
                part.close()
            except Exception:  # noqa: BLE001 - closing must not mask the real error
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
