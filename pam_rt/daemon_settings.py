"""Schema of the ``daemon:`` section of config/sim.yaml and config/rig.yaml (manager side)."""

from __future__ import annotations

from dataclasses import dataclass

from pam_rt.config import spec


@dataclass(frozen=True)
class DaemonSettings:
    #: Unix socket path; "" = $RUNTIME_DIRECTORY/pam-rt.sock, else /run/pam-rt/pam-rt.sock.
    socket: str = ""
    #: Where runs are recorded; "" = $STATE_DIRECTORY, else /var/lib/pam-rt.
    state_dir: str = ""
    #: Peers (SO_PEERCRED) allowed to talk to the daemon, besides root and the daemon's user.
    allowed_users: tuple[str, ...] = ()
    allowed_groups: tuple[str, ...] = ("pam-rt",)
    #: Largest request line accepted, bytes.
    max_message_bytes: int = spec(default=65536, ge=256, le=16 * 1024 * 1024)
