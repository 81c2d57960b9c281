"""Constant-velocity Kalman filtering and gated assignment, shared by fusion and the kf baseline.

State (x, y, vx, vy) in the world frame, px and px/sample, one step = one sample. The process
model is the discrete white-noise acceleration model (Bar-Shalom, *Estimation with
Applications to Tracking*, §6.3.2) with acceleration std ``q`` px/sample².
"""

from __future__ import annotations

import numpy as np

from services.scipy_parts import linear_sum_assignment

F_CV = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
H_POS = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], dtype=float)
_G = np.array([[0.5, 0.0], [0.0, 0.5], [1.0, 0.0], [0.0, 1.0]])
_UNASSIGNED = 1e12


def initial_state(
    position: np.ndarray, position_std_px: float, speed_std: float
) -> tuple[np.ndarray, np.ndarray]:
    """A track born at `position`, at rest with an uncertain velocity."""
    x = np.array([position[0], position[1], 0.0, 0.0], dtype=float)
    P = np.diag([position_std_px**2] * 2 + [speed_std**2] * 2)
    return x, P


def predict(x: np.ndarray, P: np.ndarray, accel_std: float) -> tuple[np.ndarray, np.ndarray]:
    """One sample ahead."""
    Q = accel_std**2 * _G @ _G.T
    return F_CV @ x, F_CV @ P @ F_CV.T + Q


def correct(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, meas_std_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Update with a measured position `z`."""
    R = np.eye(2) * meas_std_px**2
    S = H_POS @ P @ H_POS.T + R
    K = P @ H_POS.T @ np.linalg.inv(S)
    return x + K @ (z - H_POS @ x), (np.eye(4) - K @ H_POS) @ P


def mahalanobis2(
    x: np.ndarray, P: np.ndarray, points: np.ndarray, meas_std_px: float
) -> np.ndarray:
    """Squared Mahalanobis distance of each of `points` (M, 2) to the predicted position."""
    S_inv = np.linalg.inv(P[:2, :2] + np.eye(2) * meas_std_px**2)
    r = points - x[:2]
    return np.einsum("ij,jk,ik->i", r, S_inv, r)


def gated_assignment(cost: np.ndarray, gate: float) -> dict[int, int]:
    """Optimal one-to-one assignment of rows to columns among entries with cost <= `gate`."""
    if cost.size == 0:
        return {}
    masked = np.where(cost <= gate, cost, _UNASSIGNED)
    rows, cols = linear_sum_assignment(masked)
    return {int(r): int(c) for r, c in zip(rows, cols, strict=True) if masked[r, c] < _UNASSIGNED}
