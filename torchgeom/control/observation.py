"""Observed object poses: a noisy source sampled at a rate, and estimates that refuse to be used
stale or non-finite.

An object standing upright on the table is observed as its frame's position and its yaw. A
:class:`PoseSource` samples the true pose every ``1 / rate`` seconds and adds Gaussian noise (the
horizontal position per axis with ``position_std``, the yaw with ``yaw_std``; the height is the
table's, known, and left exact); between samples it hands out the last one, whose age grows.
A planner calls :meth:`PoseEstimate.check` before it plans from an estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from torchgeom import checks

__all__ = ["PoseEstimate", "PoseSource"]

_SLACK = 1e-9  # s


@dataclass(frozen=True)
class PoseEstimate:
    """``B`` object poses measured at ``time`` seconds.

    Attributes:
        position: ``(B, 3)`` the object frame's origin in the robot base frame (m).
        yaw: ``(B,)`` its yaw about the vertical (rad).
        time: when it was measured (s, the clock of the execution).
    """

    position: Tensor
    yaw: Tensor
    time: float

    def check(self, now: float, max_age: float) -> PoseEstimate:
        """This estimate, or ``ValueError`` if it holds NaN/inf, is from the future or is older
        than ``max_age`` seconds at ``now``."""
        for name, x in (("position", self.position), ("yaw", self.yaw)):
            if not bool(torch.isfinite(x).all()):
                rows = torch.nonzero(~torch.isfinite(x).reshape(x.shape[0], -1).all(1)).flatten().tolist()
                raise ValueError(f"pose estimate: {name} is not finite for problem(s) {rows}; refusing to plan from it")
        age = float(now) - float(self.time)
        # Times are sums of steps of dt: 1 ns of slack keeps their rounding from deciding.
        if not math.isfinite(age) or age < -_SLACK:
            raise ValueError(f"pose estimate: measured at {self.time} s, after now ({now} s)")
        if age > max_age + _SLACK:
            raise ValueError(
                f"pose estimate: stale, measured at {self.time:.4g} s, {age:.4g} s before now ({now:.4g} s); "
                f"the most accepted is max_age = {max_age:.4g} s"
            )
        return self


class PoseSource:
    """Noisy object poses at ``rate`` Hz.

    Args:
        position_std: standard deviation (m) of the noise on each horizontal axis.
        yaw_std: standard deviation (rad) of the noise on the yaw.
        rate: samples per second (> 0).
        seed: seeds the noise (one generator per source: a trial owns its source).
    """

    def __init__(self, position_std: float, yaw_std: float, rate: float, seed: int = 0) -> None:
        self.position_std = checks.check_nonnegative("position_std", position_std)
        self.yaw_std = checks.check_nonnegative("yaw_std", yaw_std)
        self.rate = checks.check_positive("rate", rate)
        self.generator = torch.Generator().manual_seed(checks.check_int("seed", seed, 0))
        self.last: PoseEstimate | None = None

    def __call__(self, now: float, position: Tensor, yaw: Tensor) -> PoseEstimate:
        """The estimate at ``now`` of the true poses ``position (B, 3)``, ``yaw (B,)``: a new noisy
        sample when ``1 / rate`` seconds have passed since the last (the first call samples),
        otherwise the last sample."""
        now = float(now)
        if self.last is not None and now < self.last.time + 1.0 / self.rate * (1 - 1e-9):
            return self.last
        position = checks.as_float_tensor("position", position)
        yaw = torch.as_tensor(yaw, dtype=position.dtype, device=position.device)
        if position.dim() != 2 or position.shape[1] != 3 or yaw.shape != position.shape[:1]:
            raise ValueError(
                f"position must be (B, 3) and yaw (B,), got {tuple(position.shape)} and {tuple(yaw.shape)}"
            )
        B = position.shape[0]
        noise = torch.randn(B, 3, generator=self.generator, dtype=torch.float64)
        offset = torch.zeros(B, 3, dtype=torch.float64)
        offset[:, :2] = self.position_std * noise[:, :2]
        turn = self.yaw_std * noise[:, 2]
        self.last = PoseEstimate(position + offset.to(position), yaw + turn.to(yaw), now)
        return self.last
