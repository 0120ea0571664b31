"""Receding-horizon replanning (MPC) of a skill's plans from measured joint states and observed
object poses.

Every ``period`` plan steps, :class:`RecedingHorizon` re-solves the rest of the horizon, steps
``k .. T - 1``, of every problem at once: from the measured joint states ``q_k``, for the object
poses of the latest :class:`~torchgeom.control.observation.PoseEstimate` (the skill's
references live in the object frame, so a moved object moves them), under each problem's mode
of its first plan, warm-started from the previous solution's commands ``u_k .. u_{T-1}``. The
skill's time base is kept: the horizon shrinks to the close step and the end, it does not recede
past them.

By Bellman's principle the tail of a converged plan is a stationary point of the tail problem
from its own state, so with no perturbation and exact observations the re-solves keep the plan.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.control.ilqr import NO_PLAN, ilqr, residual_jacobian
from torchgeom.control.observation import PoseEstimate
from torchgeom.control.residuals import Robot
from torchgeom.imitation.multimode import MultiModeSkill
from torchgeom.imitation.options import SolverOptions
from torchgeom.imitation.planning import Plan, mode_residual, skill_frame_pose
from torchgeom.rotations import yaw_rotation

__all__ = ["RecedingHorizon", "TailResidual"]


class TailResidual:
    """The residuals of steps ``start + 1 .. T`` of a residual over ``q_1 .. q_T``: called on the
    states ``(B, T - start, D)`` of a solve from ``q_start``.

    The steps before are filled with the first given state (the residual at a step depends on
    that step's state only, so what fills them changes nothing kept) and cut off again.
    """

    def __init__(self, residual: Any, start: int) -> None:
        self.residual = residual
        self.start = checks.check_int("start", start, 0)

    def _full(self, q: Tensor) -> Tensor:
        return torch.cat((q[:, :1].expand(-1, self.start, -1), q), 1)

    def __call__(self, q: Tensor) -> Tensor:
        return self.residual(self._full(q))[:, self.start :]

    def jacobian(self, q: Tensor) -> tuple[Tensor, Tensor]:
        f, J = residual_jacobian(self.residual, self._full(q))
        return f[:, self.start :], J[:, self.start :]

    def take(self, index: Tensor) -> TailResidual:
        return TailResidual(self.residual.take(index), self.start)

    def problem_counts(self) -> dict[str, int]:
        return self.residual.problem_counts() if hasattr(self.residual, "problem_counts") else {}


class RecedingHorizon:
    """Receding-horizon control of ``B`` plans of ``T`` steps of ``D`` joints.

    Args:
        skill: the skill planned (on the plans' dtype and device).
        robot: the kinematics the skill moves, with ``joint_limits``.
        plans: the plans to start from (:func:`~torchgeom.imitation.plan`): their commands are the
            first warm start, their modes are kept.
        period: plan steps between re-solves (``period * dt`` seconds; 2 steps of 0.05 s: 10 Hz).
            Steps ``0, period, 2 period, ...`` re-solve.
        options: the :class:`SolverOptions` the plans were made with (strategy, control weight,
            tracked-from step, iterations, gains); ``warm_starts`` is not used (the previous
            solution is the warm start).
        max_age: the oldest pose estimate a re-solve accepts (s); default one period.

    Attributes:
        states, commands: ``(B, T, D)`` the current plan (entries before the last re-solve's step
            are what was planned for them then); gains ``(B, T, D, D)`` or None.
        status: per problem, the last re-solve's reason (a problem whose re-solve gives no plan,
            :data:`~torchgeom.control.ilqr.NO_PLAN`, keeps its previous plan).
        solves: the steps at which the horizon was re-solved.
    """

    def __init__(
        self,
        skill: MultiModeSkill,
        robot: Robot,
        plans: Plan,
        *,
        period: int = 2,
        options: SolverOptions = SolverOptions(),
        max_age: float | None = None,
    ) -> None:
        if not isinstance(skill, MultiModeSkill):
            raise TypeError(f"skill must be a MultiModeSkill, got {type(skill).__name__}")
        if not isinstance(plans, Plan):
            raise TypeError(f"plans must be a Plan, got {type(plans).__name__}")
        if not isinstance(options, SolverOptions):
            raise TypeError(f"options must be a SolverOptions, got {type(options).__name__}")
        if plans.states.shape[1] != skill.n_steps:
            raise ValueError(f"plans must have the skill's {skill.n_steps} steps, got {plans.states.shape[1]}")
        self.skill, self.robot, self.options = skill, robot, options
        self.period = checks.check_int("period", period, 1)
        self.dt = float(plans.dt)
        self.max_age = self.period * self.dt if max_age is None else checks.check_nonnegative("max_age", max_age)
        self.start = plans.start
        self.mode = plans.mode
        self.states, self.commands = plans.states.clone(), plans.commands.clone()
        self.gains = None if plans.gains is None else plans.gains.clone()
        self.status = list(plans.status)
        self.solves: list[int] = []

    def __len__(self) -> int:
        return int(self.start.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.states.shape[1])

    def command(self, step: int, q: Tensor, estimate: PoseEstimate) -> Tensor:
        """``u_step (B, D)`` for the measured states ``q (B, D)`` at time ``step * dt``: the
        horizon re-solved first where ``step`` is a multiple of ``period``."""
        step = checks.check_int("step", step, 0, self.horizon - 1, "T - 1")
        if step % self.period == 0:
            self.replan(step, q, estimate)
        return self.commands[:, step]

    def target(self, step: int, q: Tensor, estimate: PoseEstimate) -> Tensor:
        """The next state ``q + dt u_step (B, D)``: the joint target of a position-controlled arm
        for the end of step ``step``."""
        q = self._states(q)
        return q + self.dt * self.command(step, q, estimate)

    def replan(self, step: int, q: Tensor, estimate: PoseEstimate) -> None:
        """Re-solve steps ``step .. T - 1`` of every problem from ``q (B, D)`` for the poses of
        ``estimate`` (checked fresh and finite at ``step * dt``)."""
        step = checks.check_int("step", step, 0, self.horizon - 1, "T - 1")
        q = self._states(q)
        if not isinstance(estimate, PoseEstimate):
            raise TypeError(f"estimate must be a PoseEstimate, got {type(estimate).__name__}")
        estimate.check(step * self.dt, self.max_age)
        B = len(self)
        position = estimate.position.to(q)
        yaw = estimate.yaw.to(q)
        if position.shape != (B, 3) or yaw.shape != (B,):
            raise ValueError(
                f"estimate must hold B = {B} poses, position (B, 3) and yaw (B,), got "
                f"{tuple(position.shape)} and {tuple(yaw.shape)}"
            )
        rotation = yaw_rotation(yaw)
        position, rotation = skill_frame_pose(self.skill, position, rotation)
        options = self.options
        for m in self.mode.unique().tolist():
            rows = torch.nonzero(self.mode == m).flatten().to(q.device)
            residual, precision = mode_residual(
                self.skill.modes[m], self.robot, position[rows], rotation[rows], options
            )
            result = ilqr(
                TailResidual(residual, step),
                q[rows],
                self.horizon - step,
                self.dt,
                options.control_weight,
                precision[step:],
                track_from=max(0, options.track_from - step),
                joint_limits=self.robot.joint_limits,
                u_init=self.commands[rows, step:],
                max_iter=options.max_iter,
                compute_gains=self.gains is not None,
            )
            ok = torch.tensor([r not in NO_PLAN for r in result.reason], device=q.device)
            kept = rows[ok]
            self.states[kept, step:] = result.q[ok]
            self.commands[kept, step:] = result.u[ok]
            if self.gains is not None:
                self.gains[kept, step:] = result.gains[ok]
            for r, reason in zip(rows.tolist(), result.reason):
                self.status[r] = reason
        self.solves.append(step)

    def _states(self, q: Any) -> Tensor:
        q = torch.as_tensor(q, dtype=self.start.dtype, device=self.start.device)
        if q.shape != self.start.shape:
            raise ValueError(f"q must have shape (B, D) = {tuple(self.start.shape)}, got {tuple(q.shape)}")
        checks.check_finite("q", q)
        return q
