"""Schema of the ``hal.daqmx:`` section of config/rig.yaml (NI cDAQ-9178 + 9269 + 9205).

Names are NI-DAQmx device names as NI MAX / ``nilsdev`` shows them: the chassis
(``cDAQ1``), its modules (``cDAQ1Mod<slot>``) and physical channels
(``cDAQ1Mod2/ai0``). Voltages in V, times in s.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

from pam_rt.config import check_less, spec

#: NI 9205 input terminal configurations (NI-DAQmx ``TerminalConfiguration`` names).
TerminalConfig = Literal["RSE", "NRSE", "DIFF"]
#: NI 9205 differential pairs: ai0-7 with ai8-15, ai16-23 with ai24-31.
_DIFF_PAIR_OFFSET = 8
_AI_INDEX = re.compile(r"/ai(\d+)$")


def _ai_index(chan: str) -> int | None:
    m = _AI_INDEX.search(chan)
    return int(m.group(1)) if m else None


@dataclass(frozen=True)
class ModuleSettings:
    """One C Series module and where it must sit."""

    #: NI-DAQmx device name of the module, e.g. "cDAQ1Mod1".
    device: str = spec(min_len=1)
    #: Product type NI-DAQmx reports for it, e.g. "NI 9269".
    product_type: str = spec(min_len=1)
    #: Chassis slot (1..8 on a cDAQ-9178).
    slot: int = spec(ge=1, le=8)


@dataclass(frozen=True)
class AiChannelSettings:
    """An NI 9205 voltage input. ``min_V..max_V`` is the expected signal range: NI-DAQmx
    picks the smallest hardware range (+-0.2/1/5/10 V) that covers it."""

    physical_channel: str = spec(min_len=1)
    terminal_config: TerminalConfig = "RSE"
    min_V: float = spec(default=0.0, ge=-10.0, le=10.0)
    max_V: float = spec(default=10.0, ge=-10.0, le=10.0)

    def __post_init__(self) -> None:
        check_less(self, "min_V", "max_V")


@dataclass(frozen=True)
class AoChannelSettings:
    """The NI 9269 output driving the MPYE valve. The channel itself is limited to
    ``min_V..max_V`` (NI-DAQmx rejects writes outside it); the MPYE takes 0..10 V."""

    physical_channel: str = spec(min_len=1)
    min_V: float = spec(default=0.0, ge=0.0, le=10.0)
    max_V: float = spec(default=10.0, ge=0.0, le=10.0)

    def __post_init__(self) -> None:
        check_less(self, "min_V", "max_V")


@dataclass(frozen=True)
class HwCheckSettings:
    """How ``pam-rt hw-check`` measures the round trip and picks a loop rate."""

    #: Read+write cycles timed by default, paced at loop.rate_hz (100 000: 100 s at
    #: 1 kHz, enough samples for a p99.9 that is not simply the maximum).
    cycles: int = spec(default=100_000, ge=10, le=10_000_000)
    #: A rate is accepted only if the p99 tick (the read+write round trip + ``compute_us``)
    #: is at most this fraction of its period (the rest is left for the wake-up and the
    #: tail), and its rare stalls stay within what the loop tolerates (loop.overrun_budget,
    #: loop.max_gap_s, ``max_overrun_rate_hz``): pam_rt.commands._rate_rule.
    margin_frac: float = spec(default=0.5, gt=0.0, le=1.0)
    #: The tick's work beyond its I/O (calibration, supervisor, cascade, telemetry), added
    #: to each timed round trip, us: `pam-rt bench loop` measures the execution time p99
    #: of the full tick at 60-100 us beside its I/O on a 2-vCPU VM; rounded up.
    compute_us: float = spec(default=150.0, ge=0.0, le=100000.0)
    #: Overruns per second the rate's stalls may cost at most, 1/s (one tick in 1000 at
    #: 1 kHz, one in 250 at 250 Hz: each is a tick the laws bridge by the measured dt).
    max_overrun_rate_hz: float = spec(default=1.0, ge=0.0, le=1000.0)
    #: Loop rates to choose from, Hz (the highest that fits is recommended).
    candidate_rates_hz: tuple[float, ...] = spec(
        default=(1000.0, 500.0, 400.0, 250.0, 200.0, 100.0, 50.0), min_len=1, gt=0.0, le=10000.0
    )


@dataclass(frozen=True)
class DaqmxSettings:
    """Where the valve and the transducers are wired, and the driver's time limits.

    Checked here: distinct physical channels, each on its module, DIFF inputs on the
    positive pin of a free pair.
    """

    #: Chassis device name and the product type it must report.
    chassis: str = "cDAQ1"
    chassis_product_type: str = "cDAQ-9178"
    #: Analog-output module (valve) and analog-input module (transducers).
    ao_module: ModuleSettings = field(
        default_factory=lambda: ModuleSettings(device="cDAQ1Mod1", product_type="NI 9269", slot=1)
    )
    ai_module: ModuleSettings = field(
        default_factory=lambda: ModuleSettings(device="cDAQ1Mod2", product_type="NI 9205", slot=2)
    )
    #: Valve command channel (NI 9269).
    valve: AoChannelSettings = field(
        default_factory=lambda: AoChannelSettings(physical_channel="cDAQ1Mod1/ao0")
    )
    #: Pressure and angle transducers (NI 9205); read in this order into AI_PRESSURE,
    #: AI_ANGLE by one task.
    pressure: AiChannelSettings = field(
        default_factory=lambda: AiChannelSettings(physical_channel="cDAQ1Mod2/ai0")
    )
    angle: AiChannelSettings = field(
        default_factory=lambda: AiChannelSettings(physical_channel="cDAQ1Mod2/ai1")
    )
    #: Timeout of each per-tick read and write (one is a USB round trip: docs/daqmx.md), s.
    timeout_s: float = spec(default=0.01, gt=0.0, le=10.0)
    #: Timeout of the writes on the way out (close, fault, manager fallback), s.
    safe_write_timeout_s: float = spec(default=0.5, gt=0.0, le=10.0)
    #: ``pam-rt reset`` after a device loss re-opens a lost, absent or busy device within
    #: this window (WAITING_FOR_DEVICE meanwhile; the loop keeps its period, one attempt
    #: per ``retry_interval_s`` between ticks), then latches DEVICE_LOST again, s.
    reset_retry_s: float = spec(default=5.0, ge=0.0, le=60.0)
    #: The manager's fallback ``open_safe_output`` retries a busy/lost device this long
    #: (the dead control process's tasks take a moment to be released), s.
    fallback_retry_s: float = spec(default=2.0, ge=0.0, le=60.0)
    #: Pause between retries, s.
    retry_interval_s: float = spec(default=0.05, gt=0.0, le=5.0)
    #: After a fault the loop's safe writes reach the (likely dead) device at most once
    #: per this interval, after a tick's work, each with a timeout of at most ``timeout_s``
    #: that ends before the next deadline: the tick keeps its period, s.
    safe_retry_interval_s: float = spec(default=1.0, gt=0.0, le=60.0)
    #: Start-up: ``open()`` retries a lost, absent or busy device this long (a chassis
    #: still enumerating after power-up), then fails with one line, s.
    open_retry_s: float = spec(default=60.0, ge=0.0, le=600.0)
    hw_check: HwCheckSettings = field(default_factory=HwCheckSettings)

    def __post_init__(self) -> None:
        chans = [
            self.valve.physical_channel,
            self.pressure.physical_channel,
            self.angle.physical_channel,
        ]
        if len(set(chans)) != len(chans):
            raise ValueError(f"physical channels must be distinct, got {chans}")
        self._check_diff_pairs()
        for what, chan, mod in (
            ("valve", self.valve.physical_channel, self.ao_module),
            ("pressure", self.pressure.physical_channel, self.ai_module),
            ("angle", self.angle.physical_channel, self.ai_module),
        ):
            if chan.split("/", 1)[0] != mod.device:
                raise ValueError(
                    f"{what}.physical_channel {chan!r} is not on module {mod.device!r}"
                )

    def _check_diff_pairs(self) -> None:
        """A DIFF input on the NI 9205 also takes its negative pin (ai<n+8>)."""
        used = {}
        for what in ("pressure", "angle"):
            ch: AiChannelSettings = getattr(self, what)
            n = _ai_index(ch.physical_channel)
            if n is None:
                continue
            used[n] = what
            if ch.terminal_config == "DIFF":
                if (n // _DIFF_PAIR_OFFSET) % 2 != 0:
                    raise ValueError(
                        f"{what}: DIFF needs the positive input of a pair (ai0-7 or ai16-23), "
                        f"got {ch.physical_channel!r}"
                    )
        for what in ("pressure", "angle"):
            ch = getattr(self, what)
            n = _ai_index(ch.physical_channel)
            if n is not None and ch.terminal_config == "DIFF":
                other = used.get(n + _DIFF_PAIR_OFFSET)
                if other is not None:
                    raise ValueError(
                        f"{what}: DIFF on ai{n} uses ai{n + _DIFF_PAIR_OFFSET} as its negative "
                        f"input, which is the {other} channel"
                    )
