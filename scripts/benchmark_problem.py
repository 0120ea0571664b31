"""The benchmark's tracking problem (see :mod:`scripts.benchmark_ilqr`): the Panda tracks the
forward kinematics of a minimum-jerk joint path from random starts near its start, and the
timed solves of its first B problems. Shared by the benchmark and its Crocoddyl and thread
rows."""

from __future__ import annotations

import argparse
import time

import torch

from torchgeom import Cartesian3D, Panda, PoseResidual, ilqr

F64 = torch.float64
Q_START = (0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8)
Q_GOAL = (0.8, 0.3, 0.2, -1.5, 0.1, 1.9, 0.4)


class Benchmark:
    """The tracking problem of the module docstring, and solves of its first B problems."""

    def __init__(self, horizon: int, n_problems: int, args: argparse.Namespace, device: torch.device):
        self.horizon, self.args = horizon, args
        self.robot = Panda()
        lower, upper = (x.to(device) for x in self.robot.joint_limits)
        self.limits = (lower, upper)
        like = dict(dtype=F64, device=device)
        start, goal = torch.tensor(Q_START, **like), torch.tensor(Q_GOAL, **like)
        s = torch.linspace(0, 1, horizon + 1, **like)[1:, None]  # q_1 .. q_T
        path = start + (10 * s**3 - 15 * s**4 + 6 * s**5) * (goal - start)  # minimum jerk
        self.reference_pose = self.robot.fk(path)  # (T, 3), (T, 3, 3)
        system = Cartesian3D()
        self.residual = PoseResidual(self.robot, system, system.encode(*self.reference_pose))
        self.weights = torch.tensor([args.position_weight] * 3 + [args.rotation_weight] * 3, **like)
        self.precision = torch.diag(self.weights).expand(horizon, 6, 6)
        g = torch.Generator().manual_seed(args.seed)
        noise = 2 * torch.rand(n_problems, 7, generator=g, dtype=F64) - 1
        margin = 0.05
        self.q0 = torch.minimum(torch.maximum(start + args.spread * noise.to(device), lower + margin), upper - margin)

    def solve(
        self, q0: torch.Tensor, solver: str, iterations: int, residual=None, precision=None
    ) -> tuple[float, dict[str, float], object]:
        """One ``ilqr`` call (default: the Cartesian problem): wall seconds, its time split (plus
        ``"cpu"``: the process's CPU seconds, less sensitive to other load) and its result."""
        timings: dict[str, float] = {}
        if q0.is_cuda:
            torch.cuda.synchronize(q0.device)
        cpu = time.process_time()
        begin = time.perf_counter()
        result = ilqr(
            residual or self.residual,
            q0,
            self.horizon,
            self.args.dt,
            self.args.control_weight,
            self.precision if precision is None else precision,
            track_from=self.args.track_from,
            joint_limits=self.limits,
            max_iter=iterations,
            solver=solver,
            compute_gains=False,
            early_stop=False,
            timings=timings,
            threads=None,
        )
        if q0.is_cuda:
            torch.cuda.synchronize(q0.device)
        wall = time.perf_counter() - begin
        timings.pop("gains", None)
        timings["cpu"] = time.process_time() - cpu
        return wall, timings, result

    def fastest(
        self, q0: torch.Tensor, solver: str, iterations: int, **problem
    ) -> tuple[float, dict[str, float], object]:
        """The fastest of ``--repeats`` calls of :meth:`solve` (the least disturbed by other load)."""
        return min(
            (self.solve(q0, solver, iterations, **problem) for _ in range(self.args.repeats)), key=lambda run: run[0]
        )
