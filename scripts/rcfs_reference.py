"""A per-problem numpy Gauss-Newton iLQR written as the RCFS scripts write it (benchmark only).

The paper group's *Robotics Codes From Scratch* (``iLQR_manipulator.py``) solves one problem
at a time with the literal matrices of eq. 8: ``Su = dt kron(tril(1), I)``, ``Sx``, the
block-diagonal Jacobian ``J`` and precision ``Q`` of all steps, and
``du = (Su^T J^T Q J Su + R)^-1 (-Su^T J^T Q f - R u)`` by ``np.linalg.solve``, then a
backtracking line search. This module does exactly that for the Panda pose-tracking problem
of ``scripts.benchmark_ilqr``: the residual of step t is the position error and the rotation
error ``phi = Log(R_ref^T R)`` (SO(3) logarithm, Jacobian ``Jr^-1(phi) R^T J_w``), plus the
joint-limit residuals: the problem of ``scripts.analytic_pose.LeanPoseResidual``. Forward kinematics and the
geometric Jacobian are a numpy port of the constants of
:class:`torchgeom.robots.kinematics.ChainKernel`, one configuration per call.
"""

from __future__ import annotations

import numpy as np

from torchgeom.robots.kinematics import ChainKernel


class NumpyChain:
    """Forward kinematics and geometric Jacobian of a :class:`ChainKernel`, in numpy."""

    def __init__(self, kernel: ChainKernel):
        self.blocks = kernel._blocks.numpy()  # (D, 3, 11)
        self.tool = kernel._tool.numpy()  # (3, 4)
        self.revolute = kernel._revolute.numpy()

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``q (D,)`` -> position ``(3,)``, rotation ``(3, 3)``, Jacobian ``(6, D)``."""
        R, p = np.eye(3), np.zeros(3)
        axes, origins = [], []
        for i, block in enumerate(self.blocks):
            X = R @ block
            p = p + X[:, 9]
            z = X[:, 10]
            if self.revolute[i]:
                R = X[:, 0:3] + np.cos(q[i]) * X[:, 3:6] + np.sin(q[i]) * X[:, 6:9]
            else:
                R = X[:, 0:3] + X[:, 3:6]
                p = p + q[i] * z
            axes.append(z)
            origins.append(p)
        end = R @ self.tool
        position = p + end[:, 3]
        J = np.zeros((6, len(axes)))
        for i, (z, o) in enumerate(zip(axes, origins)):
            J[:3, i] = np.cross(z, position - o) if self.revolute[i] else z
            J[3:, i] = z if self.revolute[i] else 0.0
        return position, end[:, :3], J


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of ``R (3, 3)``."""
    cos = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return 0.5 * w if angle < 1e-8 else angle / (2 * np.sin(angle)) * w


def inverse_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """``Jr^-1(phi)`` of SO(3), ``(3, 3)``."""
    theta = np.linalg.norm(phi)
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    c = 1 / 12 if theta < 1e-6 else 1 / theta**2 - (1 + np.cos(theta)) / (2 * theta * np.sin(theta))
    return np.eye(3) + 0.5 * K + c * K @ K


def solve(
    chain: NumpyChain,
    q0: np.ndarray,
    p_ref: np.ndarray,
    R_ref: np.ndarray,
    weights: np.ndarray,
    control_weight: float,
    dt: float,
    start: int,
    limits: tuple[np.ndarray, np.ndarray],
    limit_weight: float,
    iterations: int,
) -> tuple[np.ndarray, float]:
    """One problem, ``iterations`` Gauss-Newton steps of eq. 8 with a backtracking line search.

    Args:
        q0: ``(D,)``; p_ref, R_ref: ``(T, 3)``, ``(T, 3, 3)``; weights: precision diagonal ``(6,)``.

    Returns:
        the commands ``(T, D)`` and the final cost.
    """
    T, D = p_ref.shape[0], q0.shape[0]
    lower, upper = limits
    Su = dt * np.kron(np.tril(np.ones((T, T))), np.eye(D))  # q_1..q_T = Sx q0 + Su u
    Sx = np.kron(np.ones((T, 1)), np.eye(D))
    active = (np.arange(T) >= start).astype(float)
    Q = np.kron(np.diag(active), np.diag(weights))  # (6T, 6T)
    Rm = control_weight * np.eye(T * D)

    def residuals(x: np.ndarray, with_jacobian: bool):
        f, J = np.zeros(6 * T), np.zeros((6 * T, T * D))
        for t in range(T):
            p, R, Jt = chain.fk_jacobian(x[t * D : (t + 1) * D])
            f[6 * t : 6 * t + 3] = p - p_ref[t]
            phi = so3_log(R_ref[t].T @ R)
            f[6 * t + 3 : 6 * t + 6] = phi
            if with_jacobian:
                J[6 * t : 6 * t + 3, t * D : (t + 1) * D] = Jt[:3]
                J[6 * t + 3 : 6 * t + 6, t * D : (t + 1) * D] = inverse_right_jacobian(phi) @ R.T @ Jt[3:]
        over, under = x > np.tile(upper, T), x < np.tile(lower, T)
        fl = np.where(over, x - np.tile(upper, T), 0.0) + np.where(under, np.tile(lower, T) - x, 0.0)
        return f, J, fl, over.astype(float) - under.astype(float)  # limit Jacobian: its diagonal

    def cost(u: np.ndarray) -> float:
        x = Su @ u + Sx @ q0
        f, _, fl, _ = residuals(x, False)
        return float(f @ Q @ f + u @ Rm @ u + limit_weight * fl @ fl)

    u = np.zeros(T * D)
    c = cost(u)
    for _ in range(iterations):
        x = Su @ u + Sx @ q0
        f, J, fl, Jl = residuals(x, True)
        lhs = Su.T @ (J.T @ Q @ J + limit_weight * np.diag(Jl**2)) @ Su + Rm
        rhs = -Su.T @ (J.T @ Q @ f + limit_weight * Jl * fl) - Rm @ u
        du = np.linalg.solve(lhs, rhs)
        alpha = 1.0
        while alpha > 1e-9:
            trial = cost(u + alpha * du)
            if trial < c:
                u, c = u + alpha * du, trial
                break
            alpha *= 0.5
    return u.reshape(T, D), c
