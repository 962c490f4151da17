"""Schema of the ``hal.daqmx:`` section of config/rig.yaml (NI cDAQ-9178 + 9269 + 9205)."""

from __future__ import annotations

from dataclasses import dataclass

from pam_rt.config import spec


@dataclass(frozen=True)
class DaqmxSettings:
    chassis: str = "cDAQ1"
    ao_module: str = "cDAQ1Mod1"
    ai_module: str = "cDAQ1Mod2"
    valve_channel: str = "cDAQ1Mod1/ao0"
    pressure_channel: str = "cDAQ1Mod2/ai0"
    angle_channel: str = "cDAQ1Mod2/ai1"
    timeout_s: float = spec(default=0.01, gt=0.0, le=10.0)
