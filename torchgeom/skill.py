"""A skill learned from demonstrations in several geometries (paper, sec. III).

Pipeline (docs/conventions.md, "The data flow"): demonstrations in the object frame -> each coordinate system's manifold
points -> phases from a GMM over ``[t, position]`` -> per phase and system a manifold Gaussian
weighted by the phase's temporal weights -> per-step references -> per-step selection of the
system with the smallest covariance (eq. 6; or the likelihood criterion) or fusion of all systems. The skill hands the iLQR
its residual and precisions for an object pose in the robot frame.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from torchgeom import checks, demonstrations, rotations, skill_io
from torchgeom.control.residuals import PoseResidual, Robot, SelectedResidual, StackedResidual
from torchgeom.control.warm_start import demonstration_commands
from torchgeom.coordinates import CoordinateSystem
from torchgeom.gaussian import ManifoldGaussian, spd_inverse
from torchgeom.phases import DEFAULT_PHASE_REG, PhaseModel, suggest_n_phases
from torchgeom.references import References
from torchgeom.regularisation import physical_floor, position_scale

#: Default tie margin of ``criterion="likelihood"`` (log-determinant units: a determinant
#: ratio of ``e``): a simpler system (earlier in the list) within it of the best wins.
LIKELIHOOD_TIE_MARGIN = 1.0

#: Default covariance floor of :meth:`Skill.fit`: ``(length, angle)``, a length of 1e-3 times the
#: demonstrations' RMS distance from the object's origin and a rotation of 1 mrad, pulled back
#: into every system's coordinates (:mod:`torchgeom.regularisation`).
DEFAULT_FLOOR = (1e-3, 1e-3)

#: The sane range of the regularisation: its standard deviations times these factors. A
#: selection that changes within it is decided by the regularisation, and :meth:`Skill.fit` warns.
SANE_REG_RANGE = (0.1, 10.0)

#: Default fade length of fused residuals near their charts' singular sets, as a fraction of the
#: demonstrations' RMS distance from the object's origin (:meth:`Skill.residual`).
FUSION_FADE = 0.05

#: How :meth:`Skill.residual` pools the systems' Gaussians in ``"fusion"``: ``"evidence"`` (a
#: log-linear pool whose weights, per step, are each system's posterior probability given the
#: demonstrations; they sum to one) or ``"product"`` (every system at its full precision).
FUSION_POOLS = ("evidence", "product")
FUSION_POOL = "evidence"


@dataclass
class Stability:
    """How far each decision (a phase, an anchor, the terminal reference) is from flipping.

    Attributes:
        selected: the winning system per decision column, ``(C,)`` long.
        margin: the runner-up's score minus the winner's, ``(C,)`` (log-determinant units;
            negative where a simpler system won within the tie margin).
        flip_factor: per column, the factor on the regularisation's standard deviations
            (the regularisation matrix times its square) nearest 1 at which the winner changes,
            searched in ``[1e-3, 1e3]``; ``inf`` where it does not change there.
        labels: column names (``P1 .. PK``, then ``a<step>`` per anchor with its own covariance,
            then ``end``).
    """

    selected: Tensor
    margin: Tensor
    flip_factor: Tensor
    labels: list[str]


class Skill:
    """Per-phase manifold Gaussians in every coordinate system and the per-step references.

    Build with :meth:`fit`. Attributes:
        systems: the coordinate systems, simplest first (ties of the likelihood criterion go
            to the earlier one).
        phases: the :class:`~torchgeom.phases.PhaseModel`; ``h (K, T)`` its temporal weights.
        gaussians: per system a :class:`ManifoldGaussian` with batch shape ``(K,)``.
        terminal: per system a :class:`ManifoldGaussian` of batch shape ``(1,)`` fitted to the
            demonstrations' final states, whose mean (and, with ``terminal_cov="final"``,
            covariance) the last ``terminal_steps`` steps use; None when ``terminal_steps == 0``.
        terminal_cov: ``"phase"`` or ``"final"`` (see :meth:`fit`).
        anchors: the dwell references ``(step, n)`` of :meth:`fit`, whose means the references hold.
        anchor_gaussians: with ``anchor_cov="key"``, per system a :class:`ManifoldGaussian` of batch
            shape ``(len(anchors),)`` fitted to the demonstrations' states at each anchor's step;
            else None.
        references: per system the per-step :class:`References`.
        phase_scores: ``(n_systems, K)`` selection criterion per phase (see :meth:`fit`).
        scores: ``(n_systems, T)`` the criterion per step, on the covariances of the per-step
            references; :attr:`selected` its argmin (within ``tie_margin``).
        criterion, tie_margin: the selection settings it was fitted with.
        regularisation: per system the matrices ``(C, dim, dim)`` added to the data's
            covariances of each decision column (the K phases, then the anchors with their own
            covariance, then the terminal reference with its own).
        demonstrations: the resampled ``(positions (M, T, p), orientations)`` it was fitted to.
        joint_states: the demonstrations' joint states ``(M, T, D)`` resampled alike, or None.
        turned: with :meth:`fit`'s ``symmetry``, a boolean ``(n_systems, M)``: in which systems
            each demonstration was turned by it; else None. symmetry: that rotation ``(3, 3)``
            or None; :meth:`fitted_demonstrations` applies both.
        scale: the demonstrations' RMS distance from the object's origin (position units).
    """

    def __init__(
        self,
        systems: list[CoordinateSystem],
        phases: PhaseModel,
        h: Tensor,
        gaussians: list[ManifoldGaussian],
        terminal: list[ManifoldGaussian] | None,
        references: list[References],
        regularisation: list[Tensor],
        volumes: Tensor,
        scores: Tensor,
        criterion: str,
        tie_margin: float,
        demonstrations: tuple[Tensor, Tensor],
        joint_states: Tensor | None,
        terminal_cov: str = "phase",
        anchors: list[tuple[int, int]] | None = None,
        anchor_gaussians: list[ManifoldGaussian] | None = None,
        turned: Tensor | None = None,
        symmetry: Tensor | None = None,
    ):
        self.systems = systems
        self.demonstrations = demonstrations
        self.joint_states = joint_states
        self.scale = position_scale(demonstrations[0])
        self.phases = phases
        self.h = h
        self.gaussians = gaussians
        self.terminal = terminal
        self.terminal_cov = terminal_cov
        self.anchors = list(anchors or [])
        self.anchor_gaussians = anchor_gaussians
        self.turned = turned
        self.symmetry = symmetry
        self.references = references
        self.regularisation = regularisation
        self._volumes = volumes  # (N, C): 2 E[log|det J|] per decision column (0 for logdet)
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
        floor: tuple[float, float] | None = DEFAULT_FLOOR,
        reg: float = 0.0,
        phase_reg: float = DEFAULT_PHASE_REG,
        references: str = "stepwise",
        terminal_steps: int = 0,
        terminal_cov: str = "phase",
        anchors: Sequence[tuple[int, int]] = (),
        anchor_cov: str = "phase",
        criterion: str = "logdet",
        tie_margin: float | None = None,
        phase_data: str = "mean",
        joint_states: Tensor | Sequence[Tensor] | None = None,
        symmetry: Tensor | None = None,
        symmetry_step: int = -1,
    ) -> Skill:
        """Learn a skill from ``M`` demonstrations in the object frame.

        Args:
            positions: ``(M, T, 3)`` / ``(M, T, 2)`` or a list of ``(T_m, p)`` (resampled to
                a common ``n_steps``, default the longest).
            orientations: rotations ``(M, T, 3, 3)`` or angles ``(M, T)``, or lists.
            systems: coordinate systems of one spatial dimension, simplest first.
            n_phases: number of phases ``K`` of the GMM over ``[t, Cartesian position]``, or
                ``"bic"`` for the number in 1..6 with the lowest BIC.
            floor: ``(length, angle)``, the pose spread below which the demonstrations are not
                trusted: a length of ``length`` times the demonstrations' RMS distance from the
                object's origin on every position coordinate and a rotation of ``angle``
                radians, stated in Cartesian coordinates and pulled back into each system's
                tangent coordinates at each mean (:func:`~torchgeom.regularisation.physical_floor`),
                so that it is the same pose uncertainty in every system. None: no floor.
            reg: a further ridge ``reg * I`` in each system's own tangent coordinates (units
                of those coordinates squared; the paper's kind of regularisation).
            phase_reg: ridge of the phase GMM.
            references: ``"stepwise"`` (each step takes the phase of largest weight, as in the
                paper) or ``"blended"`` (means and covariances mixed by the weights ``h[:, t]``,
                moment-matched in the tangent space of the blended mean).
            terminal_steps: the last ``terminal_steps`` steps take a terminal reference: per
                system a Gaussian fitted to the demonstrations' final states (with the same
                floor; :attr:`terminal`), so that the plan ends where the demonstrations end
                rather than at the last phase's mean. 0 (default): the paper's phase
                references to the end.
            terminal_cov: the covariance of those steps: ``"phase"`` (default: the phase
                references' covariance is kept, only the mean moves to the final states, so the
                cost is no stiffer than before) or ``"final"`` (the final states' own covariance,
                which few demonstrations make very tight; then the terminal reference is also
                a decision of its own, with its own selection).
            anchors: dwell references at key steps inside the horizon, pairs ``(step, n)``: the
                ``n`` steps ``step - n + 1 .. step`` take per system the Fréchet mean of the
                demonstrations' states at ``step`` (the phase references' covariance is kept), so
                that the plan is where every demonstration is at that step (e.g. at the grasp
                when the fingers close) instead of at a phase mean that averages it with the
                approach. ``terminal_steps=n`` is the anchor ``(T - 1, n)``, plus its optional
                own covariance. Windows must not overlap each other or the terminal steps.
                Default none (:attr:`anchors`).
            anchor_cov: the covariance of the anchored steps: ``"phase"`` (default: the phase
                references', only the mean moves) or ``"key"`` (the key states' own covariance,
                with the same floor: the cost holds the plan there as tightly as the
                demonstrations agree; each anchor is then a decision of its own, with its own
                selection, reported as ``a<step>``; :attr:`anchor_gaussians`).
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
            joint_states: the demonstrations' joint states ``(M, T, D)`` or a list of
                ``(T_m, D)`` sampled at the same times as ``positions``, kept (resampled to
                ``n_steps``) for :meth:`warm_start`.
            symmetry: a rotation ``S (3, 3)`` of the hand's frame that leaves the grasp the same,
                with ``S @ S = I`` (a parallel gripper: :data:`~torchgeom.rotations.HALF_TURN`
                about its approach axis), or None (default). Demonstrations taught in either of
                the two hand orientations it relates are brought to one: a reference
                demonstration keeps its own, the one that the most demonstrations stay nearest
                as taught in the first system's coordinates (the first on a tie), so that as few
                as possible are turned away from the wrist roll they were taught with; in each
                system every other demonstration is used as taught or turned by ``S`` (``R @ S``
                at every step), whichever puts its state at ``symmetry_step`` nearer (that
                system's geodesic distance) the reference's. Decided per system because a
                system's orientation is relative to its own frame, which moves with the
                position: two demonstrations alike in the object frame may be half a turn apart
                in cylindrical coordinates near their axis. One reference for all systems keeps
                them on the same finger order, so that a selection that changes system, or a
                fusion, never pulls the wrist half a turn both ways. Without the symmetry, two
                clusters half a turn apart have a mean a quarter turn from both, which closes
                the fingers along the wrong axis. :attr:`turned` holds the decisions.
            symmetry_step: the step ``symmetry`` is decided at (e.g. where the gripper closes);
                default the last.

        Warns:
            UserWarning: when a phase's (or the terminal reference's) selected system changes
            as the regularisation's standard deviations are scaled within
            :data:`SANE_REG_RANGE`: the regularisation, not the data, decides it
            (:meth:`stability` says how far each decision is from flipping).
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
        reg = checks.check_nonnegative("reg", reg)
        if floor is not None and (len(floor) != 2 or not all(0 < float(f) < float("inf") for f in floor)):
            raise ValueError(f"floor must be None or a pair (length, angle) of positive numbers, got {floor!r}")
        positions, orientations = demonstrations.prepare(positions, orientations, n_steps)
        if positions.shape[-1] != systems[0].spatial_dim:
            raise ValueError(
                f"positions must have shape (M, T, {systems[0].spatial_dim}) for {systems[0]!r}, "
                f"got {tuple(positions.shape)}"
            )
        M, T, _ = positions.shape
        if n_phases != "bic":
            if not checks.is_int(n_phases) or not 1 <= n_phases <= T:
                raise ValueError(
                    f"n_phases must be 'bic' or an int in [1, the number of time steps T = {T}], got {n_phases!r}"
                )
            n_phases = int(n_phases)
        terminal_steps = checks.check_int("terminal_steps", terminal_steps, 0, T, "T")
        if anchor_cov not in ("phase", "key"):
            raise ValueError(f"anchor_cov must be 'phase' or 'key', got {anchor_cov!r}")
        if terminal_cov not in ("phase", "final"):
            raise ValueError(f"terminal_cov must be 'phase' or 'final', got {terminal_cov!r}")
        if phase_data not in ("demonstrations", "mean"):
            raise ValueError(f"phase_data must be 'demonstrations' or 'mean', got {phase_data!r}")
        anchors = _check_anchors(anchors, T, terminal_steps)
        joint_states = _prepare_joint_states(joint_states, M, T)
        symmetry_step = checks.check_int("symmetry_step", symmetry_step, -T, T - 1, "T - 1")
        if symmetry is not None:
            symmetry = _check_symmetry(symmetry, orientations)
        if floor is not None:
            scale = position_scale(positions)
            if scale == 0:
                raise ValueError(
                    "positions: the demonstrations have no spread: every demonstrated position lies at the "
                    "object's origin, which leaves no length (their RMS distance from it) to state the "
                    "covariance floor in; record demonstrations that move about the object, or pass "
                    "floor=None and a reg > 0"
                )
            floor = (float(floor[0]) * scale, float(floor[1]))
        phase_positions = positions if phase_data == "demonstrations" else positions.mean(0, keepdim=True)
        if n_phases == "bic":
            n_phases = suggest_n_phases(phase_positions, range(1, 7), reg=phase_reg)[0]
        phases = PhaseModel.fit(phase_positions, n_phases, reg=phase_reg)
        h = phases.temporal_weights(T)  # (K, T)
        _warn_if_not_temporal(h, phase_data)
        weights = h.repeat(1, M)  # (K, M * T): sample (m, t) lies at m * T + t
        gaussians, terminals, refs, regularisation, volumes, scores, anchor_gaussians, turned = (
            [],
            [],
            [],
            [],
            [],
            [],
            [],
            [],
        )
        reference = None  # the demonstration whose finger order every system keeps
        for system in systems:
            x = system.encode(positions, orientations)  # (M, T, ambient)
            if symmetry is not None:
                turned_x = system.encode(positions, orientations @ symmetry)
                x, flips, reference = _one_orientation(system, x, turned_x, symmetry_step, reference)
                turned.append(flips)
            phase_names = [f"phase P{k + 1}" for k in range(n_phases)]
            gaussian, P = _fit_with_floor(system, x.reshape(M * T, -1), weights, floor, reg, phase_names)
            ref = _step_references(system, gaussian, h, references)
            volume = torch.zeros(
                n_phases, dtype=positions.dtype, device=positions.device
            )  # 2 E_k[log|det J|] per phase
            if criterion == "likelihood":
                log_volume = system.log_volume(positions).reshape(M * T)
                volume = 2 * (weights * log_volume).sum(-1) / weights.sum(-1)
            # Per step: the covariance the cost will use, plus the volume term blended alike.
            step_score = torch.logdet(ref.covs) + (volume[h.argmax(0)] if references == "stepwise" else volume @ h)
            keys = []
            for step, n in anchors:
                window = slice(step - n + 1, step + 1)
                if anchor_cov == "phase":
                    ref.means[window] = system.manifold.mean(x[:, step])
                    continue
                key, P_key, key_volume = _fit_key_state(
                    system, x[:, step], positions[:, step], floor, reg, criterion, f"the anchor at step {step}"
                )
                ref.means[window], ref.covs[window] = key.mean, key.cov
                step_score[window] = key.logdet() + key_volume
                keys.append(key)
                P, volume = torch.cat((P, P_key)), torch.cat((volume, key_volume))
            if keys:
                means, covs = torch.cat([k.mean for k in keys]), torch.cat([k.cov for k in keys])
                anchor_gaussians.append(ManifoldGaussian(system.manifold, means, covs))
            if terminal_steps:
                end, P_end, end_volume = _fit_key_state(
                    system, x[:, -1], positions[:, -1], floor, reg, criterion, "the final step (terminal_steps)"
                )
                ref.means[-terminal_steps:] = end.mean
                terminals.append(end)
                if terminal_cov == "final":
                    ref.covs[-terminal_steps:] = end.cov
                    step_score[-terminal_steps:] = end.logdet() + end_volume
                    P, volume = torch.cat((P, P_end)), torch.cat((volume, end_volume))
            gaussians.append(gaussian)
            refs.append(ref)
            regularisation.append(P)
            volumes.append(volume)
            scores.append(step_score)
        skill = cls(
            systems,
            phases,
            h,
            gaussians,
            terminals or None,
            refs,
            regularisation,
            torch.stack(volumes),
            torch.stack(scores),
            criterion,
            float(tie_margin),
            (positions, orientations),
            joint_states,
            terminal_cov,
            anchors,
            anchor_gaussians or None,
            torch.stack(turned) if turned else None,
            symmetry,
        )
        skill._warn_if_regularisation_decides()
        return skill

    # -- selection --------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return self.h.shape[1]

    @property
    def logdet(self) -> Tensor:
        """``log|Sigma_{n,t}|`` of the per-step references, ``(n_systems, T)``."""
        return torch.stack([torch.logdet(r.covs) for r in self.references])

    @property
    def phase_scores(self) -> Tensor:
        """``(n_systems, K)``: the selection criterion of each phase's Gaussian."""
        K = self.phases.n_phases
        return torch.stack([g.logdet() for g in self.gaussians]) + self._volumes[:, :K]

    @property
    def selected(self) -> Tensor:
        """The winning system per step, ``(T,)`` long (winner-takes-all, eq. 6)."""
        return _argmin_with_margin(self.scores, self.tie_margin)

    @property
    def selected_per_phase(self) -> Tensor:
        """The winning system per phase, ``(K,)`` long."""
        return _argmin_with_margin(self.phase_scores, self.tie_margin)

    def _parts(self, n: int) -> list[ManifoldGaussian]:
        """System ``n``'s Gaussians of the decision columns: the phases', the anchors' with their
        own covariance, then the terminal one."""
        anchors = [self.anchor_gaussians[n]] if self.anchor_gaussians else []
        return [self.gaussians[n]] + anchors + ([self.terminal[n]] if self._terminal_decides else [])

    @property
    def _labels(self) -> list[str]:
        """Names of the decision columns (see :meth:`_parts`)."""
        anchors = [f"a{step}" for step, _ in self.anchors] if self.anchor_gaussians else []
        return (
            [f"P{k + 1}" for k in range(self.phases.n_phases)] + anchors + (["end"] if self._terminal_decides else [])
        )

    @property
    def _terminal_decides(self) -> bool:
        """Whether the terminal reference's own covariance, hence its own selection, is used."""
        return self.terminal is not None and self.terminal_cov == "final"

    def _decisions(self, factors: Tensor) -> Tensor:
        """The winner of each decision column with the regularisation's standard deviations
        scaled by each of ``factors (S,)``: ``(S, C)`` long."""
        scores = []
        for n, P in enumerate(self.regularisation):
            # In float64 whatever the skill's dtype: where the regularisation dominates, the data's
            # covariance is a small difference of large matrices that float32 loses.
            P = P.double()
            data = torch.cat([g.cov.double() for g in self._parts(n)]) - P  # the data's own covariances
            s2 = factors.to(P)[:, None, None, None] ** 2
            scores.append(torch.logdet(data + s2 * P) + self._volumes[n].double())  # (S, C)
        scores = torch.stack(scores)  # (N, S, C)
        N, S, C = scores.shape
        return _argmin_with_margin(scores.reshape(N, S * C), self.tie_margin).reshape(S, C)

    def stability(self) -> Stability:
        """How far each phase's (and the terminal reference's) decision is from flipping; the
        flip factors are searched in float64 whatever the skill's dtype."""
        scores = torch.stack([torch.cat([g.logdet() for g in self._parts(n)]) for n in range(len(self.systems))])
        scores = scores + self._volumes  # (N, C)
        winner = _argmin_with_margin(scores, self.tie_margin)
        others = scores.clone()
        others[winner, torch.arange(scores.shape[1])] = float("inf")
        margin = others.min(0).values - scores.gather(0, winner[None])[0]
        # Scan factors log-spaced in [1e-3, 1e3] (1 included), then bisect next to the change nearest 1.
        grid = torch.logspace(-3, 3, 121, dtype=torch.float64)
        decisions = self._decisions(grid)  # (S, C)
        flip = torch.full((scores.shape[1],), float("inf"), dtype=torch.float64)
        one = int((grid.log().abs()).argmin())
        for c in range(scores.shape[1]):
            changed = torch.nonzero(decisions[:, c] != decisions[one, c]).flatten()
            if not len(changed):
                continue
            j = int(changed[(changed - one).abs().argmin()])
            lo, hi = grid[j - 1 if j > one else j + 1].item(), grid[j].item()  # same decision as 1 at lo
            for _ in range(20):  # the grid's ratio 10^0.05 to a relative 1e-7
                mid = (lo * hi) ** 0.5
                same = bool(self._decisions(torch.tensor([mid], dtype=torch.float64))[0, c] == decisions[one, c])
                lo, hi = (mid, hi) if same else (lo, mid)
            flip[c] = hi
        return Stability(winner, margin, flip, self._labels)

    def _warn_if_regularisation_decides(self) -> None:
        low, high = SANE_REG_RANGE
        factors = torch.logspace(
            torch.log10(torch.tensor(low)), torch.log10(torch.tensor(high)), 9, dtype=torch.float64
        )
        decisions = self._decisions(factors)  # (S, C)
        unstable = torch.nonzero((decisions != decisions[:1]).any(0)).flatten().tolist()
        if unstable:
            labels = self._labels
            cells = ", ".join(
                f"{labels[c]}: " + " -> ".join(f"M{int(i) + 1}" for i in torch.unique_consecutive(decisions[:, c]))
                for c in unstable
            )
            warnings.warn(
                f"the selected system changes with the regularisation alone ({cells}, as its standard "
                f"deviations go from x{low:g} to x{high:g}): the demonstrations do not decide it there; "
                "see Skill.stability()",
                UserWarning,
                stacklevel=3,
            )

    # -- the optimal control problem ----------------------------------------------------
    def residual(
        self,
        robot: Robot,
        strategy: str = "selected",
        object_position: Tensor | None = None,
        object_rotation: Tensor | None = None,
        *,
        fade: float | None = None,
        pool: str = FUSION_POOL,
    ) -> tuple[PoseResidual | SelectedResidual | StackedResidual, Tensor]:
        """The iLQR's residual and precisions ``(T, r, r)`` for an object pose in the robot frame.

        Args:
            robot: kinematics whose end effector the skill moves.
            strategy: ``"selected"`` (the paper: the winning system at each step; where one
                system wins every step, that system's own residual, the same problem as
                ``"system:<i>"``),
                ``"system:<i>"`` (system ``i`` only, the paper's baselines) or ``"fusion"``
                (every system's residual, each with its own precision times its weight of
                ``pool``).
            object_position, object_rotation: the object frame in the robot base frame
                (see :class:`~torchgeom.control.residuals.PoseResidual`).
            fade: each system's residual is scaled by ``1 - exp(-(d / L)^2)``, ``d`` the
                distance of the pose from that system's singular set (an axis, a centre) and
                ``L = fade * scale`` (:attr:`scale`: the demonstrations' RMS distance from the
                object's origin): a chart that loses its meaning near a pose stops weighing
                on the cost there. Default :data:`FUSION_FADE` for ``"fusion"`` (where the
                other systems hold the pose) and 0 (off) otherwise: a lone system that fades
                would leave a zero-cost hole at its singular set.
            pool: how ``"fusion"`` weighs the systems (ignored otherwise): ``"evidence"`` (the
                default, :data:`FUSION_POOL`) multiplies system ``n``'s precision at step ``t``
                by :meth:`fusion_weights` ``[n, t]``, which sum to one over the systems: the
                systems are views of the same demonstrations, so the pooled precision counts
                them once, and each view weighs as much as the demonstrations support it.
                ``"product"``: every system at its full precision (a product of Gaussians; it
                counts the demonstrations once per system, and where the views' means disagree
                and their long axes nearly align, its mode slides far from every mean).
        """
        fade = (FUSION_FADE if strategy == "fusion" else 0.0) if fade is None else fade
        if not 0 <= fade < float("inf"):
            raise ValueError(f"fade must be None or a finite number >= 0, got {fade}")
        if pool not in FUSION_POOLS:
            raise ValueError(f"pool must be one of {FUSION_POOLS}, got {pool!r}")
        parts = [
            PoseResidual(robot, s, r.means, object_position, object_rotation, fade_length=fade * self.scale)
            for s, r in zip(self.systems, self.references)
        ]
        precisions = [spd_inverse(r.covs) for r in self.references]
        if strategy == "selected":
            if bool((self.selected == self.selected[0]).all()):  # one system throughout: its own residual
                return parts[int(self.selected[0])], precisions[int(self.selected[0])]
            steps = torch.arange(self.n_steps)
            return SelectedResidual(parts, self.selected), torch.stack(precisions)[self.selected, steps]
        if strategy == "fusion":
            if pool == "evidence":
                weights = self.fusion_weights()
                precisions = [w[:, None, None] * P for w, P in zip(weights, precisions)]
            return StackedResidual(parts), _block_diagonal(precisions)
        if strategy.startswith("system:"):
            index = strategy.removeprefix("system:")
            if not index.isdigit() or int(index) >= len(parts):
                raise ValueError(f"strategy 'system:<i>' needs i in [0, {len(parts)}), got {strategy!r}")
            return parts[int(index)], precisions[int(index)]
        raise ValueError(f"strategy must be 'selected', 'fusion' or 'system:<i>', got {strategy!r}")

    def fusion_weights(self) -> Tensor:
        """Each system's posterior probability at each step given the demonstrations there,
        ``(n_systems, T)``, summing to one over the systems (a uniform prior).

        System ``n``'s per-step reference is a Gaussian in its own tangent coordinates; as a
        density over the end-effector pose (object-frame position and rotation vector) it is
        ``N(f_n; 0, Sigma_{n,t}) |det(d f_n / d pose)|`` (:func:`_pose_log_density`), so every
        system's density lives on the same space. The weight is the softmax over systems of
        the log-likelihood of the ``M`` demonstrations' poses at step ``t``.
        """
        # The residuals' pose Jacobians (PoseResidual.twist_jacobian) need no robot: none is given.
        log_likelihood = torch.stack(
            [
                _pose_log_density(PoseResidual(None, s, r.means), r.covs, *self.fitted_demonstrations(n)).sum(0)
                for n, (s, r) in enumerate(zip(self.systems, self.references))
            ]
        )
        return torch.softmax(log_likelihood, 0)

    def fitted_demonstrations(self, system: int) -> tuple[Tensor, Tensor]:
        """The demonstrations ``(positions (M, T, p), orientations (M, T, 3, 3) or (M, T))`` as
        system ``system`` (an index into :attr:`systems`) was fitted to them:
        :attr:`demonstrations` with the orientations it turned by :attr:`symmetry` turned (see
        :meth:`fit`)."""
        system = checks.check_int("system", system, 0, len(self.systems) - 1, "the number of systems - 1")
        positions, orientations = self.demonstrations
        if self.turned is None:
            return positions, orientations
        flip = self.turned[system][:, None, None, None]
        return positions, torch.where(flip, orientations @ self.symmetry.to(orientations), orientations)

    def warm_start(self, q0: Tensor, dt: float, shift: str = "fade") -> Tensor:
        """Initial commands ``(B, M, T, D)`` replaying each demonstration's joint motion from
        ``q0 (B, D)`` over the skill's ``T`` steps (see
        :func:`~torchgeom.control.warm_start.demonstration_commands`); needs ``joint_states``
        at :meth:`fit`. ``[:, m]`` is one start ``(B, T, D)``."""
        if self.joint_states is None:
            raise ValueError("warm_start needs the demonstrations' joint states: pass joint_states to Skill.fit")
        return demonstration_commands(self.joint_states, q0, dt, shift=shift)

    # -- reporting ----------------------------------------------------------------------
    def report(self) -> str:
        """A table of covariance determinants per phase and system (as the paper's Table II),
        with each decision's margin and the regularisation factor at which it would flip."""
        stability = self.stability()
        winners = stability.selected.tolist()
        labels = stability.labels
        header = f"{'system':<14}" + "".join(f"{label:>12}" for label in labels)
        lines = [f"|Sigma| per phase ({self.criterion} criterion; * marks the selected system)", header]
        for n, system in enumerate(self.systems):
            dets = torch.exp(torch.cat([g.logdet() for g in self._parts(n)])).tolist()
            cells = "".join(f"{('*' if winners[k] == n else '') + f'{d:.1e}':>12}" for k, d in enumerate(dets))
            lines.append(f"{f'M{n + 1} {system.name}':<14}" + cells)
        if self.criterion == "likelihood":
            lines.append("criterion log|Sigma| + 2 E[log|det J|] per phase:")
            for n, system in enumerate(self.systems):
                values = torch.cat([g.logdet() for g in self._parts(n)]) + self._volumes[n]
                lines.append(f"{f'M{n + 1} {system.name}':<14}" + "".join(f"{v:>12.2f}" for v in values.tolist()))
        lines.append(f"{'margin':<14}" + "".join(f"{m:>12.2f}" for m in stability.margin.tolist()))
        flips = [f"x{f:.2g}" if f < float("inf") else "none" for f in stability.flip_factor.tolist()]
        lines.append(f"{'flips at':<14}" + "".join(f"{f:>12}" for f in flips))
        lines.append(
            "(margin: the runner-up's score minus the winner's; flips at: the factor on the "
            "regularisation's standard deviations, searched in [1e-3, 1e3], at which the winner changes)"
        )
        return "\n".join(lines)

    # -- persistence and devices (torchgeom.skill_io) ------------------------------------
    def state(self) -> dict:
        """Every attribute, encoded for a skill file (:func:`torchgeom.skill_io.encode`)."""
        return {name: skill_io.encode(value, name) for name, value in vars(self).items()}

    @classmethod
    def from_state(cls, state: dict) -> Skill:
        """The skill of a decoded :meth:`state` (checked: ``ValueError`` naming the first bad field)."""
        skill = cls.__new__(cls)
        skill.__dict__.update(skill_io.complete_skill_state(dict(state)))
        return skill

    def save(self, path: str | os.PathLike, metadata: dict | None = None) -> Path:
        """Write the skill (and the caller's ``metadata``) to ``path`` in the skill file format
        (:mod:`torchgeom.skill_io`); returns the path."""
        return skill_io.write_file(path, "Skill", self.state(), metadata)

    @classmethod
    def read(cls, path: str | os.PathLike, map_location: str | torch.device | None = None) -> tuple[Skill, dict]:
        """The skill saved at ``path`` by :meth:`save` and the metadata saved with it; a file of
        a multi-mode skill is refused (load it with ``torchgeom.imitation.MultiModeSkill.load``)."""
        refusal = "holds a MultiModeSkill; load it with torchgeom.imitation.MultiModeSkill.load"
        return skill_io.read_as(path, "Skill", cls.from_state, refusal, map_location)

    @classmethod
    def load(cls, path: str | os.PathLike, map_location: str | torch.device | None = None) -> Skill:
        """The skill saved at ``path`` by :meth:`save` (:meth:`read` without the metadata)."""
        return cls.read(path, map_location)[0]

    def to(self, device: str | torch.device | None = None, dtype: torch.dtype | None = None) -> Skill:
        """Move every tensor to ``device`` and floating ones to ``dtype``, in place, as
        ``torch.nn.Module.to``; returns the skill. The Gaussians are rebuilt in the new dtype."""
        moved = skill_io.move(self.state(), device, dtype)
        decoded = {name: skill_io.decode(value, name) for name, value in moved.items()}
        self.__dict__.clear()
        self.__dict__.update(decoded)
        return self


def _prepare_joint_states(joint_states: Tensor | Sequence[Tensor] | None, M: int, T: int) -> Tensor | None:
    """Joint states of ``M`` demonstrations resampled to ``T`` steps, ``(M, T, D)``, or None."""
    if joint_states is None:
        return None
    count = len(joint_states) if not isinstance(joint_states, Tensor) else joint_states.shape[0]
    if count != M:
        raise ValueError(f"joint_states must hold one trajectory per demonstration ({M}), got {count}")
    return demonstrations.resample_joint_states(joint_states, T)


def _check_anchors(anchors: Sequence[tuple[int, int]], T: int, terminal_steps: int) -> list[tuple[int, int]]:
    """The anchors ``(step, n)`` of :meth:`Skill.fit` as a list, checked against ``T`` steps and
    the terminal window (windows ``step - n + 1 .. step`` inside the horizon, disjoint)."""
    out, taken = [], torch.zeros(T, dtype=torch.bool)
    taken[T - terminal_steps :] = terminal_steps > 0
    for a in anchors:
        ok = isinstance(a, (tuple, list)) and len(a) == 2 and all(checks.is_int(v) for v in a)
        if not ok or not (0 <= a[0] < T and 1 <= a[1] <= a[0] + 1):
            raise ValueError(
                f"anchors must be pairs (step, n) of ints with 0 <= step < T = {T} and 1 <= n <= step + 1, got {a!r}"
            )
        window = slice(a[0] - a[1] + 1, a[0] + 1)
        if taken[window].any():
            raise ValueError(f"anchors: the window of {tuple(a)!r} overlaps another anchor's or the terminal steps")
        taken[window] = True
        out.append((int(a[0]), int(a[1])))
    return out


def _check_symmetry(symmetry: object, orientations: Tensor) -> Tensor:
    """``symmetry`` as a rotation ``(3, 3)`` of ``orientations``' dtype with ``S @ S = I``."""
    if orientations.dim() != 4:
        raise ValueError(
            f"symmetry needs rotation matrices (M, T, 3, 3) as orientations, got angles of shape {tuple(orientations.shape)}"
        )
    S = rotations.check_rotation("symmetry", symmetry).to(orientations)
    if S.shape != (3, 3):
        raise ValueError(f"symmetry must be one rotation of shape (3, 3), got {tuple(S.shape)}")
    if float((S @ S - torch.eye(3, dtype=S.dtype, device=S.device)).abs().max()) > rotations.ROTATION_TOLERANCE:
        raise ValueError("symmetry must be its own inverse (S @ S = I, e.g. a half turn about an axis)")
    return S


def _one_orientation(
    system: CoordinateSystem, x: Tensor, x_turned: Tensor, step: int, reference: int | None
) -> tuple[Tensor, Tensor, int]:
    """Per demonstration the taught points ``x (M, T, ambient)`` or the turned ``x_turned``,
    whichever is nearer at ``step`` the ``reference`` demonstration's (see :meth:`Skill.fit`'s
    ``symmetry``); None: the demonstration that the most stay nearest as taught (the first on a
    tie). Returns the points, which were turned ``(M,)`` and the reference."""
    key, key_turned = x[:, step], x_turned[:, step]  # (M, ambient)
    M = key.shape[0]
    pairs = (M, M, key.shape[-1])
    against = key[:, None].expand(pairs)  # [j, m]: demonstration m against reference j
    stays = system.manifold.dist(key[None].expand(pairs), against) <= system.manifold.dist(
        key_turned[None].expand(pairs), against
    )
    if reference is None:
        reference = int(stays.sum(1).argmax())  # argmax: the first of the largest counts
    keep = stays[reference]
    return torch.where(keep[:, None, None], x, x_turned), ~keep, reference


def _fit_with_floor(
    system: CoordinateSystem,
    x: Tensor,
    weights: Tensor,
    floor: tuple[float, float] | None,
    reg: float,
    names: Sequence[str],
) -> tuple[ManifoldGaussian, Tensor]:
    """Gaussians of samples ``x (..., N, ambient)`` weighted by ``weights (K, N)`` and the
    regularisation ``(K, dim, dim)`` added to their covariances: the physical floor at their
    means plus ``reg * I``. ``names`` (K,) name the Gaussians in errors."""
    d = system.manifold.dim
    P = reg * torch.eye(d, dtype=x.dtype, device=x.device).expand(weights.shape[0], d, d)
    if floor is None:
        if reg == 0:  # nothing but the demonstrations' spread makes the covariances invertible
            _check_spread(system, x, weights, names)
        return ManifoldGaussian.fit(system.manifold, x, weights, reg=P), P
    mean = system.manifold.mean(x, weights)  # the floor is stated at the mean
    P = P + physical_floor(system, mean, *floor)
    return ManifoldGaussian.fit(system.manifold, x, weights, reg=P, mean=mean), P


def _fit_key_state(
    system: CoordinateSystem,
    x: Tensor,
    positions: Tensor,
    floor: tuple[float, float] | None,
    reg: float,
    criterion: str,
    name: str,
) -> tuple[ManifoldGaussian, Tensor, Tensor]:
    """The Gaussian ``(1,)`` of the demonstrations' states ``x (M, ambient)`` at one step (with
    the floor), its regularisation ``(1, dim, dim)`` and its volume term ``(1,)`` (0 for
    ``"logdet"``) from the Cartesian ``positions (M, p)``; ``name`` names the step in errors."""
    gaussian, P = _fit_with_floor(system, x[None], x.new_ones(1, x.shape[0]), floor, reg, [name])
    volume = x.new_zeros(1)
    if criterion == "likelihood":
        volume = 2 * system.log_volume(positions).mean()[None]
    return gaussian, P, volume


def _check_spread(system: CoordinateSystem, x: Tensor, weights: Tensor, names: Sequence[str]) -> None:
    """Refuse samples ``x (..., N, ambient)`` whose covariance under some row ``k`` of ``weights
    (K, N)`` is singular in ``system``'s tangent coordinates (the covariance that
    :meth:`ManifoldGaussian.fit` computes), naming the system and ``names[k]``."""
    mean = system.manifold.mean(x, weights)
    r = system.manifold.log(x, mean[..., None, :], check=False)
    w = weights / weights.sum(-1, keepdim=True)
    cov = torch.einsum("...n,...ni,...nj->...ij", w, r, r)
    flat = torch.nonzero(torch.linalg.cholesky_ex(0.5 * (cov + cov.transpose(-1, -2))).info != 0).flatten()
    if len(flat):
        raise ValueError(
            f"the demonstrations have no spread in {system.name} coordinates at "
            f"{', '.join(names[k] for k in flat.tolist())}: they do not vary along every coordinate "
            "(identical demonstrations, or a pose held still), so their covariance is singular, and "
            "floor=None with reg = 0 leaves nothing to make it invertible; record more, varied "
            "demonstrations, or pass a floor=(length, angle) or a reg > 0"
        )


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


def _pose_log_density(part: PoseResidual, covs: Tensor, positions: Tensor, orientations: Tensor) -> Tensor:
    """Log-density ``(M, T)``, up to a constant shared by all systems, of object-frame poses
    ``(M, T, ...)`` under a system's per-step Gaussians (means ``part.means``, ``covs
    (T, dim, dim)``), as a density over the pose (position and rotation vector): the Gaussian's
    log-density of the residual plus ``log|det J|``, ``J`` the residual's derivative with respect
    to the pose (``1/2 log det(J J^T)``, which is it for the square ``J`` of every library system)."""
    f, J = part.twist_jacobian(positions, orientations)  # (M, T, dim), (M, T, dim, k)
    mahalanobis = torch.einsum("mti,tij,mtj->mt", f, spd_inverse(covs), f)
    return -0.5 * (mahalanobis + torch.logdet(covs)) + 0.5 * torch.logdet(J @ J.transpose(-1, -2))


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
