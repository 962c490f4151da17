"""H-infinity norm of a stable continuous state-space system, without slycot.

Boyd-Balakrishnan / Bruinsma-Steinbuch level-set iteration: gamma is exceeded at some
frequency iff the Hamiltonian H(gamma) has an eigenvalue on the imaginary axis; the
lower bound is raised to the peak at the midpoints of those frequency intervals until no
crossing is left. Quadratic convergence; exact to ``rtol`` for well-posed systems.
"""

from __future__ import annotations

import numpy as np

from pam_rt.design.errors import DesignError


def sigma_max(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, w: float) -> float:
    """Largest singular value of C (jw I - A)^-1 B + D."""
    n = A.shape[0]
    if n == 0:
        return float(np.linalg.norm(D, 2))
    g = C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D
    return float(np.linalg.norm(g, 2))


def hinf_norm(A, B, C, D, rtol: float = 1e-10) -> tuple[float, float]:
    """(||G||_inf, peak frequency in rad/s) of the stable G = (A, B, C, D).

    Raises DesignError if A is not Hurwitz (the norm is then infinite).
    """
    A, B, C, D = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B, C, D))
    n = A.shape[0]
    if n and np.max(np.linalg.eigvals(A).real) >= 0.0:
        raise DesignError("H-infinity norm of an unstable system is infinite")
    # Initial lower bound: a coarse grid over the pole frequencies, plus 0.
    eig = np.abs(np.linalg.eigvals(A)) if n else np.array([1.0])
    cand = [0.0] + list(np.logspace(np.log10(max(eig.min(), 1e-6)) - 2,
                                    np.log10(max(eig.max(), 1e-6)) + 2, 60))
    vals = [sigma_max(A, B, C, D, w) for w in cand]
    i = int(np.argmax(vals))
    lo, w_peak = vals[i], cand[i]
    lo = max(lo, float(np.linalg.norm(D, 2)))
    if n == 0 or lo == 0.0:
        return lo, w_peak
    m = B.shape[1]
    p = C.shape[0]
    for _ in range(100):
        g = (1.0 + 2.0 * rtol) * lo
        R = D.T @ D - g * g * np.eye(m)
        S = D @ D.T - g * g * np.eye(p)
        Ri = np.linalg.inv(R)
        Si = np.linalg.inv(S)
        H = np.block(
            [
                [A - B @ Ri @ D.T @ C, -g * B @ Ri @ B.T],
                [g * C.T @ Si @ C, -A.T + C.T @ D @ Ri @ B.T],
            ]
        )
        ev = np.linalg.eigvals(H)
        tol = 1e-8 * max(1.0, np.max(np.abs(ev)))
        on_axis = ev[(np.abs(ev.real) < tol) & (ev.imag >= -tol)]
        ws = np.unique(np.round(np.maximum(on_axis.imag, 0.0), 12))
        if ws.size == 1:  # touching at one frequency (or at 0): that is the peak
            return max(lo, sigma_max(A, B, C, D, float(ws[0]))), float(ws[0])
        if ws.size < 2:
            return lo, w_peak
        mids = 0.5 * (ws[:-1] + ws[1:])
        vals = [sigma_max(A, B, C, D, w) for w in mids]
        j = int(np.argmax(vals))
        if vals[j] <= lo:
            return lo, w_peak
        lo, w_peak = vals[j], float(mids[j])
    return lo, w_peak
