"""Batched Gauss-Newton iLQR for joint-velocity commands (paper section III, eq. 8).

B problems are solved at once. Each has the single-integrator dynamics
``q_{t+1} = q_t + dt u_t`` (stacked: ``q = S_q q_0 + S_u u``) and the cost (eq. 7
summed over time, plus optional joint-limit residuals)::

    c(u) = sum_t a_t ||f_t(q_t)||^2_{Q_t} + sum_t ||u_t||^2_R + w sum_t ||l(q_t)||^2,

with ``a_t`` the mask of active time steps and ``l(q) = relu(q - upper) + relu(lower - q)``.
Every iteration linearises the residuals, computes the Gauss-Newton step of eq. 8
(dense Cholesky solve or Riccati recursion: the same step) and runs a backtracking
line search on the true cost, with a step size, a stopping test and a failure flag
per problem. A problem that fails is frozen with its reason; the others go on, and
nothing of the failed problem (NaN included) reaches them.
"""

from __future__ import annotations

import math
import operator
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.control.dense import dense_step
from torchgeom.control.riccati import riccati_step

__all__ = ["ILQRResult", "ilqr", "rollout", "residual_jacobian"]

Residual = Callable[[Tensor], Tensor]


@dataclass
class ILQRResult:
    """Outcome of :func:`ilqr` for B problems of horizon T and D joints.

    Attributes:
        u: commands ``u_0 .. u_{T-1}``, ``(B, T, D)``.
        q: states ``q_1 .. q_T`` they reach, ``(B, T, D)``.
        cost: final true cost per problem, ``(B,)``.
        cost_history: cost after each global iteration, ``(iterations_run + 1, B)``;
            a frozen or converged problem repeats its value.
        iterations: accepted Gauss-Newton steps per problem, ``(B,)`` int64.
        converged: per-problem flag, ``(B,)`` bool.
        reason: one string per problem: ``"converged"``, ``"max_iter"``,
            ``"non-finite cost"``, ``"non-finite jacobian"``, ``"indefinite precision"``,
            ``"singular step"`` or ``"line search failed"``.
        gains: feedback gains ``K_t`` of the Riccati pass linearised at the returned
            plan, ``(B, T, D, D)``, so that ``du_t = k_t + K_t dq_t`` around it
            (zeros where that linearisation fails); None if not requested.
    """

    u: Tensor
    q: Tensor
    cost: Tensor
    cost_history: Tensor
    iterations: Tensor
    converged: Tensor
    reason: list[str]
    gains: Tensor | None


def rollout(q0: Tensor, u: Tensor, dt: float) -> Tensor:
    """States ``q_1 .. q_T`` of ``q_{t+1} = q_t + dt u_t``: ``(B, D), (B, T, D) -> (B, T, D)``."""
    return q0.unsqueeze(-2) + dt * u.cumsum(dim=-2)


def residual_jacobian(residual: Residual, q: Tensor) -> tuple[Tensor, Tensor]:
    """Residuals and their exact Jacobian at states ``q (B, T, D)``.

    Uses ``residual.jacobian(q)`` when the callable has it. Otherwise autograd: the
    residual at time t depends on ``q_t`` only, so one reverse pass per residual
    component ``i`` (with ``grad_outputs`` one-hot on ``i``) gives row ``i`` of every
    ``J_t`` of every problem at once. No ``torch.func`` (forward kinematics code may
    write in place).

    Returns:
        ``f (B, T, r)`` and ``J (B, T, r, D)``, both detached.
    """
    if hasattr(residual, "jacobian"):
        f, J = residual.jacobian(q)
        return f.detach(), J.detach()
    with torch.enable_grad():
        qv = q.detach().requires_grad_(True)
        f = residual(qv)
        r = f.shape[-1]
        zero = torch.zeros(q.shape[:-1] + (r, q.shape[-1]), dtype=q.dtype, device=q.device)
        if not f.requires_grad or r == 0:
            return f.detach(), zero
        rows = []
        for i in range(r):
            onehot = torch.zeros_like(f)
            onehot[..., i] = 1.0
            (row,) = torch.autograd.grad(f, qv, onehot, retain_graph=i < r - 1, allow_unused=True)
            rows.append(zero[..., 0, :] if row is None else row)
    return f.detach(), torch.stack(rows, dim=-2)


class _Clock:
    """Seconds spent in each phase of :func:`ilqr`, added into a user's dict (off when None).

    ``lap(key)`` charges the time since the previous lap to ``key``, so the keys partition
    the whole call. On CUDA it synchronises first, so that the seconds are those of the
    kernels, not of their launches.
    """

    KEYS = ("jacobian", "solve", "line_search", "gains", "other")

    def __init__(self, timings: dict[str, float] | None):
        self.timings = timings
        self.cuda: torch.device | None = None
        if timings is not None:
            for key in self.KEYS:
                timings.setdefault(key, 0.0)
            self.last = time.perf_counter()

    def lap(self, key: str) -> None:
        if self.timings is None:
            return
        if self.cuda is not None:
            torch.cuda.synchronize(self.cuda)
        now = time.perf_counter()
        self.timings[key] += now - self.last
        self.last = now


def _finite_model(H: Tensor, g: Tensor) -> Tensor:
    """``(B,)``: True where the Gauss-Newton model of a problem is finite."""
    return torch.isfinite(H).flatten(1).all(1) & torch.isfinite(g).flatten(1).all(1)


def _neutral_elsewhere(H: Tensor, g: Tensor, keep: Tensor) -> tuple[Tensor, Tensor]:
    """The model where ``keep (B,)``, elsewhere ``H = I``, ``g = 0`` (a harmless, finite problem)."""
    eye = torch.eye(H.shape[-1], dtype=H.dtype, device=H.device)
    return torch.where(_per_problem(H, keep), H, eye), torch.where(_per_problem(g, keep), g, torch.zeros_like(g))


def _positive_semidefinite(Q: Tensor) -> Tensor:
    """``(B,)``: True where every ``Q_t`` of a problem ``(B, T, r, r)`` is PSD up to rounding."""
    eigenvalues = torch.linalg.eigvalsh(Q)
    scale = eigenvalues.abs().amax(dim=(-1, -2)).clamp_min(torch.finfo(Q.dtype).tiny)
    return eigenvalues.amin(dim=(-1, -2)) >= -1e3 * torch.finfo(Q.dtype).eps * scale


def _per_problem(x: Tensor, mask: Tensor) -> Tensor:
    """Broadcast a ``(B,)`` mask against ``x (B, ...)``."""
    return mask.reshape(mask.shape + (1,) * (x.dim() - 1))


class _Problem:
    """Validated data of a batched problem and its cost and linearisation."""

    def __init__(self, residual, q0, dt, R, Q, active, limits, limit_weight):
        self.residual, self.q0, self.dt, self.R, self.Q = residual, q0, dt, R, Q
        self.active = active[None, :, None]  # (1, T, 1)
        self.limits, self.limit_weight = limits, limit_weight

    def _masked(self, x: Tensor) -> Tensor:
        mask = self.active if x.dim() == 3 else self.active[..., None]
        return torch.where(mask, x, torch.zeros((), dtype=x.dtype, device=x.device))

    def _limit_residual(self, q: Tensor) -> tuple[Tensor, Tensor]:
        lower, upper = self.limits
        over, under = q > upper, q < lower
        value = torch.where(over, q - upper, torch.zeros_like(q)) + torch.where(under, lower - q, torch.zeros_like(q))
        return value, over.to(q.dtype) - under.to(q.dtype)

    def cost(self, q: Tensor, u: Tensor, f: Tensor, Q: Tensor | None = None) -> Tensor:
        """True cost ``(B,)`` from states, commands and residuals ``f (B, T, r)``
        (``Q``: the precisions of these B problems, default all)."""
        f = self._masked(f)
        Q = self.Q if Q is None else Q
        c = torch.einsum("btr,btrs,bts->b", f, Q, f) + torch.einsum("btd,de,bte->b", u, self.R, u)
        if self.limits is not None:
            value, _ = self._limit_residual(q)
            c = c + self.limit_weight * value.square().sum(dim=(1, 2))
        return c

    def evaluate(self, u: Tensor, index: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """States and true cost of commands ``u (B, T, D)``, or of the problems ``index``
        only (``u (len(index), T, D)``; the residual must then have ``take``)."""
        if index is None:
            q0, Q, residual = self.q0, None, self.residual
        else:
            q0, Q, residual = self.q0[index], self.Q[index], self.residual.take(index)
        q = rollout(q0, u, self.dt)
        with torch.no_grad():
            f = residual(q)
        return q, self.cost(q, u, f, Q)

    def linearise(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """Gauss-Newton model at ``q``: ``H = J^T Q J (B, T, D, D)``, ``g = J^T Q f (B, T, D)``."""
        f, J = residual_jacobian(self.residual, q)
        B, T, D = q.shape
        r = self.Q.shape[-1]
        if f.shape != (B, T, r) or J.shape != (B, T, r, D):
            raise ValueError(
                f"residual must give f of shape {(B, T, r)} and J of shape {(B, T, r, D)}, "
                f"got {tuple(f.shape)} and {tuple(J.shape)}"
            )
        if f.dtype != q.dtype or J.dtype != q.dtype:
            raise TypeError(f"residual.jacobian must return f and J of dtype {q.dtype} (that of q0), got {f.dtype} and {J.dtype}")
        f, J = self._masked(f), self._masked(J)
        QJ = self.Q @ J
        H = J.transpose(-1, -2) @ QJ
        g = (QJ.transpose(-1, -2) @ f.unsqueeze(-1)).squeeze(-1)
        if self.limits is not None:
            value, slope = self._limit_residual(q)
            H = H + self.limit_weight * torch.diag_embed(slope.square())
            g = g + self.limit_weight * slope * value
        return 0.5 * (H + H.transpose(-1, -2)), g

    def predicted_decrease(self, H: Tensor, g: Tensor, u: Tensor, du: Tensor) -> Tensor:
        """Decrease of the true cost predicted by the Gauss-Newton model, ``(B,)``."""
        dq = self.dt * du.cumsum(dim=1)
        Rdu = du @ self.R.transpose(-1, -2)
        linear = (g * dq).sum(dim=(1, 2)) + (u * Rdu).sum(dim=(1, 2))
        quadratic = torch.einsum("btd,btde,bte->b", dq, H, dq) + (du * Rdu).sum(dim=(1, 2))
        return -(2.0 * linear + quadratic)


def _integer(name: str, value: object, minimum: int) -> int:
    """``value`` as an int ``>= minimum``, or ``ValueError`` naming ``name``."""
    try:
        if isinstance(value, bool):
            raise TypeError
        value = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}") from None
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value}")
    return value


def _validate(residual, q0, horizon, dt, control_weight, precision, active, start, joint_limits,
              limit_weight, u_init, max_iter, solver):
    """Check the user inputs of :func:`ilqr`; return the tensors in q0's dtype and device."""
    if not callable(residual):
        raise TypeError(f"residual must be callable, got {type(residual).__name__}")
    q0 = checks.as_float_tensor("q0", q0).detach()
    if q0.dim() != 2:
        raise ValueError(f"q0 must have shape (B, D), got {tuple(q0.shape)}")
    checks.check_finite("q0", q0)
    B, D = q0.shape
    like = dict(dtype=q0.dtype, device=q0.device)
    T = _integer("horizon", horizon, 1)
    dt = checks.check_positive("dt", dt)
    if solver not in ("riccati", "dense"):
        raise ValueError(f"solver must be 'riccati' or 'dense', got {solver!r}")
    max_iter = _integer("max_iter", max_iter, 0)

    R = checks.as_float_tensor("control_weight", control_weight).detach().to(**like)
    if R.dim() == 0:
        R = R * torch.eye(D, **like)
    elif R.shape == (D,):
        R = torch.diag(R)
    elif R.shape != (D, D):
        raise ValueError(f"control_weight must be a scalar, ({D},) or ({D}, {D}), got {tuple(R.shape)}")
    checks.check_finite("control_weight", R)
    if not torch.allclose(R, R.T) or int(torch.linalg.cholesky_ex(R).info) != 0:
        raise ValueError("control_weight must be symmetric positive definite")

    Q = checks.as_float_tensor("precision", precision).detach().to(**like)
    given = tuple(Q.shape)
    if Q.dim() == 3:
        Q = Q.expand(B, *Q.shape)
    if Q.dim() != 4 or Q.shape[0] != B or Q.shape[1] != T or Q.shape[2] != Q.shape[3] or Q.shape[3] == 0:
        raise ValueError(f"precision must have shape (T, r, r) or (B, T, r, r) with B={B}, T={T}, r >= 1, "
                         f"got {given}")
    checks.check_finite("precision", Q)
    Q = 0.5 * (Q + Q.transpose(-1, -2))

    mask = torch.ones(T, dtype=torch.bool, device=q0.device)
    if active is not None:
        active = torch.as_tensor(active, device=q0.device)
        if active.shape != (T,) or active.dtype != torch.bool:
            raise ValueError(f"active must be a bool tensor of shape ({T},), got {active.dtype} {tuple(active.shape)}")
        mask = mask & active
    start = _integer("start", start, 0)
    if start > T:
        raise ValueError(f"start must be an integer in [0, {T}] (the horizon), got {start}")
    mask[:start] = False

    limits = None
    if joint_limits is not None:
        if len(joint_limits) != 2:
            raise ValueError("joint_limits must be a pair (lower, upper)")
        lower, upper = (checks.as_float_tensor(f"joint_limits {n}", x).detach().to(**like)
                        for n, x in zip(("lower", "upper"), joint_limits))
        for name, x in (("joint_limits lower", lower), ("joint_limits upper", upper)):
            if x.shape != (D,):
                raise ValueError(f"{name} must have shape ({D},), got {tuple(x.shape)}")
            if bool(torch.isnan(x).any()):
                raise ValueError(f"{name} must not contain NaN")
        if bool((lower > upper).any()):
            raise ValueError("joint_limits lower must be <= upper in every joint")
        limits = (lower, upper)
    limit_weight = float(limit_weight)
    if not (math.isfinite(limit_weight) and limit_weight >= 0):
        raise ValueError(f"limit_weight must be a finite number >= 0, got {limit_weight}")

    if u_init is None:
        u = torch.zeros(B, T, D, **like)
    else:
        u = checks.as_float_tensor("u_init", u_init).detach().to(**like)
        if u.shape != (B, T, D):
            raise ValueError(f"u_init must have shape (B, T, D) = {(B, T, D)}, got {tuple(u.shape)}")
        checks.check_finite("u_init", u)
        u = u.clone()
    with torch.no_grad():
        try:
            f = residual(rollout(q0, u, dt))
        except RuntimeError as err:  # e.g. a PoseResidual's per-problem object pose of another batch size
            raise ValueError(f"residual failed on states q of shape (B, T, D) = {(B, T, D)} ({err}); its per-problem "
                             f"inputs (a PoseResidual's object_position, object_rotation, means) must have B = {B}") from err
    if not isinstance(f, Tensor) or f.shape != (B, T, Q.shape[-1]):
        given = tuple(f.shape) if isinstance(f, Tensor) else type(f).__name__
        raise ValueError(f"residual must map q (B, T, D) = {(B, T, D)} to (B, T, r) = {(B, T, Q.shape[-1])} "
                         f"(r from precision), got {given}")
    if f.dtype != q0.dtype:
        raise TypeError(f"residual must return dtype {q0.dtype} (that of q0), got {f.dtype}")
    return _Problem(residual, q0, dt, R, Q, mask, limits, limit_weight), u, max_iter


def ilqr(
    residual: Residual,
    q0: Tensor,
    horizon: int,
    dt: float,
    control_weight: float | Tensor,
    precision: Tensor,
    *,
    active: Tensor | None = None,
    start: int = 0,
    joint_limits: Sequence[Tensor] | None = None,
    limit_weight: float = 1e3,
    u_init: Tensor | None = None,
    max_iter: int = 100,
    tol: float | None = None,
    step_tol: float | None = None,
    solver: str = "riccati",
    ls_factor: float = 0.5,
    ls_max_steps: int = 30,
    armijo: float = 1e-4,
    compute_gains: bool = True,
    early_stop: bool = True,
    timings: dict[str, float] | None = None,
) -> ILQRResult:
    """Minimise the cost of B joint-velocity problems by Gauss-Newton iLQR (eq. 8).

    Args:
        residual: maps states ``q (B, T, D)`` (``q_1 .. q_T``) to residuals
            ``f (B, T, r)``; ``f[:, t]`` must depend on ``q[:, t]`` only. An optional
            method ``jacobian(q) -> (f, J (B, T, r, D))`` replaces autograd; an optional
            ``take(index) -> residual`` of the problems ``index`` lets the line search
            evaluate only the problems still searching.
        q0: initial states ``(B, D)``; its dtype and device are used throughout.
        horizon: number of commands T.
        dt: integrator time step (> 0).
        control_weight: R, a scalar, ``(D,)`` (diagonal) or ``(D, D)``, positive definite.
        precision: Q_t, ``(T, r, r)`` or ``(B, T, r, r)``, symmetric PSD (symmetrised).
        active: ``(T,)`` bool mask of the time steps whose residuals count.
        start: residuals at time indices ``< start`` do not count (the paper: 20th step).
        joint_limits: ``(lower (D,), upper (D,))``; violations are residuals of weight
            ``limit_weight`` at every step.
        u_init: initial commands ``(B, T, D)``; zeros by default.
        max_iter: maximum number of Gauss-Newton iterations.
        tol: stop when the predicted or achieved relative cost decrease is below it
            (default 1e-9 in float64, ``100 eps`` otherwise).
        step_tol: stop when ``||du|| <= step_tol (1 + ||u||)`` (default: ``tol``).
        solver: ``"riccati"`` (O(T D^3)) or ``"dense"`` (the ``(DT x DT)`` system of eq. 8).
        ls_factor, ls_max_steps, armijo: backtracking line search: step sizes
            ``ls_factor^j``, accepted when ``c(u + a du) <= c(u) - armijo a pred``.
        compute_gains: also return the Riccati gains linearised at the final plan.
        early_stop: False runs exactly ``max_iter`` iterations (for benchmarks): the
            stopping tests are skipped, and a problem whose predicted decrease is below
            working precision (``100 eps |cost|``) keeps its commands for that iteration
            instead of being line-searched and marked converged. Failures still freeze
            a problem. Its reason is then ``"max_iter"`` (or a failure's).
        timings: if a dict, seconds are added into it under ``"jacobian"`` (residuals,
            kinematics and their Jacobians, and the model ``H, g``), ``"solve"`` (the
            dense or Riccati step), ``"line_search"``, ``"gains"`` (the final
            linearisation and Riccati pass of ``compute_gains``) and ``"other"`` (the
            rest: validation, stopping tests, bookkeeping); their sum is the call's
            wall time. None (default) costs nothing.

    Returns:
        :class:`ILQRResult`.

    Raises:
        ValueError / TypeError: on invalid inputs, naming the argument.
    """
    clock = _Clock(timings)
    problem, u, max_iter = _validate(residual, q0, horizon, dt, control_weight, precision, active, start,
                                     joint_limits, limit_weight, u_init, max_iter, solver)
    q0, dt = problem.q0, problem.dt
    clock.cuda = q0.device if q0.is_cuda else None
    B = q0.shape[0]
    eps = torch.finfo(q0.dtype).eps
    tol = max(1e-9, 100 * eps) if tol is None else checks.check_positive("tol", tol)
    step_tol = tol if step_tol is None else checks.check_positive("step_tol", step_tol)
    if not 0 < ls_factor < 1:
        raise ValueError(f"ls_factor must lie in (0, 1), got {ls_factor}")
    if not 0 <= armijo < 1:
        raise ValueError(f"armijo must lie in [0, 1), got {armijo}")
    ls_max_steps = _integer("ls_max_steps", ls_max_steps, 1)
    zero = torch.zeros((), dtype=q0.dtype, device=q0.device)

    q, cost = problem.evaluate(u)
    running = torch.isfinite(cost)
    reason = ["max_iter" if bool(ok) else "non-finite cost" for ok in running]
    converged = torch.zeros(B, dtype=torch.bool, device=q0.device)
    iterations = torch.zeros(B, dtype=torch.int64, device=q0.device)
    history = [cost.clone()]

    def freeze(mask: Tensor, why: str) -> None:
        nonlocal running
        for b in torch.nonzero(mask).flatten().tolist():
            reason[b] = why
        running = running & ~mask

    # A precision with a negative eigenvalue makes the cost unbounded below: fail that problem.
    freeze(running & ~_positive_semidefinite(problem.Q), "indefinite precision")

    for _ in range(max_iter):
        if not bool(running.any()):
            break
        clock.lap("other")
        H, g = problem.linearise(q)
        clock.lap("jacobian")
        freeze(running & ~_finite_model(H, g), "non-finite jacobian")
        H, g = _neutral_elsewhere(H, g, running)
        u_lin = torch.where(_per_problem(u, running), u, zero)
        clock.lap("other")
        if solver == "dense":
            du, ok = dense_step(H, g, problem.R, u_lin, dt)
        else:
            du, _, ok = riccati_step(H, g, problem.R, u_lin, dt)
        clock.lap("solve")
        freeze(running & ~ok, "singular step")
        du = torch.where(_per_problem(du, running), du, zero)

        # Stopping test before the line search: nothing left to gain.
        pred = problem.predicted_decrease(H, g, u_lin, du)
        at_precision = pred <= 100 * eps * cost.abs()  # no decrease left at working precision
        if early_stop:
            u_norm = u.flatten(1).norm(dim=1)
            small = (pred <= tol * cost.abs()) | (du.flatten(1).norm(dim=1) <= step_tol * (1 + u_norm))
            done = running & small
            converged |= done
            freeze(done, "converged")
        clock.lap("other")

        # Backtracking line search on the true cost, one step size per problem.
        pending = running.clone() if early_stop else running & ~at_precision
        alpha = torch.ones(B, dtype=q0.dtype, device=q0.device)
        new_u, new_q, new_cost = u, q, cost
        for _ in range(ls_max_steps):
            if not bool(pending.any()):
                break
            trial_u = u + alpha[:, None, None] * du
            if hasattr(residual, "take") and int(pending.sum()) < B:
                # Only the problems still searching: later halvings cost a fraction of a batch.
                index = torch.nonzero(pending).flatten()
                sub_q, sub_cost = problem.evaluate(trial_u[index], index)
                trial_q = q.index_copy(0, index, sub_q)
                trial_cost = torch.full_like(cost, math.inf).index_copy(0, index, sub_cost)
            else:
                trial_q, trial_cost = problem.evaluate(trial_u)
            good = pending & torch.isfinite(trial_cost) & (trial_cost <= cost - armijo * alpha * pred)
            new_u = torch.where(_per_problem(u, good), trial_u, new_u)
            new_q = torch.where(_per_problem(q, good), trial_q, new_q)
            new_cost = torch.where(good, trial_cost, new_cost)
            pending = pending & ~good
            alpha = torch.where(pending, alpha * ls_factor, alpha)
        clock.lap("line_search")
        stalled = pending & at_precision
        converged |= stalled
        freeze(stalled, "converged")
        freeze(pending & ~stalled, "line search failed")

        accepted = running & ~pending
        if not early_stop:
            accepted = accepted & ~at_precision  # kept its commands: not a step
        iterations += accepted.to(torch.int64)
        if early_stop:
            step_norm = (new_u - u).flatten(1).norm(dim=1)
            done = accepted & (((cost - new_cost) <= tol * cost.abs())
                               | (step_norm <= step_tol * (1 + new_u.flatten(1).norm(dim=1))))
            converged |= done
            freeze(done, "converged")
        u, q, cost = new_u, new_q, new_cost
        history.append(cost.clone())

    gains = None
    clock.lap("other")
    if compute_gains:
        H, g = problem.linearise(q)
        finite = _finite_model(H, g)
        H, g = _neutral_elsewhere(H, g, finite)
        _, gains, ok = riccati_step(H, g, problem.R, u, dt)
        gains = torch.where(_per_problem(gains, finite & ok), gains, zero)
        clock.lap("gains")
    clock.lap("other")
    return ILQRResult(u=u, q=q, cost=cost, cost_history=torch.stack(history), iterations=iterations,
                      converged=converged, reason=reason, gains=gains)
