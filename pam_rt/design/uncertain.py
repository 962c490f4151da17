"""The LFT form of the uncertain plant (paper, eq. 17-18; Gu et al., ch. 3).

    [x1'; x2'; y_j; y_c; y_k; y] = M [x1; x2; u_j; u_c; u_k; u],   u_* = d_* y_*

with x1 = theta (rad), x2 = theta' (rad/s), u = p (bar gauge), y = theta, and

    theta'' = -p_j u_j + (u - v_c - v_k)/j_m,   v_c = c_m x2 + p_c u_c,
    v_k = k_m x1 + p_k u_k,   y_j = theta'',  y_c = c_m x2,  y_k = k_m x1.

Closing the upper loop with diag(d_j, d_c, d_k) gives exactly eq. 10,
1/(j_m(1 + p_j d_j) s^2 + c_m(1 + p_c d_c) s + k_m(1 + p_k d_k)).

Two misprints of the paper are corrected here: eq. 18's second row has -c_m/j_m in the
u_j column (it must be -p_j, as in its third row), and eq. 17's lower-left entries -p_c,
-p_k flip the sign of d_c, d_k relative to eq. 10 (eq. 18's -p_c/j_m, -p_k/j_m are
consistent with +p_c, +p_k, which is what is used).
"""

from __future__ import annotations

from collections.abc import Sequence

import control
import numpy as np

from pam_rt.design.errors import DesignError
from pam_rt.design.model_set import UncertainModel

#: Number of perturbation channels (d_j, d_c, d_k).
N_DELTA = 3


def lft_matrix(um: UncertainModel) -> np.ndarray:
    """The 6x6 matrix of eq. 18 (corrected): rows [x1', x2', y_j, y_c, y_k, y]."""
    jm, cm, km = um.nominal.j, um.nominal.c, um.nominal.k
    pj, pc, pk = um.relative.j, um.relative.c, um.relative.k
    acc = [-km / jm, -cm / jm, -pj, -pc / jm, -pk / jm, 1.0 / jm]
    return np.array(
        [
            [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
            acc,
            acc,
            [0.0, cm, 0.0, 0.0, 0.0, 0.0],
            [km, 0.0, 0.0, 0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ]
    )


def lft_system(um: UncertainModel) -> control.StateSpace:
    """The LFT plant as a StateSpace: inputs [u_j, u_c, u_k, p], outputs [y_j, y_c, y_k, theta]."""
    m = lft_matrix(um)
    return control.StateSpace(m[:2, :2], m[:2, 2:], m[2:, :2], m[2:, 2:])


def close_lft(sys: control.StateSpace, deltas: Sequence[float]) -> control.StateSpace:
    """Upper LFT F_u(sys, diag(deltas)): the first len(deltas) channels closed by u = d y."""
    A, B, C, D = (np.asarray(x, dtype=float) for x in (sys.A, sys.B, sys.C, sys.D))
    nd = len(deltas)
    dl = np.diag(np.asarray(deltas, dtype=float))
    B1, B2 = B[:, :nd], B[:, nd:]
    C1, C2 = C[:nd, :], C[nd:, :]
    D11, D12, D21, D22 = D[:nd, :nd], D[:nd, nd:], D[nd:, :nd], D[nd:, nd:]
    E = np.eye(nd) - D11 @ dl
    if abs(np.linalg.det(E)) < 1e-12:
        raise DesignError(f"the LFT is ill-posed for deltas {list(deltas)}")
    Ei = np.linalg.inv(E)
    # u_d = d y_d, y_d = C1 x + D11 u_d + D12 u  =>  u_d = d E^-1 (C1 x + D12 u)
    K = dl @ Ei
    A_c = A + B1 @ K @ C1
    B_c = B2 + B1 @ K @ D12
    C_c = C2 + D21 @ K @ C1
    D_c = D22 + D21 @ K @ D12
    return control.StateSpace(A_c, B_c, C_c, D_c)
