"""One executed trial's closed loop: the ``controller`` that :func:`torchgeom.sim.run_trial` asks
for each plan step's joint target, from a :class:`~torchgeom.control.feedback.FeedbackPolicy` or a
:class:`~torchgeom.control.mpc.RecedingHorizon` of one problem.

At plan step ``t`` (time ``t dt`` since the plan started) the simulator hands over the measured
arm joint positions and the object's true pose; the controller observes the pose through its
:class:`~torchgeom.control.observation.PoseSource` (the receding horizon plans from that
estimate, never from the truth) and returns the state its policy reaches at the end of the step,
``q + dt u_t``, as the position controller's target.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from torchgeom.control.feedback import FeedbackPolicy
from torchgeom.control.mpc import RecedingHorizon
from torchgeom.control.observation import PoseSource
from torchgeom.rotations import quaternion_to_matrix

__all__ = ["TrialController", "CONTROLLERS", "trial_controller", "upright_yaw", "MAX_TILT"]

#: The controllers :func:`trial_controller` makes: the plan open loop, feedback about it, MPC.
CONTROLLERS = ("open", "feedback", "mpc")

#: An object whose vertical axis tilts more than this (rad) no longer stands: it has no yaw. A
#: settled object tilts by some 1e-4 rad on the simulated table.
MAX_TILT = 0.1


def upright_yaw(quaternion: Sequence[float]) -> float:
    """The yaw (rad) of an object's pose ``(w, x, y, z)``: the heading of its x axis on the table;
    NaN where its z axis tilts more than :data:`MAX_TILT` (the re-solve then refuses the estimate)."""
    R = quaternion_to_matrix(torch.as_tensor(np.asarray(quaternion, dtype=np.float64)))
    if math.acos(min(1.0, float(R[2, 2]))) > MAX_TILT:
        return math.nan
    return math.atan2(float(R[1, 0]), float(R[0, 0]))


class TrialController:
    """The joint targets of one trial.

    Args:
        policy: a feedback policy or a receding horizon of one problem (``len(policy) == 1``).
        source: the pose source a receding horizon plans from (required for one, unused by a
            feedback policy).
        yaw: for an object whose heading means nothing (a sphere: it turns as it rolls), the yaw
            (rad) its frame is taken to have, e.g. the plan's; only its position is observed then.
            None (default): the yaw is observed too.
    """

    def __init__(
        self, policy: FeedbackPolicy | RecedingHorizon, source: PoseSource | None = None, yaw: float | None = None
    ) -> None:
        if not isinstance(policy, (FeedbackPolicy, RecedingHorizon)):
            raise TypeError(f"policy must be a FeedbackPolicy or a RecedingHorizon, got {type(policy).__name__}")
        if len(policy) != 1:
            raise ValueError(f"policy must control one problem (one trial), got {len(policy)}")
        if isinstance(policy, RecedingHorizon) and not isinstance(source, PoseSource):
            raise ValueError("a RecedingHorizon needs source, a PoseSource of the object's pose")
        if yaw is not None and not math.isfinite(yaw):
            raise ValueError(f"yaw must be None or a finite number of radians, got {yaw!r}")
        self.policy, self.source, self.yaw = policy, source, yaw
        self.like = policy.start

    def __call__(self, step: int, q: np.ndarray, object_position: Sequence[float], object_quaternion: Sequence[float]):
        """The joint target ``(D,)`` (float64 NumPy) for the end of plan step ``step``, from the
        measured joints ``q (D,)`` and the object's true pose: position ``(3,)``, quaternion
        ``(w, x, y, z)``."""
        q = torch.as_tensor(np.asarray(q, dtype=np.float64)).to(self.like)[None]
        if isinstance(self.policy, FeedbackPolicy):
            target = self.policy.target(step, q)
        else:
            position = torch.as_tensor(np.asarray(object_position, dtype=np.float64)).to(self.like)[None]
            heading = upright_yaw(object_quaternion) if self.yaw is None else self.yaw
            yaw = torch.as_tensor(heading).to(self.like)[None]
            estimate = self.source(step * self.policy.dt, position, yaw)
            target = self.policy.target(step, q, estimate)
        return target[0].detach().cpu().double().numpy()


def trial_controller(
    kind: str,
    plan,
    skill=None,
    robot=None,
    options=None,
    source: PoseSource | None = None,
    period: int = 2,
    sphere: bool = False,
) -> TrialController | None:
    """The closed loop ``kind`` (one of :data:`CONTROLLERS`) of one trial's plan (a
    :class:`~torchgeom.imitation.Plan` of one problem), for ``run_trial(controller=...)``.

    ``"open"``: None (the plan open loop); ``"feedback"``: a :class:`FeedbackPolicy` about the
    plan; ``"mpc"``: a :class:`RecedingHorizon` of ``skill`` on ``robot`` planned as ``options``
    (a :class:`~torchgeom.imitation.SolverOptions`), re-solved every ``period`` steps from the
    poses of ``source``. ``sphere``: the
    object's heading means nothing (it turns as it rolls), so the plan's yaw is kept and only
    its position is observed.
    """
    if kind not in CONTROLLERS:
        raise ValueError(f"kind must be one of {list(CONTROLLERS)}, got {kind!r}")
    if kind == "open":
        return None
    if kind == "feedback":
        return TrialController(FeedbackPolicy.from_plan(plan))
    if skill is None or robot is None or options is None:
        raise ValueError("an 'mpc' controller needs skill, robot and options")
    yaw = float(plan.object_yaw[0]) if sphere else None
    return TrialController(RecedingHorizon(skill, robot, plan, period=period, options=options), source, yaw)
