"""The ``controller`` verbs: what the loop runs (``controller-show``, and the ``controller``
block of ``status``), and switching it without a restart (``controller-load``).

``controller-load`` takes the controller file's YAML text (the daemon never opens a file
a client names): IDLE only; the manager keeps the text in ``<state_dir>/controllers/``
(named by its hash) and validates it exactly as the control process does at start-up
(:func:`~pam_rt.control.factory.build_cascade` from that file, at the loop's rate, with
the configured outer loop, feedforward and model set). Refused with the reason
(``INVALID_CONTROLLER``, ``NOT_ALLOWED``), nothing changes; accepted, the loop builds the
new cascade after an IDLE tick and answers once it runs it (``Cmd.LOAD_CONTROLLER``), and
every later control process (a ``reset`` after it died) starts with that file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path
from typing import Any

from pam_rt.config import ConfigError
from pam_rt.files.controller import load_controller_file
from pam_rt.ipc import DaemonError
from pam_rt.manager.context import Context
from pam_rt.manager.loop_link import state_name
from pam_rt.manager.runs import file_info
from pam_rt.runtime.loop_commands import text_payload
from pam_rt.runtime.shm import Cmd
from pam_rt.runtime.supervisor import State
from pam_rt.settings.control import ControlSettings

__all__ = ["describe", "brief", "controller_load", "controller_show", "CONTROLLER_HANDLERS"]

#: Where loaded controller files are kept, under the state directory.
CONTROLLERS_DIR = "controllers"
#: Longest ``source`` label a client may give (the file it read), characters.
MAX_SOURCE_CHARS = 4096
#: The loop answers LOAD_CONTROLLER after building the cascade (files, model set): this
#: long on top of ``daemon.ack_timeout_s``, s.
LOAD_ANSWER_EXTRA_S = 10.0


def describe(control: ControlSettings, period_s: float,
             source: str | None = None) -> dict[str, Any]:
    """What ``control`` runs at ``period_s`` [s]: file, outer loop, feedforward, rate,
    order, nominal model (JSON style: units in the names)."""
    out: dict[str, Any] = {"outer": control.outer, "feedforward": control.feedforward,
                           "feedforward_hysteresis": control.feedforward_hysteresis,
                           "feedforward_hysteresis_gain": control.feedforward_hysteresis_gain}
    if control.outer == "hinf":
        info = file_info(control.controller)
        cf = load_controller_file(control.controller)
        nom = cf.nominal
        out.update(file=info["path"], hash=info["hash"], source=source or info["path"],
                   name=cf.name, sample_time_s=cf.sample_time_s,
                   rate_hz=1.0 / cf.sample_time_s, order=cf.ks_discrete.order,
                   gamma=cf.gamma, margin=cf.margin,
                   nominal_model={"j_bar_s2_per_rad": nom.j, "c_bar_s_per_rad": nom.c,
                                  "k_bar_per_rad": nom.k},
                   model_set={"path": cf.model_set.path, "hash": cf.model_set.hash})
    else:
        out.update(file=None, hash=None, source=None, name="pid", sample_time_s=period_s,
                   rate_hz=1.0 / period_s, order=None, gains=dataclasses.asdict(control.pid))
    if control.feedforward != "none":
        out["feedforward_model_set"] = str(control.model_set)
    return out


def _current(ctx: Context) -> dict[str, Any]:
    info = ctx.controller_info
    if info is None:
        info = ctx.controller_info = describe(ctx.settings.control, ctx.settings.period_s)
    return info


def brief(ctx: Context) -> dict[str, Any] | None:
    """The ``status`` block: the active controller file, outer loop, feedforward, rate."""
    try:
        info = _current(ctx)
    except (ConfigError, OSError) as exc:  # the file changed on disk since start-up
        return {"error": str(exc)}
    return {k: info.get(k) for k in ("file", "source", "name", "outer", "feedforward",
                                     "rate_hz")}


def controller_show(ctx: Context, args: dict[str, Any]) -> dict[str, Any]:
    if args:
        raise DaemonError("BAD_REQUEST", f"unexpected argument(s): {', '.join(sorted(args))}")
    try:
        return {"controller": _current(ctx)}
    except (ConfigError, OSError) as exc:
        raise DaemonError("INVALID_CONTROLLER", f"the loaded controller: {exc}") from None


def _store(ctx: Context, text: str) -> Path:
    """The text in ``<state_dir>/controllers/<sha256>.yaml`` (written once, atomically)."""
    folder = ctx.state_dir / CONTROLLERS_DIR
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    path = folder / f"{digest[:16]}.yaml"
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{digest[:16]}.{os.getpid()}.tmp"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    return path


def _request(args: dict[str, Any]) -> tuple[str, str]:
    if "path" in args:
        raise DaemonError("PATH_REFUSED", "the daemon does not open files named by a client: "
                          "send the controller file's YAML text in 'text'")
    extra = set(args) - {"text", "source"}
    if extra:
        raise DaemonError("BAD_REQUEST", f"unexpected argument(s): {', '.join(sorted(extra))}")
    text, source = args.get("text"), args.get("source", "<controller>")
    if not isinstance(text, str):
        raise DaemonError("BAD_REQUEST", "'text' (the controller file's YAML text) is required")
    if not isinstance(source, str) or len(source) > MAX_SOURCE_CHARS:
        raise DaemonError("BAD_REQUEST", f"'source' must be a string of at most "
                                         f"{MAX_SOURCE_CHARS} characters")
    return text, source


def controller_load(ctx: Context, args: dict[str, Any]) -> dict[str, Any]:
    """Validate the controller text as at start-up and switch the IDLE loop to it."""
    text, source = _request(args)
    if ctx.settings.control.outer != "hinf":
        raise DaemonError("NOT_ALLOWED", f"control.outer is {ctx.settings.control.outer!r}: "
                          "only outer 'hinf' runs a controller file (nothing changed)")
    with ctx.link.lock:
        if ctx.children.latched is not None:
            latched = ctx.children.latched
            raise DaemonError("FAULTED", f"{latched.fault.name}: {latched.reason} (reset first)")
        st = ctx.link.read_status()
        if st.get("state") != State.IDLE:
            raise DaemonError("NOT_ALLOWED", f"a controller is loaded in IDLE only (the loop "
                              f"is {state_name(st.get('state', -1))}): stop or abort first")
        try:
            path = _store(ctx, text)
        except OSError as exc:
            raise DaemonError("STORAGE", f"cannot keep the controller in {ctx.state_dir}: "
                              f"{exc.strerror or exc} (nothing changed)") from None
        control = dataclasses.replace(ctx.settings.control, controller=str(path))
        # imported here: the control laws pull in scipy, seconds that the manager's start-up
        # (and a second daemon's refusal) must not pay
        from pam_rt.control.factory import build_cascade
        from pam_rt.model.params import load_plant

        try:
            build_cascade(load_plant(ctx.settings.calibration_dir), control,
                          ctx.settings.period_s)
            info = describe(control, ctx.settings.period_s, source)
        except (ConfigError, ValueError) as exc:
            why = str(exc).replace(str(path), source)
            raise DaemonError("INVALID_CONTROLLER", f"{why} (nothing changed)") from None
        msg = ctx.link.post(Cmd.LOAD_CONTROLLER, text_payload(str(path)),
                            extra_s=LOAD_ANSWER_EXTRA_S)
        ctx.children.controller_path = str(path)
        ctx.controller = file_info(path)  # the run headers' controller from now on
        ctx.controller_info = info
    ctx.log(5, f"controller {source} loaded ({path})")
    return {"message": msg, "controller": info}


CONTROLLER_HANDLERS = {"controller-load": controller_load, "controller-show": controller_show}
