"""A skill learned from demonstrations in several geometries (paper, sec. III).

Pipeline (DESIGN.md): demonstrations in the object frame -> each coordinate system's manifold
points -> phases from a GMM over ``[t, position]`` -> per phase and system a manifold Gaussian
weighted by the phase's temporal weights -> per-step references -> per-step selection of the
system with the smallest covariance (eq. 6; or the likelihood criterion) or fusion of all systems. The skill hands the iLQR
its residual and precisions for an object pose in the robot frame.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from torchgeom import checks, demonstrations
from torchgeom.control.residuals import PoseResidual, Robot, SelectedResidual, StackedResidual
from torchgeom.coordinates import CoordinateSystem
from torchgeom.gaussian import DEFAULT_REG, ManifoldGaussian, spd_inverse
from torchgeom.phases import DEFAULT_PHASE_REG, PhaseModel, suggest_n_phases

#: Default tie margin of ``criterion="likelihood"`` (log-determinant units: a determinant
#: ratio of ``e``): a simpler system (earlier in the list) within it of the best wins.
LIKELIHOOD_TIE_MARGIN = 1.0


@dataclass
class References:
    """Per-step references of one coordinate system: ``means (T, ambient_dim)``, ``covs (T, dim, dim)``."""

    means: Tensor
    covs: Tensor


class Skill:
    """Per-phase manifold Gaussians in every coordinate system and the per-step references.

    Build with :meth:`fit`. Attributes:
        systems: the coordinate systems, simplest first (ties of the likelihood criterion go
            to the earlier one).
        phases: the :class:`~torchgeom.phases.PhaseModel`; ``h (K, T)`` its temporal weights.
        gaussians: per system a :class:`ManifoldGaussian` with batch shape ``(K,)``.
        references: per system the per-step :class:`References`.
        phase_scores: ``(n_systems, K)`` selection criterion per phase (see :meth:`fit`).
        scores: ``(n_systems, T)`` the criterion per step, on the covariances of the per-step
            references; :attr:`selected` its argmin (within ``tie_margin``).
        criterion, tie_margin: the selection settings it was fitted with.
        demonstrations: the resampled ``(positions (M, T, p), orientations)`` it was fitted to.
    """

    def __init__(
        self,
        systems: list[CoordinateSystem],
        phases: PhaseModel,
        h: Tensor,
        gaussians: list[ManifoldGaussian],
        references: list[References],
        phase_scores: Tensor,
        scores: Tensor,
        criterion: str,
        tie_margin: float,
        demonstrations: tuple[Tensor, Tensor],
    ):
        self.systems = systems
        self.demonstrations = demonstrations
        self.phases = phases
        self.h = h
        self.gaussians = gaussians
        self.references = references
        self.phase_scores = phase_scores
        self.scores = scores
        self.criterion = criterion
        self.tie_margin = tie_margin

    @classmethod
    def fit(
        cls,
        positions: Tensor | Sequence[Tensor],
        orientations: Tensor | Sequence[Tensor],
        systems: Sequence[CoordinateSystem],
        n_phases: int | str,
        *,
        n_steps: int | None = None,
        reg: float = DEFAULT_REG,
        phase_reg: float = DEFAULT_PHASE_REG,
        references: str = "stepwise",
        criterion: str = "logdet",
        tie_margin: float | None = None,
        phase_data: str = "mean",
    ) -> "Skill":
        """Learn a skill from ``M`` demonstrations in the object frame.

        Args:
            positions: ``(M, T, 3)`` / ``(M, T, 2)`` or a list of ``(T_m, p)`` (resampled to
                a common ``n_steps``, default the longest).
            orientations: rotations ``(M, T, 3, 3)`` or angles ``(M, T)``, or lists.
            systems: coordinate systems of one spatial dimension, simplest first.
            n_phases: number of phases ``K`` of the GMM over ``[t, Cartesian position]``, or
                ``"bic"`` for the number in 1..6 with the lowest BIC.
            reg: ridge of the manifold Gaussians' covariances; phase_reg: of the GMM.
            references: ``"stepwise"`` (each step takes the phase of largest weight, as in the
                paper) or ``"blended"`` (means and covariances mixed by the weights ``h[:, t]``,
                moment-matched in the tangent space of the blended mean).
            criterion: ``"logdet"`` — ``log|Sigma_n|`` (paper, eq. 6) — or ``"likelihood"`` —
                ``log|Sigma_n| + 2 E[log|det J_n|]``, with ``J_n`` the Jacobian of the map from
                system ``n``'s position coordinates to Cartesian positions (``rho`` for
                cylindrical and polar, ``r^2`` for spherical): twice the expected negative
                log-density over Cartesian poses, up to a shared constant, so radians and metres
                compare on one scale.
            tie_margin: a system earlier in ``systems`` within this of the best score wins;
                default 0 for ``"logdet"`` and :data:`LIKELIHOOD_TIE_MARGIN` for ``"likelihood"``.
            phase_data: what the phase GMM is fitted to: ``"mean"`` (the default: the mean
                trajectory over demonstrations) or ``"demonstrations"`` (every sample). A full-
                covariance GMM over ``[t, position]`` may group demonstrations by direction
                instead of time (straight approaches from distinct directions are thin
                time-correlated clusters); the mean trajectory has no such groups. A warning
                says when the phases found are not separated in time.
        """
        systems = list(systems)
        if not systems or not all(isinstance(s, CoordinateSystem) for s in systems):
            raise ValueError(f"systems must be a non-empty list of CoordinateSystem, got {systems!r}")
        if len({s.spatial_dim for s in systems}) != 1:
            raise ValueError("systems must all be 2D or all 3D, got a mix")
        if references not in ("stepwise", "blended"):
            raise ValueError(f"references must be 'stepwise' or 'blended', got {references!r}")
        if criterion not in ("logdet", "likelihood"):
            raise ValueError(f"criterion must be 'logdet' or 'likelihood', got {criterion!r}")
        if tie_margin is None:
            tie_margin = 0.0 if criterion == "logdet" else LIKELIHOOD_TIE_MARGIN
        tie_margin = checks.check_nonnegative("tie_margin", tie_margin)
        positions, orientations = demonstrations.prepare(positions, orientations, n_steps)
        if positions.shape[-1] != systems[0].spatial_dim:
            raise ValueError(
                f"positions must have shape (M, T, {systems[0].spatial_dim}) for {systems[0]!r}, "
                f"got {tuple(positions.shape)}"
            )
        M, T, _ = positions.shape
        if n_phases != "bic" and (isinstance(n_phases, bool) or not isinstance(n_phases, int) or not 1 <= n_phases <= T):
            raise ValueError(f"n_phases must be 'bic' or an int in [1, the number of time steps T = {T}], got {n_phases!r}")
        if phase_data not in ("demonstrations", "mean"):
            raise ValueError(f"phase_data must be 'demonstrations' or 'mean', got {phase_data!r}")
        phase_positions = positions if phase_data == "demonstrations" else positions.mean(0, keepdim=True)
        if n_phases == "bic":
            n_phases = suggest_n_phases(phase_positions, range(1, 7), reg=phase_reg)[0]
        phases = PhaseModel.fit(phase_positions, n_phases, reg=phase_reg)
        h = phases.temporal_weights(T)  # (K, T)
        _warn_if_not_temporal(h, phase_data)
        weights = h.repeat(1, M)  # (K, M * T): sample (m, t) lies at m * T + t
        gaussians, refs, phase_scores, scores = [], [], [], []
        for system in systems:
            x = system.encode(positions, orientations).reshape(M * T, -1)
            gaussian = ManifoldGaussian.fit(system.manifold, x, weights, reg=reg)  # one per phase
            ref = _step_references(system, gaussian, h, references)
            volume = torch.zeros(n_phases, dtype=positions.dtype)  # 2 E_k[log|det J|] per phase
            if criterion == "likelihood":
                log_volume = system.log_volume(positions).reshape(M * T)
                volume = 2 * (weights * log_volume).sum(-1) / weights.sum(-1)
            gaussians.append(gaussian)
            refs.append(ref)
            phase_scores.append(gaussian.logdet() + volume)
            # Per step: the covariance the cost will use, plus the volume term blended alike.
            scores.append(torch.logdet(ref.covs) + (volume[h.argmax(0)] if references == "stepwise" else volume @ h))
        phase_scores, scores = torch.stack(phase_scores), torch.stack(scores)  # (N, K), (N, T)
        return cls(
            systems, phases, h, gaussians, refs, phase_scores, scores, criterion, float(tie_margin), (positions, orientations)
        )

    # -- selection --------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return self.h.shape[1]

    @property
    def logdet(self) -> Tensor:
        """``log|Sigma_{n,t}|`` of the per-step references, ``(n_systems, T)``."""
        return torch.stack([torch.logdet(r.covs) for r in self.references])

    @property
    def selected(self) -> Tensor:
        """The winning system per step, ``(T,)`` long (winner-takes-all, eq. 6)."""
        return _argmin_with_margin(self.scores, self.tie_margin)

    @property
    def selected_per_phase(self) -> Tensor:
        """The winning system per phase, ``(K,)`` long."""
        return _argmin_with_margin(self.phase_scores, self.tie_margin)

    # -- the optimal control problem ----------------------------------------------------
    def residual(
        self,
        robot: Robot,
        strategy: str = "selected",
        object_position: Tensor | None = None,
        object_rotation: Tensor | None = None,
    ) -> tuple[PoseResidual | SelectedResidual | StackedResidual, Tensor]:
        """The iLQR's residual and precisions ``(T, r, r)`` for an object pose in the robot frame.

        Args:
            robot: kinematics whose end effector the skill moves.
            strategy: ``"selected"`` (the paper: the winning system at each step),
                ``"system:<i>"`` (system ``i`` only, the paper's baselines) or ``"fusion"``
                (every system's residual, each weighted by its own precision: a product of
                Gaussians).
            object_position, object_rotation: the object frame in the robot base frame
                (see :class:`~torchgeom.control.residuals.PoseResidual`).
        """
        parts = [
            PoseResidual(robot, s, r.means, object_position, object_rotation) for s, r in zip(self.systems, self.references)
        ]
        precisions = [spd_inverse(r.covs) for r in self.references]
        if strategy == "selected":
            steps = torch.arange(self.n_steps)
            return SelectedResidual(parts, self.selected), torch.stack(precisions)[self.selected, steps]
        if strategy == "fusion":
            return StackedResidual(parts), _block_diagonal(precisions)
        if strategy.startswith("system:"):
            index = strategy.removeprefix("system:")
            if not index.isdigit() or int(index) >= len(parts):
                raise ValueError(f"strategy 'system:<i>' needs i in [0, {len(parts)}), got {strategy!r}")
            return parts[int(index)], precisions[int(index)]
        raise ValueError(f"strategy must be 'selected', 'fusion' or 'system:<i>', got {strategy!r}")

    # -- reporting ----------------------------------------------------------------------
    def report(self) -> str:
        """A table of covariance determinants per phase and system (as the paper's Table II)."""
        K = self.phases.n_phases
        winners = self.selected_per_phase.tolist()
        header = f"{'system':<14}" + "".join(f"{'P' + str(k + 1):>12}" for k in range(K))
        lines = [f"|Sigma| per phase ({self.criterion} criterion; * marks the selected system)", header]
        for n, (system, gaussian) in enumerate(zip(self.systems, self.gaussians)):
            dets = torch.exp(gaussian.logdet()).tolist()
            cells = "".join(f"{('*' if winners[k] == n else '') + f'{d:.1e}':>12}" for k, d in enumerate(dets))
            lines.append(f"{f'M{n + 1} {system.name}':<14}" + cells)
        if self.criterion == "likelihood":
            lines.append("criterion log|Sigma| + 2 E[log|det J|] per phase:")
            for n, system in enumerate(self.systems):
                cells = "".join(f"{v:>12.2f}" for v in self.phase_scores[n].tolist())
                lines.append(f"{f'M{n + 1} {system.name}':<14}" + cells)
        return "\n".join(lines)


def _step_references(system: CoordinateSystem, gaussian: ManifoldGaussian, h: Tensor, mode: str) -> References:
    """Per-step references from per-phase Gaussians ``(K,)`` and weights ``h (K, T)``."""
    if mode == "stepwise":
        phase = h.argmax(0)
        return References(gaussian.mean[phase], gaussian.cov[phase])
    manifold = system.manifold
    K, T = h.shape
    means = manifold.mean(gaussian.mean.expand(T, *gaussian.mean.shape), h.T)  # (T, ambient)
    # Moment matching in the tangent space of the blended mean (bases of nearby means are
    # taken as aligned: on S^2, S^3 a first-order error, about tan(L/2) times their distance).
    r = manifold.log(gaussian.mean[None], means[:, None], check=False)  # (T, K, dim)
    covs = torch.einsum("kt,kij->tij", h, gaussian.cov) + torch.einsum("kt,tki,tkj->tij", h, r, r)
    return References(means, covs)


def _warn_if_not_temporal(h: Tensor, phase_data: str) -> None:
    """Warn when the phases' time marginals overlap so much that no phase dominates most steps."""
    vague = (h.max(0).values < 0.5).double().mean().item()
    if h.shape[0] > 1 and vague > 0.25:
        hint = " (try phase_data='mean')" if phase_data == "demonstrations" else ""
        warnings.warn(
            f"the phases are not separated in time: at {vague:.0%} of the steps no phase has weight "
            f">= 0.5, so the GMM grouped the samples by position rather than by time{hint}",
            UserWarning,
            stacklevel=3,
        )


def _block_diagonal(blocks: list[Tensor]) -> Tensor:
    """``(T, d_i, d_i)`` blocks -> ``(T, sum d_i, sum d_i)`` block-diagonal matrices."""
    size = sum(b.shape[-1] for b in blocks)
    out = blocks[0].new_zeros(blocks[0].shape[0], size, size)
    start = 0
    for b in blocks:
        end = start + b.shape[-1]
        out[:, start:end, start:end] = b
        start = end
    return out


def _argmin_with_margin(scores: Tensor, margin: float) -> Tensor:
    """Per column, the first row whose score is within ``margin`` of the column's minimum."""
    within = scores <= scores.min(0).values + margin
    return within.to(torch.int8).argmax(0)
