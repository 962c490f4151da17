"""Schema of the ``control:`` section of config/sim.yaml and config/rig.yaml."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pam_rt.config import spec


@dataclass(frozen=True)
class ControlSettings:
    #: Controller YAML (relative paths resolve against the repository root).
    controller: str = "config/controllers/paper_M8_1000hz.yaml"
    #: Model set used by the scheduled feedforward.
    model_set: str = "calibration/model_set.yaml"
    outer: Literal["hinf", "pid"] = "hinf"
    feedforward: Literal["none", "nominal", "scheduled"] = "none"
    #: Pressure demand limits of the outer loop (anti-windup acts against these), bar gauge.
    pressure_min_bar: float = spec(default=0.0, ge=0.0)
    pressure_max_bar: float = spec(default=4.0, gt=0.0, le=6.0)
