"""Batched Gauss-Newton iLQR for joint-velocity commands (paper section III, eq. 8).

B problems are solved at once. Each has the single-integrator dynamics
``q_{t+1} = q_t + dt u_t`` (stacked: ``q = S_q q_0 + S_u u``) and the cost (eq. 7
summed over time, plus optional joint-limit residuals)::

    c(u) = sum_t a_t ||f_t(q_t)||^2_{Q_t} + sum_t ||u_t||^2_R + w sum_t ||l(q_t)||^2,

with ``a_t`` the mask of active time steps and ``l(q) = relu(q - upper) + relu(lower - q)``.
Every iteration linearises the residuals, computes the Gauss-Newton step of eq. 8
(Riccati recursion, cyclic reduction or dense Cholesky solve: the same step) and runs a backtracking
line search on the true cost (:mod:`~torchgeom.control.line_search`), with a step size,
a stopping test and a failure flag per problem. A problem that fails is frozen with its
reason; the others go on, and nothing of the failed problem (NaN included) reaches them.
Options: Levenberg-Marquardt damping per problem, several starts per problem solved in
one batch (the best kept), the thread setting of the call (docs/solver.md).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.control.cyclic import cyclic_step
from torchgeom.control.dense import dense_step
from torchgeom.control.line_search import backtracking
from torchgeom.control.riccati import riccati_step

__all__ = ["ILQRResult", "NO_PLAN", "ilqr", "rollout", "residual_jacobian"]

#: Failure reasons after which a problem's commands are no plan to execute (the solver stopped
#: on a broken model, not merely short of convergence).
NO_PLAN = ("non-finite cost", "non-finite jacobian", "indefinite precision", "singular step")

Residual = Callable[[Tensor], Tensor]


@dataclass
class ILQRResult:
    """Outcome of :func:`ilqr` for B problems of horizon T and D joints.

    Attributes:
        u: commands ``u_0 .. u_{T-1}``, ``(B, T, D)``.
        q: states ``q_1 .. q_T`` they reach, ``(B, T, D)``.
        cost: final true cost per problem, ``(B,)``.
        cost_history: cost after each round (linearise or reuse, solve, line search),
            ``(rounds_run + 1, B)``; a frozen or converged problem, and a retry after a
            failed line search, repeats its value.
        iterations: accepted Gauss-Newton steps per problem, ``(B,)`` int64 (the retries
            of a damped solve are rounds, not iterations).
        converged: per-problem flag, ``(B,)`` bool.
        reason: one string per problem: ``"converged"``, ``"max_iter"``,
            ``"non-finite cost"``, ``"non-finite jacobian"``, ``"indefinite precision"``,
            ``"singular step"`` or ``"line search failed"``.
        gains: feedback gains ``K_t`` of the Riccati pass linearised at the returned
            plan, ``(B, T, D, D)``, so that ``du_t = k_t + K_t dq_t`` around it
            (zeros where that linearisation fails); None if not requested.
        warm_start: with several warm starts (initial commands) per problem, the index of
            the one kept, ``(B,)`` int64 (the given ones first, then the generated ones); None
            otherwise.
    """

    u: Tensor
    q: Tensor
    cost: Tensor
    cost_history: Tensor
    iterations: Tensor
    converged: Tensor
    reason: list[str]
    gains: Tensor | None
    warm_start: Tensor | None = None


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
        # Batched matrix-vector products: about twice as fast as the equivalent einsum here.
        c = (f * (Q @ f.unsqueeze(-1)).squeeze(-1)).sum(dim=(1, 2)) + (u * (u @ self.R)).sum(dim=(1, 2))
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
            raise TypeError(
                f"residual.jacobian must return f and J of dtype {q.dtype} (that of q0), got {f.dtype} and {J.dtype}"
            )
        f, J = self._masked(f), self._masked(J)
        QJ = self.Q @ J
        H = J.transpose(-1, -2) @ QJ
        H = 0.5 * (H + H.transpose(-1, -2))
        g = (QJ.transpose(-1, -2) @ f.unsqueeze(-1)).squeeze(-1)
        if self.limits is not None:
            value, slope = self._limit_residual(q)
            # The limit residuals' Hessian is diagonal: added in place, not as a (B, T, D, D) matrix.
            H.diagonal(dim1=-2, dim2=-1).add_(slope.square(), alpha=self.limit_weight)
            g = g + self.limit_weight * slope * value
        return H, g

    def model_terms(self, H: Tensor, g: Tensor, u: Tensor, du: Tensor) -> tuple[Tensor, Tensor]:
        """``(linear, quadratic)`` terms ``(B,)`` of the Gauss-Newton model along ``du``: the
        model's cost change for the step ``a du`` is ``2 a linear + a^2 quadratic``."""
        dq = self.dt * du.cumsum(dim=1)
        Rdu = du @ self.R.transpose(-1, -2)
        linear = (g * dq).sum(dim=(1, 2)) + (u * Rdu).sum(dim=(1, 2))
        quadratic = torch.einsum("btd,btde,bte->b", dq, H, dq) + (du * Rdu).sum(dim=(1, 2))
        return linear, quadratic


def _validate(
    residual,
    q0,
    horizon,
    dt,
    control_weight,
    precision,
    active,
    track_from,
    joint_limits,
    limit_weight,
    u_init,
    max_iter,
    solver,
):
    """Check the user inputs of :func:`ilqr`; return the problem (tensors in q0's dtype and
    device), the initial commands, their states and costs (from the residual evaluated for the
    check), and ``max_iter``."""
    if not callable(residual):
        raise TypeError(f"residual must be callable, got {type(residual).__name__}")
    q0 = checks.as_float_tensor("q0", q0).detach()
    if q0.dim() != 2:
        raise ValueError(f"q0 must have shape (B, D), got {tuple(q0.shape)}")
    checks.check_finite("q0", q0)
    B, D = q0.shape
    like = dict(dtype=q0.dtype, device=q0.device)
    T = checks.check_int("horizon", horizon, 1)
    dt = checks.check_positive("dt", dt)
    checks.check_choice("solver", solver, tuple(_STEPS))
    max_iter = checks.check_int("max_iter", max_iter, 0)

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
        raise ValueError(f"precision must have shape (T, r, r) or (B, T, r, r) with B={B}, T={T}, r >= 1, got {given}")
    checks.check_finite("precision", Q)
    Q = 0.5 * (Q + Q.transpose(-1, -2))

    mask = torch.ones(T, dtype=torch.bool, device=q0.device)
    if active is not None:
        active = torch.as_tensor(active, device=q0.device)
        if active.shape != (T,) or active.dtype != torch.bool:
            raise ValueError(f"active must be a bool tensor of shape ({T},), got {active.dtype} {tuple(active.shape)}")
        mask = mask & active
    mask[: checks.check_int("track_from", track_from, 0, T, "the horizon T")] = False

    limits = None
    if joint_limits is not None:
        if len(joint_limits) != 2:
            raise ValueError("joint_limits must be a pair (lower, upper)")
        lower, upper = (
            checks.as_float_tensor(f"joint_limits {n}", x).detach().to(**like)
            for n, x in zip(("lower", "upper"), joint_limits)
        )
        for name, x in (("joint_limits lower", lower), ("joint_limits upper", upper)):
            if x.shape != (D,):
                raise ValueError(f"{name} must have shape ({D},), got {tuple(x.shape)}")
            if bool(torch.isnan(x).any()):
                raise ValueError(f"{name} must not contain NaN")
        if bool((lower > upper).any()):
            raise ValueError("joint_limits lower must be <= upper in every joint")
        limits = (lower, upper)
    limit_weight = checks.check_nonnegative("limit_weight", limit_weight)

    if u_init is None:
        u = torch.zeros(B, T, D, **like)
    else:
        u = checks.as_float_tensor("u_init", u_init).detach().to(**like)
        if u.shape != (B, T, D):
            raise ValueError(f"u_init must have shape (B, T, D) = {(B, T, D)}, got {tuple(u.shape)}")
        checks.check_finite("u_init", u)
        u = u.clone()
    q = rollout(q0, u, dt)
    with torch.no_grad():
        f = residual(q)
    if not isinstance(f, Tensor) or f.shape != (B, T, Q.shape[-1]):
        given = tuple(f.shape) if isinstance(f, Tensor) else type(f).__name__
        raise ValueError(
            f"residual must map q (B, T, D) = {(B, T, D)} to (B, T, r) = {(B, T, Q.shape[-1])} "
            f"(r from precision), got {given}"
        )
    if f.dtype != q0.dtype:
        raise TypeError(f"residual must return dtype {q0.dtype} (that of q0), got {f.dtype}")
    problem = _Problem(residual, q0, dt, R, Q, mask, limits, limit_weight)
    return problem, u, q, problem.cost(q, u, f), max_iter


def _warm_starts(
    residual, q0: Tensor, horizon: int, dt: float, joint_limits, u_init, n_warm_starts: int, warm_start_spread: float
) -> Tensor | None:
    """The initial commands ``(B, S, T, D)`` of a solve from several warm starts per problem, or
    None for one.

    The given warm starts come first (``u_init`` of shape ``(B, T, D)`` or ``(B, S, T, D)``, or the
    zero commands when it is None); ``n_warm_starts`` generated ones follow: the zero commands
    (when ``u_init`` was given), then straight joint-space lines from ``q0`` to
    ``q0 + theta``, ``theta ~ U(-warm_start_spread, warm_start_spread)^D`` (seeded, clamped into the
    joint limits), at constant velocity over the horizon.
    """
    given = None if u_init is None else checks.as_float_tensor("u_init", u_init).detach().to(q0)
    if n_warm_starts == 0 and (given is None or given.dim() != 4):
        return None
    B, D = q0.shape
    if given is None:
        given = torch.zeros(B, 1, horizon, D, dtype=q0.dtype, device=q0.device)
        extra = []
    else:
        if given.dim() == 3:
            given = given.unsqueeze(1)
        if given.dim() != 4 or given.shape[0] != B or given.shape[2:] != (horizon, D):
            raise ValueError(
                f"u_init must have shape (B, T, D) = {(B, horizon, D)} or (B, S, T, D) = "
                f"{(B, 'S', horizon, D)}, got {tuple(given.shape)}"
            )
        extra = [torch.zeros(B, 1, horizon, D, dtype=q0.dtype, device=q0.device)] if n_warm_starts > 0 else []
    n_lines = n_warm_starts - len(extra)
    if n_lines > 0:
        generator = torch.Generator().manual_seed(0)
        theta = warm_start_spread * (2 * torch.rand(B, n_lines, D, generator=generator, dtype=torch.float64) - 1)
        end = q0[:, None] + theta.to(q0)
        if joint_limits is not None:
            lower, upper = (torch.as_tensor(x).to(q0) for x in joint_limits)
            end = torch.minimum(torch.maximum(end, lower), upper)
        velocity = (end - q0[:, None]) / (horizon * dt)
        extra.append(velocity[:, :, None].expand(B, n_lines, horizon, D))
    starts = torch.cat([given] + extra, 1)
    if starts.shape[1] > 1 and not hasattr(residual, "take"):
        raise ValueError("several starts per problem need a residual with take(index) (to repeat its problems)")
    return starts


def ilqr(
    residual: Residual,
    q0: Tensor,
    horizon: int,
    dt: float,
    control_weight: float | Tensor,
    precision: Tensor,
    *,
    active: Tensor | None = None,
    track_from: int = 0,
    joint_limits: Sequence[Tensor] | None = None,
    limit_weight: float = 1e3,
    u_init: Tensor | None = None,
    n_warm_starts: int = 0,
    warm_start_spread: float = 1.0,
    max_iter: int = 100,
    tol: float | None = None,
    step_tol: float | None = None,
    solver: str = "riccati",
    damping: float | None = 1e-3,
    ls_factor: float = 0.5,
    ls_max_steps: int = 30,
    ls_candidates: int = 4,
    armijo: float = 1e-4,
    compute_gains: bool = True,
    early_stop: bool = True,
    timings: dict[str, float] | None = None,
    threads: int | None = 1,
) -> ILQRResult:
    """Minimise the cost of B joint-velocity problems by Gauss-Newton iLQR (eq. 8).

    Args:
        residual: maps states ``q (B, T, D)`` (``q_1 .. q_T``) to residuals
            ``f (B, T, r)``; ``f[:, t]`` must depend on ``q[:, t]`` only. An optional
            method ``jacobian(q) -> (f, J (B, T, r, D))`` replaces autograd; an optional
            ``take(index) -> residual`` of the problems ``index`` (repeats allowed) lets the
            line search evaluate only the problems still searching, several step sizes at
            once, and is needed for several starts per problem.
        q0: initial states ``(B, D)``; its dtype and device are used throughout.
        horizon: number of commands T.
        dt: integrator time step (> 0).
        control_weight: R, a scalar, ``(D,)`` (diagonal) or ``(D, D)``, positive definite.
        precision: Q_t, ``(T, r, r)`` or ``(B, T, r, r)``, symmetric PSD (symmetrised).
        active: ``(T,)`` bool mask of the time steps whose residuals count.
        track_from: residuals at time indices ``< track_from`` do not count (the paper: 20th step).
        joint_limits: ``(lower (D,), upper (D,))``; violations are residuals of weight
            ``limit_weight`` at every step.
        u_init: initial commands (warm starts) ``(B, T, D)``, or ``(B, S, T, D)`` for S per
            problem; zeros by default.
        n_warm_starts: generated warm starts added to the given ones (default 0): the zero
            commands (if ``u_init`` was given), then straight joint-space lines of random
            direction. All are solved together in one batch; each problem keeps the one of
            least final cost (``ILQRResult.warm_start`` says which).
        warm_start_spread: half-width in radians of the generated lines' joint displacement.
        max_iter: maximum number of rounds; a damped retry after a failed line search is a
            round (it reuses the round's linearisation, with a larger damping), so a problem
            has at most ``max_iter`` accepted steps and usually fewer.
        tol: stop when the predicted or achieved relative cost decrease is below it
            (default 1e-9 in float64, ``100 eps`` otherwise).
        step_tol: stop when ``||du|| <= step_tol (1 + ||u||)`` (default: ``tol``).
        solver: the step's linear solve, all giving the same step: ``"riccati"`` (default: the
            LQR recursion, T sequential steps; it also gives the feedback gains, whatever the
            solver), ``"cyclic"`` (block cyclic reduction of the block-tridiagonal state
            system, ``log2 T`` batched levels: 1.6x faster solves at B = 1, the same time at
            B = 50 to 1200 within the measurements' noise, docs/solver.md) or ``"dense"``
            (the ``(DT x DT)`` system of eq. 8).
        damping: ``lambda_0 > 0`` (default 1e-3) for Levenberg-Marquardt steps, whose
            command weight in the step is ``(1 + lambda) R``, ``lambda`` per problem starting
            at ``lambda_0`` and adapted by the ratio of actual to predicted decrease (Nielsen's
            rule; raised when the full step was not accepted, and after a failed line search,
            which is then retried from the same commands until ``lambda`` reaches 1e12);
            the stopping tests then scale the step and its predicted decrease by ``1 + lambda``. None for plain Gauss-Newton
            steps. The default is never worse and sometimes better than Gauss-Newton in the
            measurements of docs/solver.md, at the same cost per iteration.
        ls_factor, ls_max_steps, armijo: backtracking line search: step sizes
            ``ls_factor^j``, accepted when ``c(u + a du) <= c(u) - armijo a pred``.
        ls_candidates: step sizes evaluated at once per round of the line search (one
            batch of ``ls_candidates x searching`` problems; needs ``residual.take``,
            else 1). The accepted step is the one a one-by-one search accepts.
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
        threads: torch intra-op threads during the call (the caller's setting is restored
            after it); None keeps the caller's. The default 1 is the fastest measured setting
            for every batch size on a shared 2-core machine: the solver's many small batched
            LAPACK calls stall by orders of magnitude at 2 threads when another process
            holds a core (docs/solver.md).

    Returns:
        :class:`ILQRResult`.

    Raises:
        ValueError / TypeError: on invalid inputs, naming the argument.
    """
    begin = time.perf_counter()
    charged = 0.0 if timings is None else sum(timings.get(key, 0.0) for key in _Clock.KEYS)
    with _thread_setting(None if threads is None else checks.check_int("threads", threads, 1)):
        result = _ilqr(
            residual,
            q0,
            horizon,
            dt,
            control_weight,
            precision,
            active,
            track_from,
            joint_limits,
            limit_weight,
            u_init,
            n_warm_starts,
            warm_start_spread,
            max_iter,
            tol,
            step_tol,
            solver,
            damping,
            ls_factor,
            ls_max_steps,
            ls_candidates,
            armijo,
            compute_gains,
            early_stop,
            timings,
        )
    if timings is not None:  # what the phases' clock did not see (checks, starts, the best start's pick)
        charged = sum(timings[key] for key in _Clock.KEYS) - charged
        timings["other"] += time.perf_counter() - begin - charged
    return result


@contextlib.contextmanager
def _thread_setting(threads: int | None) -> Iterator[None]:
    """torch's intra-op threads set to ``threads`` inside the block (None: unchanged), restored after."""
    if threads is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _ilqr(
    residual,
    q0,
    horizon,
    dt,
    control_weight,
    precision,
    active,
    track_from,
    joint_limits,
    limit_weight,
    u_init,
    n_warm_starts,
    warm_start_spread,
    max_iter,
    tol,
    step_tol,
    solver,
    damping,
    ls_factor,
    ls_max_steps,
    ls_candidates,
    armijo,
    compute_gains,
    early_stop,
    timings,
) -> ILQRResult:
    """:func:`ilqr` at the thread setting in force."""
    n_warm_starts = checks.check_int("n_warm_starts", n_warm_starts, 0)
    warm_start_spread = checks.check_positive("warm_start_spread", warm_start_spread)
    options = dict(
        active=active,
        track_from=track_from,
        joint_limits=joint_limits,
        limit_weight=limit_weight,
        max_iter=max_iter,
        tol=tol,
        step_tol=step_tol,
        solver=solver,
        damping=damping,
        ls_factor=ls_factor,
        ls_max_steps=ls_max_steps,
        ls_candidates=ls_candidates,
        armijo=armijo,
        compute_gains=compute_gains,
        early_stop=early_stop,
        timings=timings,
    )
    q0 = checks.as_float_tensor("q0", q0).detach()
    if q0.dim() != 2:
        raise ValueError(f"q0 must have shape (B, D), got {tuple(q0.shape)}")
    checks.check_linalg_dtype("q0", q0)  # the solver's dtype: its steps are Cholesky solves
    _check_problem_counts(residual, q0.shape[0])  # before the starts' take() repeats the problems
    T = checks.check_int("horizon", horizon, 1)
    dt = checks.check_positive("dt", dt)
    starts = _warm_starts(residual, q0, T, dt, joint_limits, u_init, n_warm_starts, warm_start_spread)
    if starts is None or starts.shape[1] == 1:
        u_init = u_init if starts is None else starts[:, 0]
        return _solve(residual, q0, T, dt, control_weight, precision, u_init=u_init, **options)
    B, S = starts.shape[:2]
    index = torch.arange(B, device=q0.device).repeat_interleave(S)  # start s of problem b at row b S + s
    precision = torch.as_tensor(precision)
    if precision.dim() == 4:
        if precision.shape[0] != B:
            raise ValueError(
                f"precision must have shape (T, r, r) or (B, T, r, r) with B={B}, got {tuple(precision.shape)}"
            )
        precision = precision[index.to(precision.device)]
    many = _solve(
        residual.take(index),
        q0[index],
        T,
        dt,
        control_weight,
        precision,
        u_init=starts.reshape(B * S, T, -1),
        **options,
    )
    cost = torch.where(torch.isfinite(many.cost), many.cost, torch.full_like(many.cost, math.inf)).reshape(B, S)
    best = torch.argmin(cost, 1)  # a problem whose starts all fail keeps its first
    rows = torch.arange(B, device=q0.device) * S + best
    rows_list = rows.tolist()
    return ILQRResult(
        u=many.u[rows],
        q=many.q[rows],
        cost=many.cost[rows],
        cost_history=many.cost_history[:, rows],
        iterations=many.iterations[rows],
        converged=many.converged[rows],
        reason=[many.reason[r] for r in rows_list],
        gains=None if many.gains is None else many.gains[rows],
        warm_start=best,
    )


def _check_problem_counts(residual, B: int) -> None:
    """Refuse a residual whose per-problem inputs (``residual.problem_counts()``) are not for
    the ``B`` problems of ``q0``, naming them."""
    counts = residual.problem_counts() if hasattr(residual, "problem_counts") else {}
    wrong = [f"{name} (given for {n})" for name, n in counts.items() if n != B]
    if wrong:
        raise ValueError(
            f"the residual's per-problem inputs {', '.join(wrong)} must have B = {B} problems, those of q0"
        )


def _solve(
    residual,
    q0,
    horizon,
    dt,
    control_weight,
    precision,
    *,
    active,
    track_from,
    joint_limits,
    limit_weight,
    u_init,
    max_iter,
    tol,
    step_tol,
    solver,
    damping,
    ls_factor,
    ls_max_steps,
    ls_candidates,
    armijo,
    compute_gains,
    early_stop,
    timings,
) -> ILQRResult:
    """:func:`ilqr` for one warm start per problem."""
    clock = _Clock(timings)
    problem, u, q, cost, max_iter = _validate(
        residual,
        q0,
        horizon,
        dt,
        control_weight,
        precision,
        active,
        track_from,
        joint_limits,
        limit_weight,
        u_init,
        max_iter,
        solver,
    )
    q0, dt = problem.q0, problem.dt
    clock.cuda = q0.device if q0.is_cuda else None
    B = q0.shape[0]
    eps = torch.finfo(q0.dtype).eps
    tol = max(1e-9, 100 * eps) if tol is None else checks.check_positive("tol", tol)
    step_tol = tol if step_tol is None else checks.check_positive("step_tol", step_tol)
    ls_factor = checks.check_number("ls_factor", ls_factor, 0, 1, low_open=True, high_open=True)
    armijo = checks.check_number("armijo", armijo, 0, 1, high_open=True)
    ls_max_steps = checks.check_int("ls_max_steps", ls_max_steps, 1)
    ls_candidates = checks.check_int("ls_candidates", ls_candidates, 1)
    if not hasattr(residual, "take"):
        ls_candidates = 1  # each round then evaluates the whole batch: one step size at a time
    if damping is not None:
        damping = checks.check_positive("damping", damping)
    zero = torch.zeros((), dtype=q0.dtype, device=q0.device)

    def evaluate(trial_u: Tensor, index: Tensor | None) -> tuple[Tensor, Tensor]:
        if index is None or hasattr(residual, "take"):
            return problem.evaluate(trial_u, index)
        # No take: evaluate the whole batch, the other problems at their current commands.
        trial_q, trial_cost = problem.evaluate(u.index_copy(0, index, trial_u))
        return trial_q[index], trial_cost[index]

    running = torch.isfinite(cost)
    reason = ["max_iter" if bool(ok) else "non-finite cost" for ok in running]
    converged = torch.zeros(B, dtype=torch.bool, device=q0.device)
    iterations = torch.zeros(B, dtype=torch.int64, device=q0.device)
    history = [cost.clone()]
    # Levenberg-Marquardt state per problem (zeros: plain Gauss-Newton).
    lam = torch.full((B,), 0.0 if damping is None else damping, dtype=q0.dtype, device=q0.device)
    nu = torch.full_like(lam, 2.0)

    def freeze(mask: Tensor, why: str) -> None:
        nonlocal running
        for b in torch.nonzero(mask).flatten().tolist():
            reason[b] = why
        running = running & ~mask

    # A precision with a negative eigenvalue makes the cost unbounded below: fail that problem.
    freeze(running & ~_positive_semidefinite(problem.Q), "indefinite precision")

    # The model H, g of each problem at its current states; "moved": the problems whose states
    # changed since it was computed. A Levenberg-Marquardt retry stays at the same states, so it
    # reuses its model (only the damping changes) and costs no linearisation.
    H = g = None
    moved = torch.ones(B, dtype=torch.bool, device=q0.device)
    for _ in range(max_iter):
        if not bool(running.any()):
            break
        clock.lap("other")
        if bool((running & moved).any()):
            fresh_H, fresh_g = problem.linearise(q)
            if H is not None and not bool((moved | ~running).all()):  # some retry: keep its model
                fresh_H = torch.where(_per_problem(H, moved), fresh_H, H)
                fresh_g = torch.where(_per_problem(g, moved), fresh_g, g)
            H, g = fresh_H, fresh_g
        clock.lap("jacobian")
        freeze(running & ~_finite_model(H, g), "non-finite jacobian")
        if not bool(running.all()):
            H, g = _neutral_elsewhere(H, g, running)
        u_lin = torch.where(_per_problem(u, running), u, zero)
        clock.lap("other")
        step_damping = None if damping is None else lam
        du, ok = _STEPS[solver](H, g, problem.R, u_lin, dt, step_damping)
        clock.lap("solve")
        freeze(running & ~ok, "singular step")
        du = torch.where(_per_problem(du, running), du, zero)

        # Stopping test before the line search: nothing left to gain.
        linear, quadratic = problem.model_terms(H, g, u_lin, du)
        pred = -(2.0 * linear + quadratic)
        # No decrease left at working precision; judged, like the tests below, with the damping
        # undone, since a large damping shrinks the step and its prediction alike.
        at_precision = (1 + lam) * pred <= 100 * eps * cost.abs()
        if early_stop:
            u_norm = u.flatten(1).norm(dim=1)
            small = ((1 + lam) * pred <= tol * cost.abs()) | (
                (1 + lam) * du.flatten(1).norm(dim=1) <= step_tol * (1 + u_norm)
            )
            done = running & small
            converged |= done
            freeze(done, "converged")
        clock.lap("other")

        pending = running.clone() if early_stop else running & ~at_precision
        new_u, new_q, new_cost, alpha, pending = backtracking(
            evaluate,
            u,
            q,
            du,
            cost,
            pred,
            pending,
            factor=ls_factor,
            max_steps=ls_max_steps,
            armijo=armijo,
            candidates=ls_candidates,
        )
        clock.lap("line_search")
        stalled = pending & at_precision
        converged |= stalled
        freeze(stalled, "converged")
        failed = pending & ~stalled
        if damping is not None:
            # Levenberg-Marquardt: retry from the same commands with a larger damping (a shorter,
            # more gradient-like step); give up only when the damping is at its ceiling.
            lam, nu = _raise_damping(lam, nu, failed)
            failed = failed & (lam >= _DAMPING_MAX)
        freeze(failed, "line search failed")

        # A step accepted without changing the cost, while the model still predicts a decrease,
        # is a damped step below the cost's rounding: no progress, not convergence.
        freeze(running & ~pending & ~at_precision & (new_cost >= cost), "line search failed")
        accepted = running & ~pending
        if not early_stop:
            accepted = accepted & ~at_precision  # kept its commands: not a step
        iterations += accepted.to(torch.int64)
        scale = 1 + lam  # the stopping test below judges the step just taken, with its own damping
        if damping is not None:
            lam, nu = _adapt_damping(
                lam, nu, accepted, alpha, cost - new_cost, -(2.0 * alpha * linear + alpha.square() * quadratic)
            )
        if early_stop:
            step_norm = (new_u - u).flatten(1).norm(dim=1)
            done = accepted & (
                (scale * (cost - new_cost) <= tol * cost.abs())
                | (scale * step_norm <= step_tol * (1 + new_u.flatten(1).norm(dim=1)))
            )
            converged |= done
            freeze(done, "converged")
        moved = (new_u != u).flatten(1).any(1)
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
    return ILQRResult(
        u=u,
        q=q,
        cost=cost,
        cost_history=torch.stack(history),
        iterations=iterations,
        converged=converged,
        reason=reason,
        gains=gains,
    )


_DAMPING_MIN, _DAMPING_MAX = 1e-12, 1e12


def _riccati_du(H: Tensor, g: Tensor, R: Tensor, u: Tensor, dt: float, damping: Tensor | None) -> tuple[Tensor, Tensor]:
    """:func:`riccati_step` without its gains: ``(du, ok)``."""
    du, _, ok = riccati_step(H, g, R, u, dt, damping)
    return du, ok


#: ``solver`` name -> ``(H, g, R, u, dt, damping) -> (du, ok)``.
_STEPS = {"riccati": _riccati_du, "cyclic": cyclic_step, "dense": dense_step}


def _raise_damping(lam: Tensor, nu: Tensor, failed: Tensor) -> tuple[Tensor, Tensor]:
    """After a failed line search: ``lam <- nu lam``, ``nu <- 2 nu`` where ``failed (B,)``."""
    lam = torch.where(failed, (lam * nu).clamp_max(_DAMPING_MAX), lam)
    return lam, torch.where(failed, 2 * nu, nu)


def _adapt_damping(
    lam: Tensor, nu: Tensor, accepted: Tensor, alpha: Tensor, actual: Tensor, predicted: Tensor
) -> tuple[Tensor, Tensor]:
    """Nielsen's update of the Levenberg-Marquardt factors ``lam (B,)`` of the accepted problems.

    A full step (``alpha = 1``) with gain ratio ``rho = actual / predicted`` scales ``lam`` by
    ``max(1/3, 1 - (2 rho - 1)^3)``; a step the line search had to shorten scales it by
    ``nu``, which doubles at each such step in a row.
    """
    rho = actual / predicted.clamp_min(torch.finfo(lam.dtype).tiny)
    full = accepted & (alpha == 1)
    short = accepted & (alpha < 1)
    shrink = torch.clamp_min(1 - (2 * rho - 1) ** 3, 1 / 3)
    lam = torch.where(full, lam * shrink, torch.where(short, lam * nu, lam)).clamp(_DAMPING_MIN, _DAMPING_MAX)
    nu = torch.where(full, torch.full_like(nu, 2.0), torch.where(short, 2 * nu, nu))
    return lam, nu
