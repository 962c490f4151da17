"""sd_notify(3) without a dependency: datagrams to ``$NOTIFY_SOCKET``.

Without ``$NOTIFY_SOCKET`` (not started by systemd with ``Type=notify``) every call is a
no-op returning ``False``. A leading ``@`` in the socket path names a Linux abstract
socket (the ``@`` becomes a NUL byte).

The watchdog interval comes from ``$WATCHDOG_USEC`` (microseconds) and applies only when
``$WATCHDOG_PID`` is unset or names this process (see sd_watchdog_enabled(3)).
"""

from __future__ import annotations

import os
import socket


class Notifier:
    """Sends sd_notify messages. Keeps one unconnected datagram socket."""

    def __init__(self, env: dict[str, str] | None = None):
        env = dict(os.environ) if env is None else env
        path = env.get("NOTIFY_SOCKET", "")
        self._addr: str | bytes | None = None
        if path:
            self._addr = ("\0" + path[1:]) if path.startswith("@") else path
        self._sock: socket.socket | None = None
        self.watchdog_usec = _watchdog_usec(env)

    @property
    def enabled(self) -> bool:
        return self._addr is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to send WATCHDOG=1 (half of WATCHDOG_USEC), seconds; None = no watchdog."""
        if not self.watchdog_usec:
            return None
        return self.watchdog_usec / 2e6

    def notify(self, **fields: str | int) -> bool:
        """Send ``KEY=value`` lines, e.g. ``notify(READY=1, STATUS="holding")``.

        Returns whether a datagram was sent; never raises (systemd going away must not
        take the daemon down) and never blocks: a receiver whose queue is full (a datagram
        socket queues only a few messages) loses this message instead of stalling the
        manager's drain loop.
        """
        if self._addr is None:
            return False
        msg = "\n".join(f"{k}={_one_line(v)}" for k, v in fields.items()).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(
                    socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
            self._sock.sendto(msg, self._addr)
            return True
        except OSError:
            return False

    def ready(self, status: str | None = None) -> bool:
        return self.notify(READY=1, **({"STATUS": status} if status else {}))

    def status(self, text: str) -> bool:
        return self.notify(STATUS=text)

    def watchdog(self) -> bool:
        return self.notify(WATCHDOG=1)

    def stopping(self, status: str | None = None) -> bool:
        return self.notify(STOPPING=1, **({"STATUS": status} if status else {}))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(v: str | int) -> str:
    return str(v).replace("\n", " ")


def _watchdog_usec(env: dict[str, str]) -> int | None:
    raw = env.get("WATCHDOG_USEC")
    if not raw:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.strip() != str(os.getpid()):
        return None
    try:
        usec = int(raw)
    except ValueError:
        return None
    return usec if usec > 0 else None
