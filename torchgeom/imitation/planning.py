"""Plans of a :class:`~torchgeom.imitation.MultiModeSkill` for new starts and object poses, and
the one plan file format.

:func:`plan` solves every problem under every mode of the skill (one batched iLQR solve per
mode, each warm-started from the mode's demonstrations' joint motions) and keeps, per problem,
the plan of the lowest final cost among the solves that gave a plan (the first mode on a tie).
The costs compare: each is the same sum over the same steps of squared residuals in units of
its own mode's spread (a Mahalanobis distance, dimensionless) plus the same control effort, so
a plan as typical of its mode's demonstrations costs the same under any mode, and the lower
cost is the mode the start reaches more as its demonstrations do. (The Gaussians' normalisers
are left out: they would favour the mode whose demonstrations agree more, whatever the trial.)

A plan file (``.npz``, :func:`save_plans` / :func:`load_plans`) holds :data:`PLAN_FIELDS`; the
command line, the experiments and user code read and write the same files.
"""

from __future__ import annotations

import dataclasses
import math
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from torchgeom.control.ilqr import NO_PLAN, ilqr
from torchgeom.control.residuals import Robot
from torchgeom.imitation.multimode import MultiModeSkill
from torchgeom.imitation.options import SolverOptions, check_strategy
from torchgeom.rotations import rotation_yaw, yaw_rotation

__all__ = ["Plan", "plan", "save_plans", "load_plans", "PLAN_VERSION", "PLAN_FIELDS"]

PLAN_VERSION = 2
#: The plan file: ``B`` plans of ``T`` steps (float64 arrays unless stated).
PLAN_FIELDS = {
    "plan_version": "() int, 2",
    "trial": "(B,) int, the trial (or problem) index of each plan",
    "seed": "(B,) int, the simulator seed of each trial",
    "start": "(B, D) rad, the joint state each plan begins from",
    "states": "(B, T, D) rad, the planned states q_1 .. q_T (q[t + 1] = q[t] + dt u[t])",
    "commands": "(B, T, D) rad/s, joint velocities u_0 .. u_{T-1}",
    "gains": "(B, T, D, D) feedback gains K_t (du_t = K_t dq_t about the plan); absent if not computed",
    "close_step": "() int, the plan step after which the gripper closes",
    "dt": "() s per step",
    "status": "(B,) str, the solver's reason per plan (converged, max_iter, ...)",
    "cost": "(B,) the kept plan's cost",
    "iterations": "(B,) int, its Gauss-Newton iterations",
    "mode": "(B,) int, the mode whose plan was kept",
    "mode_costs": "(B, modes) every mode's cost (inf: that mode's solve gave no plan)",
    "warm_start": "(B,) int, the recording whose joint motion started the kept solve (-1: none)",
    "object_position": "(B, 3) m, the object frame in the robot base frame",
    "object_rotation": "(B, 3, 3) likewise",
    "object_yaw": "(B,) rad, the object's yaw where it stands upright (NaN where not)",
    "object_name": "() str",
    "strategy": "() str, selected | fusion | system:<i>",
}
_OPTIONAL = ("gains",)


@dataclass(eq=False)
class Plan:
    """``B`` plans of ``T`` steps of ``D`` joints, each the cheapest over the skill's modes.

    Attributes:
        start: ``(B, D)`` the joint state each plan begins from.
        states: ``(B, T, D)`` the planned states ``q_1 .. q_T``.
        commands: ``(B, T, D)`` the joint velocities ``u_0 .. u_{T-1}``.
        gains: ``(B, T, D, D)`` the feedback gains of the kept solve, or None.
        close_step: the plan step after which the gripper closes.
        dt: seconds per step.
        status: the solver's reason per plan (``"converged"``, ``"max_iter"``, ... ; one of
            :data:`~torchgeom.control.ilqr.NO_PLAN` where no mode gave a plan).
        cost, iterations, mode: ``(B,)`` of the kept plan; ``mode_costs (B, modes)`` every
            mode's (inf where its solve gave no plan).
        warm_start: ``(B,)`` the recording (an index among all the skill's demonstrations)
            whose joint motion started the kept solve, -1 without warm starts.
        object_position ``(B, 3)``, object_rotation ``(B, 3, 3)``: the object frames planned for;
            object_yaw ``(B,)`` their yaw where they stand upright, NaN elsewhere.
        object_name, strategy: what was planned.
    """

    start: Tensor
    states: Tensor
    commands: Tensor
    gains: Tensor | None
    close_step: int
    dt: float
    status: list[str]
    cost: Tensor
    iterations: Tensor
    mode: Tensor
    mode_costs: Tensor
    warm_start: Tensor
    object_position: Tensor
    object_rotation: Tensor
    object_yaw: Tensor
    object_name: str
    strategy: str

    def __len__(self) -> int:
        return int(self.start.shape[0])

    @property
    def planned(self) -> list[bool]:
        """Per plan, whether the solver gave one (its status is not a failure to plan)."""
        return [s not in NO_PLAN for s in self.status]

    def select(self, rows: Sequence[int]) -> Plan:
        """The plans ``rows`` only."""
        rows = list(rows)
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Tensor):
                value = value[rows]
            elif f.name == "status":
                value = [value[i] for i in rows]
            out[f.name] = value
        return Plan(**out)


def plan(
    skill: MultiModeSkill,
    robot: Robot,
    starts: Tensor | np.ndarray,
    object_position: Tensor | np.ndarray,
    object_rotation: Tensor | np.ndarray | None = None,
    *,
    object_yaw: Tensor | np.ndarray | None = None,
    options: SolverOptions = SolverOptions(),
) -> Plan:
    """Plan ``B`` problems under every mode of ``skill``, keeping the cheapest per problem.

    Args:
        skill: the skill (on the dtype and device of the solve; see :meth:`MultiModeSkill.to`).
        robot: kinematics whose end effector the skill moves (e.g. :class:`~torchgeom.Panda`),
            with ``joint_limits``.
        starts: ``(B, D)`` joint states the plans begin from.
        object_position: ``(B, 3)`` or ``(3,)`` the object frame's origin in the robot frame.
        object_rotation: ``(B, 3, 3)`` or ``(3, 3)`` its rotation; or give ``object_yaw``
            ``(B,)`` or ``()`` (an object upright on the table); default the identity.
        options: :class:`SolverOptions`.
    """
    if not isinstance(skill, MultiModeSkill):
        raise TypeError(f"skill must be a MultiModeSkill, got {type(skill).__name__}")
    if not isinstance(options, SolverOptions):
        raise TypeError(f"options must be a SolverOptions, got {type(options).__name__}")
    check_strategy(options.strategy, len(skill.systems))
    reference = skill.modes[0].references[0].means
    q0 = torch.as_tensor(
        starts, dtype=reference.dtype, device=reference.device
    )  # numbers straight to the skill's dtype
    D = skill.starts.shape[-1]
    if q0.dim() != 2 or q0.shape[0] < 1 or q0.shape[1] != D or not q0.isfinite().all():
        raise ValueError(
            f"starts must be finite (B >= 1, {D}) joint states (the skill's joints), got shape {tuple(q0.shape)}"
        )
    B = q0.shape[0]
    position, rotation, yaw = _object_poses(object_position, object_rotation, object_yaw, B, q0)
    if not options.track_from < skill.n_steps:
        raise ValueError(
            f"options.track_from must be below the skill's {skill.n_steps} steps, got {options.track_from}"
        )
    frame_position, frame_rotation = skill_frame_pose(skill, position, rotation)
    results = [_solve(mode, robot, q0, frame_position, frame_rotation, skill.dt, options) for mode in skill.modes]
    planned = [torch.tensor([r not in NO_PLAN for r in res.reason], device=q0.device) for res in results]
    cost = torch.stack([torch.where(ok, res.cost, torch.inf) for ok, res in zip(planned, results)])
    mode = cost.argmin(0)  # (B,): the first of equal costs (every mode without a plan: mode 0)
    rows = torch.arange(B, device=q0.device)

    def kept(field: str) -> Tensor:  # each problem's value from the mode it keeps
        return torch.stack([getattr(r, field) for r in results])[mode, rows]

    warm = torch.full((B,), -1, dtype=torch.long, device=q0.device)
    if options.warm_starts:  # the kept solve's start, as an index among all the recordings
        demos = [torch.tensor(d, device=q0.device) for d in skill.mode_demos]
        warm = torch.stack([demos[m][s] for m, s in zip(mode.tolist(), kept("warm_start").tolist())])
    return Plan(
        start=q0,
        states=kept("q"),
        commands=kept("u"),
        gains=kept("gains") if options.gains else None,
        close_step=skill.close_step,
        dt=skill.dt,
        status=[results[m].reason[i] for i, m in enumerate(mode.tolist())],
        cost=kept("cost"),
        iterations=kept("iterations"),
        mode=mode,
        mode_costs=cost.T,
        warm_start=warm,
        object_position=position,
        object_rotation=rotation,
        object_yaw=yaw,
        object_name=skill.object_name,
        strategy=options.strategy,
    )


def skill_frame_pose(skill: MultiModeSkill, position: Tensor, rotation: Tensor) -> tuple[Tensor, Tensor]:
    """The skill frame's pose ``(position (B, 3), rotation (B, 3, 3))`` in the robot frame, for
    object frames at ``position (B, 3)``, ``rotation (B, 3, 3)``."""
    origin, R = (x.to(position) for x in skill.frame)
    return position + rotation @ origin, rotation @ R


def mode_residual(skill, robot: Robot, position: Tensor, rotation: Tensor, options: SolverOptions):
    """``(residual, precision)`` of one mode's skill (a :class:`~torchgeom.skill.Skill`) for the
    skill frames at ``position (B, 3)``, ``rotation (B, 3, 3)``, as ``options`` plan it."""
    fade = options.fusion_fade if options.strategy == "fusion" else None  # single systems: no fade
    return skill.residual(robot, options.strategy, position, rotation, fade=fade, pool=options.fusion_pool)


def _solve(skill, robot: Robot, q0: Tensor, position: Tensor, rotation: Tensor, dt: float, options: SolverOptions):
    """One batched iLQR solve of every problem under one mode's skill."""
    residual, precision = mode_residual(skill, robot, position, rotation, options)
    warm = skill.warm_start(q0, dt) if options.warm_starts else None
    return ilqr(
        residual,
        q0,
        skill.n_steps,
        dt,
        options.control_weight,
        precision,
        track_from=options.track_from,
        joint_limits=robot.joint_limits,
        u_init=warm,
        max_iter=options.max_iter,
        compute_gains=options.gains,
    )


def _object_poses(position: Any, rotation: Any, yaw: Any, B: int, like: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Object positions ``(B, 3)``, rotations ``(B, 3, 3)`` and yaws ``(B,)`` (NaN where the
    rotation is not about z) from the caller's poses, broadcast over the ``B`` problems."""
    if rotation is not None and yaw is not None:
        raise ValueError("give object_rotation or object_yaw, not both")
    position = torch.as_tensor(position, dtype=like.dtype, device=like.device)
    if position.shape not in ((3,), (B, 3)) or not position.isfinite().all():
        raise ValueError(f"object_position must be finite, (3,) or ({B}, 3), got shape {tuple(position.shape)}")
    if yaw is not None:
        yaw = torch.as_tensor(yaw, dtype=like.dtype, device=like.device)
        if yaw.shape not in ((), (B,)) or not yaw.isfinite().all():
            raise ValueError(f"object_yaw must be finite, () or ({B},), got shape {tuple(yaw.shape)}")
        yaw = yaw.expand(B)
        rotation = yaw_rotation(yaw)
    else:
        rotation = (
            torch.eye(3).to(like)
            if rotation is None
            else torch.as_tensor(rotation, dtype=like.dtype, device=like.device)
        )
        if rotation.shape not in ((3, 3), (B, 3, 3)) or not rotation.isfinite().all():
            raise ValueError(
                f"object_rotation must be finite, (3, 3) or ({B}, 3, 3), got shape {tuple(rotation.shape)}"
            )
        rotation = rotation.expand(B, 3, 3)
        yaw = rotation_yaw(rotation)
    return position.expand(B, 3), rotation, yaw


# -- files -------------------------------------------------------------------------------------
def _arrays(p: Plan, trials: np.ndarray, seeds: np.ndarray) -> dict[str, np.ndarray]:
    numpy = lambda t: t.detach().cpu().numpy()  # noqa: E731
    data = {
        "plan_version": np.array(PLAN_VERSION),
        "trial": np.asarray(trials, dtype=np.int64),
        "seed": np.asarray(seeds, dtype=np.int64),
        "start": numpy(p.start.double()),
        "states": numpy(p.states.double()),
        "commands": numpy(p.commands.double()),
        "close_step": np.array(p.close_step),
        "dt": np.array(p.dt),
        "status": np.array(p.status),
        "cost": numpy(p.cost.double()),
        "iterations": numpy(p.iterations),
        "mode": numpy(p.mode),
        "mode_costs": numpy(p.mode_costs.double()),
        "warm_start": numpy(p.warm_start),
        "object_position": numpy(p.object_position.double()),
        "object_rotation": numpy(p.object_rotation.double()),
        "object_yaw": numpy(p.object_yaw.double()),
        "object_name": np.array(p.object_name),
        "strategy": np.array(p.strategy),
    }
    if p.gains is not None:
        data["gains"] = numpy(p.gains.double())
    return data


#: Per-plan fields (a leading ``B``): concatenated when trials are added to a file.
_ROWS = (
    "trial",
    "seed",
    "start",
    "states",
    "commands",
    "gains",
    "status",
    "cost",
    "iterations",
    "mode",
    "mode_costs",
    "warm_start",
    "object_position",
    "object_rotation",
    "object_yaw",
)


def save_plans(
    path: str | os.PathLike,
    plans: Plan,
    trials: Sequence[int] | None = None,
    seeds: Sequence[int] | None = None,
    *,
    add: bool = False,
) -> Path:
    """Write ``plans`` to the plan file ``path`` (atomically). ``trials``: each plan's trial
    index, distinct (default ``0..B-1``); ``seeds``: each trial's simulator seed (default its
    trial index). ``add``: keep the plans the file holds, a trial already there replaced (a
    sweep adds each batch of trials as it is planned); they must be plans alike (the same
    steps, joints, modes, close step, time step, object and strategy). Default: replace the file."""
    path = Path(path)
    trials = np.arange(len(plans)) if trials is None else np.asarray(trials)
    seeds = trials if seeds is None else np.asarray(seeds)
    if (
        trials.shape != (len(plans),)
        or seeds.shape != (len(plans),)
        or trials.dtype.kind not in "iu"
        or seeds.dtype.kind not in "iu"
    ):
        raise ValueError(
            f"trials and seeds must hold one integer per plan ({len(plans)}), got {trials.shape} and {seeds.shape}"
        )
    if len(np.unique(trials)) != len(trials):
        raise ValueError(f"trials must be distinct, got {trials.tolist()}")
    new = _arrays(plans, trials, seeds)
    if add and path.exists():
        old = _read(path)
        for k in ("close_step", "dt", "object_name", "strategy"):
            if not np.array_equal(old[k], new[k]):
                raise ValueError(
                    f"{path}: holds plans of another {k} ({old[k]!r}, adding {new[k]!r}); write them to another file"
                )
        for k in ("states", "gains", "mode_costs"):  # steps and joints; gains or none; modes
            if (k in old) != (k in new) or (k in old and old[k].shape[1:] != new[k].shape[1:]):
                shapes = [x[k].shape[1:] if k in x else None for x in (old, new)]
                raise ValueError(
                    f"{path}: holds {k} of shape (B, ...) {shapes[0]}, adding {shapes[1]}; write them to another file"
                )
        keep = ~np.isin(old["trial"], new["trial"])
        new = {k: np.concatenate((old[k][keep], v)) if k in _ROWS else v for k, v in new.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, **new)
    os.replace(tmp, path)
    return path


def _read(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ValueError(f"{path}: no such plan file") from None
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path}: not a readable .npz plan file ({err})") from None
    version = out.get("plan_version")
    if version is None or version.shape != () or int(version) != PLAN_VERSION:
        raise ValueError(
            f"{path}: plan_version is {None if version is None else version.tolist()!r}; this torchgeom "
            f"reads version {PLAN_VERSION}: plan again (`python -m torchgeom plan`)"
        )
    missing = [k for k in PLAN_FIELDS if k not in out and k not in _OPTIONAL]
    if missing:
        raise ValueError(f"{path}: missing field {missing[0]!r} ({PLAN_FIELDS[missing[0]]})")
    return out


def load_plans(path: str | os.PathLike, trials: Sequence[int] | None = None) -> tuple[Plan, np.ndarray, np.ndarray]:
    """The plans of the plan file ``path`` (those of ``trials`` only, in that order, where
    given), their trial indices ``(B,)`` and seeds ``(B,)``; ``ValueError`` naming the file and
    the field where it is malformed."""
    path = Path(path)
    data = _read(path)
    B = data["trial"].shape[0]
    if B < 1:
        raise ValueError(f"{path}: holds no plan")
    D = data["start"].shape[-1]
    T = data["states"].shape[1] if data["states"].ndim == 3 else -1
    layouts = {
        "start": (B, D),
        "states": (B, T, D),
        "commands": (B, T, D),
        "gains": (B, T, D, D),
        "seed": (B,),
        "status": (B,),
        "cost": (B,),
        "iterations": (B,),
        "mode": (B,),
        "warm_start": (B,),
        "object_position": (B, 3),
        "object_rotation": (B, 3, 3),
        "object_yaw": (B,),
        "close_step": (),
        "dt": (),
        "object_name": (),
        "strategy": (),
    }
    for name, shape in layouts.items():
        if name in data and data[name].shape != shape:
            raise ValueError(f"{path}: {name} has shape {data[name].shape}, expected {shape} ({PLAN_FIELDS[name]})")
    if T < 1:
        raise ValueError(f"{path}: states must hold at least one step, got shape {data['states'].shape}")
    for name in ("status", "object_name", "strategy"):
        if data[name].dtype.kind != "U":
            raise ValueError(f"{path}: {name} must hold strings, got {data[name].dtype} ({PLAN_FIELDS[name]})")
    if data["mode_costs"].ndim != 2 or data["mode_costs"].shape[0] != B:
        raise ValueError(f"{path}: mode_costs has shape {data['mode_costs'].shape}, expected ({B}, modes)")
    for name in ("start", "states", "commands", "gains", "object_position", "object_rotation"):
        if name in data and not np.isfinite(data[name]).all():
            raise ValueError(f"{path}: {name} holds NaN/inf")
    close, dt = int(data["close_step"]), float(data["dt"])
    if not 0 <= close < T:
        raise ValueError(f"{path}: close_step is {close}, expected a step in [0, {T})")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"{path}: dt is {dt}, expected a positive number of seconds")
    rows = np.arange(B)
    if trials is not None:
        if not len(trials):
            raise ValueError(f"trials: give at least one trial of {path}, or None for all")
        where = {int(t): i for i, t in enumerate(data["trial"])}
        absent = [t for t in trials if int(t) not in where]
        if absent:
            raise ValueError(f"{path}: no trial {absent[0]} (it holds {sorted(where)[:5]}...)")
        rows = np.array([where[int(t)] for t in trials], dtype=np.int64)
    tensor = lambda k: torch.from_numpy(data[k][rows])  # noqa: E731
    plans = Plan(
        start=tensor("start"),
        states=tensor("states"),
        commands=tensor("commands"),
        gains=tensor("gains") if "gains" in data else None,
        close_step=close,
        dt=dt,
        status=[str(s) for s in data["status"][rows]],
        cost=tensor("cost"),
        iterations=tensor("iterations"),
        mode=tensor("mode"),
        mode_costs=tensor("mode_costs"),
        warm_start=tensor("warm_start"),
        object_position=tensor("object_position"),
        object_rotation=tensor("object_rotation"),
        object_yaw=tensor("object_yaw"),
        object_name=str(data["object_name"]),
        strategy=str(data["strategy"]),
    )
    return plans, data["trial"][rows], data["seed"][rows]
