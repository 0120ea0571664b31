"""Crocoddyl's FDDP on the Panda reaching problem of ``scripts.benchmark_ilqr`` (benchmark only).

The problem differs from the project's: Crocoddyl optimises joint torques of the arm's rigid-body
dynamics (state ``(q, v)``, 14-dimensional, gravity on, forward Euler with the same ``dt`` and
horizon) instead of joint velocities of a single integrator. The cost keeps what can be kept:
the same pose references from step ``track_from`` on with the same position and rotation weights
(Crocoddyl's SE(3) log residual; its costs carry a factor 1/2), a control regularisation
``||tau - g(q_0)||^2`` with the benchmark's control weight (the gravity torque of the start
configuration: ``ResidualModelControlGrav`` raises MemoryError in crocoddyl 3.2.1 with
pinocchio 4.1.0 from PyPI), a small velocity regularisation, and no joint-limit cost. The finger joints are locked. Needs the ``bench``
extra (``pip install crocoddyl``).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def available() -> str | None:
    """None if Crocoddyl and Pinocchio import, else the reason."""
    try:
        import crocoddyl  # noqa: F401
        import pinocchio  # noqa: F401
    except ImportError as err:
        return f"crocoddyl not installed ({err}); pip install -e '.[bench]'"
    return None


class FDDPReach:
    """Per-problem FDDP solves of the Panda reaching problem.

    Args:
        urdf_path: the Panda URDF; end_link: the tracked frame.
        positions, rotations: references ``(T, 3)``, ``(T, 3, 3)`` (numpy).
        weights: position and rotation weights ``(6,)``; control_weight, dt, track_from: as the benchmark.
    """

    def __init__(
        self,
        urdf_path: str,
        end_link: str,
        positions: np.ndarray,
        rotations: np.ndarray,
        weights: np.ndarray,
        control_weight: float,
        dt: float,
        track_from: int,
    ):
        import crocoddyl
        import pinocchio as pin

        full = pin.buildModelFromUrdf(urdf_path)
        fingers = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
        self.model = pin.buildReducedModel(full, fingers, pin.neutral(full))
        state = crocoddyl.StateMultibody(self.model)
        actuation = crocoddyl.ActuationModelFull(state)
        frame = self.model.getFrameId(end_link)
        self.horizon = positions.shape[0]
        self._args = (state, actuation, frame, positions, rotations, weights, control_weight, dt, track_from)
        self._crocoddyl, self._pin = crocoddyl, pin

    def _model(self, t: int | None, gravity: np.ndarray):
        """The action model that charges the pose reference ``t`` (None: no pose cost)."""
        crocoddyl, pin = self._crocoddyl, self._pin
        state, actuation, frame, positions, rotations, weights, control_weight, dt, track_from = self._args
        nv = self.model.nv
        costs = crocoddyl.CostModelSum(state, nv)
        costs.addCost(
            "control",
            crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControl(state, gravity)),
            2 * control_weight,
        )
        velocity = crocoddyl.ActivationModelWeightedQuad(np.concatenate([np.zeros(nv), np.ones(nv)]))
        costs.addCost(
            "velocity", crocoddyl.CostModelResidual(state, velocity, crocoddyl.ResidualModelState(state, nv)), 1e-3
        )
        if t is not None and t >= track_from:
            target = pin.SE3(rotations[t], positions[t])
            activation = crocoddyl.ActivationModelWeightedQuad(2 * weights)
            residual = crocoddyl.ResidualModelFramePlacement(state, frame, target, nv)
            costs.addCost("pose", crocoddyl.CostModelResidual(state, activation, residual), 1.0)
        dynamics = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
        return crocoddyl.IntegratedActionModelEuler(dynamics, dt)

    def solve(self, problem, iterations: int) -> tuple[float, int]:
        """FDDP on ``problem`` (from :meth:`problem`), from rest with quasi-static torques:
        ``(cost, iterations)``."""
        solver = self._crocoddyl.SolverFDDP(problem)
        xs = [problem.x0] * (self.horizon + 1)
        us = problem.quasiStatic([problem.x0] * self.horizon)
        solver.solve(xs, us, iterations, False)
        return float(solver.cost), int(solver.iter)

    def problem(self, q0: np.ndarray):
        """The shooting problem from rest at ``q0``."""
        gravity = self._pin.computeGeneralizedGravity(self.model, self.model.createData(), q0)
        # Model k maps x_k to x_{k+1}; the pose of q_{k+1} (reference k) is charged at model k + 1.
        models = [self._model(k - 1 if k > 0 else None, gravity) for k in range(self.horizon)]
        x0 = np.concatenate([q0, np.zeros(self.model.nv)])
        return self._crocoddyl.ShootingProblem(x0, models, self._model(self.horizon - 1, gravity))


def main(argv: list[str] | None = None) -> dict:
    """Time FDDP on the first ``--problems`` problems of ``scripts.benchmark_ilqr``; print one JSON line."""
    import torch
    from threadpoolctl import threadpool_limits

    from scripts.benchmark_problem import Benchmark
    from torchgeom import panda_urdf_path

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for name, kind in (
        ("problems", int),
        ("iterations", int),
        ("horizon", int),
        ("seed", int),
        ("dt", float),
        ("track-from", int),
        ("control-weight", float),
        ("position-weight", float),
        ("rotation-weight", float),
        ("spread", float),
    ):
        parser.add_argument(f"--{name}", type=kind, required=True)
    args = parser.parse_args(argv)
    bench = Benchmark(args.horizon, args.problems, args, torch.device("cpu"))
    positions, rotations = (x.numpy() for x in bench.reference_pose)
    reach = FDDPReach(
        panda_urdf_path(),
        bench.robot.end_link,
        positions,
        rotations,
        bench.weights.numpy(),
        args.control_weight,
        args.dt,
        args.track_from,
    )
    walls, costs, iterations = [], [], []
    cpu = 0.0
    with threadpool_limits(1):
        for q0 in bench.q0.numpy():
            problem = reach.problem(q0)  # building the problem is not timed
            begin, begin_cpu = time.perf_counter(), time.process_time()
            cost, n = reach.solve(problem, args.iterations)
            walls.append(time.perf_counter() - begin)
            cpu += time.process_time() - begin_cpu
            costs.append(cost)
            iterations.append(n)
    row = {
        "problems_timed": args.problems,
        "per_problem_s": float(np.mean(walls)),
        "cpu_per_problem_s": cpu / args.problems,
        "final_cost_mean": float(np.mean(costs)),
        "iterations_mean": float(np.mean(iterations)),
        "note": "FDDP, torques of the rigid-body dynamics (a different problem), problem building not timed",
    }
    print(json.dumps(row))
    return row


if __name__ == "__main__":
    main()
