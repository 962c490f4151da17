"""The control settings an off-line run uses: the daemon configuration's, at a rate.

``sim-run`` and ``bench tracking`` run what the daemon would run with the same
configuration file: its controller, outer loop and feedforward, unless the caller
overrides them. A controller is designed for one sample time; when the run's rate
differs from the configured controller's, the shipped naming convention
``<design>_<rate>hz.yaml`` (``fast_M1_w10_1000hz`` -> ``fast_M1_w10_250hz``) picks the
same design at the run's rate, if such a file sits beside it. Anything else is refused
with one line naming the file and the two rates.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

from pam_rt.config import ConfigError
from pam_rt.control.factory import resolve_path
from pam_rt.files.controller import load_controller_file
from pam_rt.settings.control import ControlSettings

__all__ = ["RunConfigError", "control_for_rate", "feedforward_changes", "rate_name"]

#: Relative tolerance of "the controller's sample time is the loop period".
_TS_RTOL = 1e-9
#: ``<design>_<rate>hz`` at the end of a controller file's stem.
_RATE_SUFFIX = re.compile(r"_(\d+(?:\.\d+)?)hz$")


class RunConfigError(ValueError):
    """A controller that does not fit the run (one line: the file and the rates)."""


def rate_name(rate_hz: float) -> str:
    """``1000.0`` -> ``"1000"``, ``312.5`` -> ``"312.5"`` (as in controller file names)."""
    return str(int(rate_hz)) if float(rate_hz).is_integer() else f"{rate_hz:g}"


def _sample_time(path: Path) -> float:
    try:
        return load_controller_file(path).sample_time_s
    except ConfigError as exc:
        raise RunConfigError(str(exc)) from None
    except OSError as exc:
        raise RunConfigError(f"controller file {path}: {exc.strerror or exc}") from None


def _fits(ts: float, rate_hz: float) -> bool:
    return math.isclose(ts, 1.0 / rate_hz, rel_tol=_TS_RTOL)


def feedforward_changes(feedforward: str | None, hysteresis: bool | None) -> dict:
    """The ControlSettings fields an override of the feedforward mode and of the
    hysteresis compensation sets (None: keep the configured one). The compensation rides
    on the scheduled feedforward: another mode given in its place drops it, unless asked
    for (which the cascade then refuses with its reason)."""
    changes: dict = {}
    if feedforward is not None:
        changes["feedforward"] = feedforward
        if feedforward != "scheduled" and hysteresis is None:
            hysteresis = False
    if hysteresis is not None:
        changes["feedforward_hysteresis"] = hysteresis
    return changes


def control_for_rate(
    ctl: ControlSettings, rate_hz: float, *, controller: str | Path | None = None,
    outer: str | None = None, feedforward: str | None = None,
    hysteresis: bool | None = None,
) -> ControlSettings:
    """``ctl`` with the overrides applied and a controller file for ``rate_hz`` [Hz].

    ``controller`` (a path, absolute or against the working folder) replaces the
    configured one and must be designed for ``rate_hz``; the configured one is replaced
    by its ``_<rate>hz`` sibling when its own sample time differs. A ``feedforward``
    other than ``scheduled`` turns the configured hysteresis compensation off (it needs
    the scheduled map) unless ``hysteresis`` says otherwise. Raises
    :class:`RunConfigError`.
    """
    changes: dict = {}
    if outer is not None:
        changes["outer"] = outer
    changes.update(feedforward_changes(feedforward, hysteresis))
    given = controller is not None
    path = resolve_path(controller if given else ctl.controller)
    if (outer or ctl.outer) == "hinf":
        if not path.is_file():
            raise RunConfigError(
                f"controller file not found: {path} (give --controller, or design one with "
                f"pam-rt synth --rate {rate_name(rate_hz)})")
        ts = _sample_time(path)
        if not _fits(ts, rate_hz):
            if given:
                raise RunConfigError(
                    f"controller {path} is designed for {rate_name(1.0 / ts)} Hz, not "
                    f"{rate_name(rate_hz)} Hz (give one for this rate)")
            path = _sibling_for_rate(path, ts, rate_hz)
    changes["controller"] = str(path)
    return dataclasses.replace(ctl, **changes)


def _sibling_for_rate(path: Path, ts: float, rate_hz: float) -> Path:
    """The same design at ``rate_hz`` beside ``path`` (see the module docstring)."""
    m = _RATE_SUFFIX.search(path.stem)
    cand = None
    if m is not None:
        cand = path.with_name(f"{path.stem[:m.start()]}_{rate_name(rate_hz)}hz{path.suffix}")
        if cand.is_file() and _fits(_sample_time(cand), rate_hz):
            return cand
    where = f" and {cand} is no such design" if cand is not None else ""
    raise RunConfigError(
        f"the configured controller {path} is designed for {rate_name(1.0 / ts)} Hz, not "
        f"{rate_name(rate_hz)} Hz{where} (give --controller, or design one with "
        f"pam-rt synth --rate {rate_name(rate_hz)})")

