"""The zero-order-hold equivalent of a continuous LQ cost.

Shared by the sampled-data designs: the discrete LQR of :mod:`mwip.control.lqr` and the
LQI of :mod:`mwip.control.tracking`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["zoh_cost"]


def zoh_cost(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, Ts: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return the exact sampled-data equivalent of the continuous cost (Van Loan).

    Parameters
    ----------
    A, B : ndarray
        Continuous model ``x' = A x + B u``, (n, n) and (n, m).
    Q, R : ndarray
        Weights of the cost, the integral of ``x'Qx + u'Ru``, (n, n) and (m, m).
    Ts : float
        Sampling period (s); the input is held over each period.

    Returns
    -------
    Phi, Gamma, Qd, Rd, Nd : ndarray
        The sampled model ``x+ = Phi x + Gamma u`` and the weights of the equal discrete
        cost, the sum of ``x'Qd x + 2 x'Nd u + u'Rd u``.
    """
    import scipy.linalg  # here, not at import: ``import mwip`` stays light

    n, m = B.shape
    Az = np.zeros((n + m, n + m))
    Az[:n, :n] = A
    Az[:n, n:] = B
    Qz = scipy.linalg.block_diag(Q, R)
    big = np.zeros((2 * (n + m), 2 * (n + m)))
    big[: n + m, : n + m] = -Az.T
    big[: n + m, n + m :] = Qz
    big[n + m :, n + m :] = Az
    E = scipy.linalg.expm(big * Ts)
    Phi_z = E[n + m :, n + m :]
    Qd_z = Phi_z.T @ E[: n + m, n + m :]
    Qd_z = 0.5 * (Qd_z + Qd_z.T)
    return Phi_z[:n, :n], Phi_z[:n, n:], Qd_z[:n, :n], Qd_z[n:, n:], Qd_z[:n, n:]
