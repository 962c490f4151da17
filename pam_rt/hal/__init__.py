"""Hardware abstraction layer: the loop talks volts to a backend (NI-DAQmx or the twin)."""

from pam_rt.hal.base import AI_ANGLE, AI_PRESSURE, N_AI, Hal, HalError, HalFault

__all__ = ["AI_ANGLE", "AI_PRESSURE", "N_AI", "Hal", "HalError", "HalFault"]
