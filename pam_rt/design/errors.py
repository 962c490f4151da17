"""The one error type of the off-line design tools."""

from __future__ import annotations


class DesignError(ValueError):
    """A design input is unusable (bad weight, rate too low, unstable design ...).

    ``source`` names the file or option the problem comes from (``""`` when none), ``key``
    the item inside it; the message reads ``source: key: reason`` like ConfigError's, so
    the CLI prints it as one clear line.
    """

    def __init__(self, reason: str, *, source: str = "", key: str = ""):
        self.source = source
        self.key = key
        self.reason = reason
        where = "".join(f"{part}: " for part in (source, key) if part)
        super().__init__(where + reason)
