"""The whole daemon configuration file (config/sim.yaml, config/rig.yaml) and its loader.

One file describes one installation: where its calibration lives, the loop rate and
timing policy, real-time set-up, safety limits, the controller, the HAL backend and the
manager's socket. Each section is a frozen dataclass in its own module of this package;
:func:`load_settings` is the one loader.

Units are in the key names; angles in rad (0 = horizontal, positive up), pressures in
bar gauge, times in s unless ``_us``.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path

from pam_rt.config import load, spec
from pam_rt.settings.control import ControlSettings
from pam_rt.settings.daemon import DaemonSettings
from pam_rt.settings.hal import HalSettings
from pam_rt.settings.loop import LoopSettings
from pam_rt.settings.rt import RtSettings
from pam_rt.settings.safety import SafetySettings
from pam_rt.settings.sim import SimSettings


@dataclass(frozen=True)
class Settings:
    """A whole daemon configuration file."""

    #: Directory with muscle/valve/sensors/mechanism.yaml (relative: to the folder of the
    #: configuration file, like every path in it).
    calibration_dir: str = "calibration"
    loop: LoopSettings = field(default_factory=LoopSettings)
    rt: RtSettings = field(default_factory=RtSettings)
    #: Required in a file (every key of it too): the supervisor's limits.
    safety: SafetySettings = spec(default_factory=SafetySettings, required=True)
    #: Required in a file: which controller runs the joint.
    control: ControlSettings = spec(default_factory=ControlSettings, required=True)
    hal: HalSettings = field(default_factory=lambda: HalSettings(sim=SimSettings()))
    daemon: DaemonSettings = field(default_factory=DaemonSettings)

    def __post_init__(self) -> None:
        # The manager checks trajectories against control.trajectory, the loop against
        # safety: wider trajectory limits would let the manager accept what the loop
        # then refuses (or, worse, disagree about the stop ramp's end).
        tl, sf = self.control.trajectory, self.safety
        for key, got, lo, hi in (("angle_min_rad", tl.angle_min_rad, sf.angle_min_rad, None),
                                 ("angle_max_rad", tl.angle_max_rad, None, sf.angle_max_rad)):
            if (lo is not None and got < lo) or (hi is not None and got > hi):
                raise ValueError(
                    f"control.trajectory.{key} ({got:g} rad) must lie within the soft limits "
                    f"safety.angle_min_rad..angle_max_rad ({sf.angle_min_rad:g}.."
                    f"{sf.angle_max_rad:g} rad)")

        sim = self.hal.sim
        if sim is not None:
            # the twin plays hardware beside the loop: the loop keeps the higher priority,
            # and a read waiting for a frozen twin must not make a timing gap by itself
            if self.rt.priority > 0 and sim.priority >= self.rt.priority:
                raise ValueError(f"hal.sim.priority ({sim.priority}) must be below "
                                 f"rt.priority ({self.rt.priority})")
            if sim.frozen_twin_wait_s >= self.loop.max_gap_s:
                raise ValueError(f"hal.sim.frozen_twin_wait_s ({sim.frozen_twin_wait_s:g} s) "
                                 f"must be below loop.max_gap_s ({self.loop.max_gap_s:g} s)")
            if sim.frozen_twin_after_s >= self.safety.stale_input_s:
                raise ValueError(f"hal.sim.frozen_twin_after_s ({sim.frozen_twin_after_s:g} "
                                 f"s) must be below safety.stale_input_s "
                                 f"({self.safety.stale_input_s:g} s)")

    @property
    def period_s(self) -> float:
        """Loop period, s."""
        return 1.0 / self.loop.rate_hz


def _abs(p: str, base: Path) -> str:
    if not p:
        return p
    q = Path(p).expanduser()
    return os.path.normpath(q if q.is_absolute() else (base / q))


def _resolve_paths(obj, names: tuple[str, ...], base: Path):
    """Replace the named str fields of a dataclass with absolute paths (if present)."""
    fields = {f.name for f in dataclasses.fields(obj)}
    changes = {
        n: _abs(getattr(obj, n), base)
        for n in names
        if n in fields and isinstance(getattr(obj, n), str)
    }
    return dataclasses.replace(obj, **changes) if changes else obj


def resolve(settings: Settings, base: Path) -> Settings:
    """``settings`` with every relative path made absolute against ``base``."""
    return dataclasses.replace(
        settings,
        calibration_dir=_abs(settings.calibration_dir, base),
        control=_resolve_paths(settings.control, ("controller", "model_set"), base),
        daemon=_resolve_paths(settings.daemon, ("socket", "state_dir"), base),
    )


def load_settings(path: str | Path) -> Settings:
    """Load a configuration file; relative paths inside it resolve against the folder of
    the file (``calibration_dir: calibration`` beside ``/etc/pam-rt/rig.yaml`` is
    ``/etc/pam-rt/calibration``), wherever the command runs from.

    Raises :class:`pam_rt.config.ConfigError` naming the file, key and reason.
    """
    return resolve(load(path, Settings), Path(path).expanduser().resolve().parent)
