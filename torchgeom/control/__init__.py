"""Optimal control: batched Gauss-Newton iLQR for joint-velocity commands (paper eq. 8).

- :mod:`~torchgeom.control.ilqr`: the solver loop, cost, damping, multi-start and result.
- :mod:`~torchgeom.control.line_search`: backtracking with several step sizes per round.
- :mod:`~torchgeom.control.dense`: the step as a dense ``(DT x DT)`` Cholesky solve.
- :mod:`~torchgeom.control.riccati`: the same step by an ``O(T D^3)`` Riccati pass.
- :mod:`~torchgeom.control.cyclic`: the same step by block cyclic reduction (``log2 T`` batched levels).
- :mod:`~torchgeom.control.residuals`: pose residuals in coordinate systems, per-step
  selection and fusion of systems.
- :mod:`~torchgeom.control.feedback`: the plan's Riccati gains as feedback, ``u = u* + K (q - q*)``.
- :mod:`~torchgeom.control.observation`: noisy object poses at a rate; stale or non-finite refused.
- :mod:`~torchgeom.control.mpc`: receding-horizon re-solves from measured states and observed poses.
- :mod:`~torchgeom.control.closed_loop`: one simulated trial's controller (``torchgeom.sim.run_trial``).
- :mod:`~torchgeom.control.stiffness`: the gains as the hand's corrective stiffness per direction.
"""

from torchgeom.control.closed_loop import CONTROLLERS, TrialController, trial_controller
from torchgeom.control.cyclic import cyclic_step
from torchgeom.control.dense import dense_step, dense_system
from torchgeom.control.feedback import FeedbackPolicy
from torchgeom.control.ilqr import ILQRResult, ilqr, residual_jacobian, rollout
from torchgeom.control.mpc import RecedingHorizon, TailResidual
from torchgeom.control.observation import PoseEstimate, PoseSource
from torchgeom.control.residuals import PoseResidual, SelectedResidual, StackedResidual
from torchgeom.control.riccati import riccati_step
from torchgeom.control.stiffness import cylindrical_directions, directional_stiffness, hand_stiffness

__all__ = [
    "CONTROLLERS",
    "trial_controller",
    "ILQRResult",
    "ilqr",
    "rollout",
    "residual_jacobian",
    "cyclic_step",
    "dense_step",
    "dense_system",
    "riccati_step",
    "PoseResidual",
    "SelectedResidual",
    "StackedResidual",
    "FeedbackPolicy",
    "PoseEstimate",
    "PoseSource",
    "RecedingHorizon",
    "TailResidual",
    "TrialController",
    "hand_stiffness",
    "directional_stiffness",
    "cylindrical_directions",
]
