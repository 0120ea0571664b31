"""The minimal intervention principle on the chips can's plans: how strongly the plan's feedback
corrects the hand radially, azimuthally and vertically in the can's cylindrical frame.

For trials drawn as in Table I (starts from the demonstrations' start Gaussian, the can at its
nominal pose), plans the ``selected`` method with gains and, at every step ``t``, takes the hand
stiffness ``S_t = -J_p K_t J^+ [I; 0]`` (1/s, :func:`torchgeom.control.hand_stiffness`) at the
planned state ``q*_t`` along the radial, azimuthal and vertical directions of the can's axis at
the planned hand position (:func:`torchgeom.control.cylindrical_directions`). Prints the medians
over trials and steps, per mode and per selected coordinate system (contiguous runs of steps),
and over the last ten steps before the closing.

    python -m scripts.minimal_intervention --out runs/minimal_intervention --trials 10
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from experiments.panda import teach_or_load
from torchgeom.control import cylindrical_directions, directional_stiffness, hand_stiffness
from torchgeom.imitation import MultiModeSkill, SkillOptions, TrialOptions, plan
from torchgeom.imitation.multimode import system_names
from torchgeom.robots import Panda
from torchgeom.sim import load_object
from torchgeom.trials.setups import draw_setups

DIRECTIONS = ("radial", "azimuthal", "vertical")


def stiffness_along_cylinder(plans, skill: MultiModeSkill, robot: Panda) -> torch.Tensor:
    """``(B, T, 3)`` the stiffness ``d^T S_t d`` (1/s) of every plan and step along the can's radial,
    azimuthal and vertical directions at the planned hand position."""
    planned = torch.cat((plans.start[:, None], plans.states[:, :-1]), 1)  # q*_t, the state K_t acts on
    hand, _, J = robot.fk_jacobian(planned)
    origin, R = (x.to(planned) for x in skill.frame)
    centre = plans.object_position + plans.object_rotation @ origin  # the cylinder's frame, as plan() builds it
    frame = plans.object_rotation @ R
    T = planned.shape[1]
    directions = cylindrical_directions(hand, centre[:, None].expand(-1, T, 3), frame[:, None].expand(-1, T, 3, 3))
    return directional_stiffness(hand_stiffness(plans.gains, J), directions)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/minimal_intervention"))
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    spec = load_object("chips_can")
    recordings, _ = teach_or_load(spec, args.out / "demos", args.seed)
    skill = MultiModeSkill.fit(recordings, SkillOptions(), spec.skill_frame())
    robot = Panda()
    limits = tuple(x.numpy() for x in robot.joint_limits)
    setups = draw_setups(
        spec.name, skill.starts, spec.position, spec.yaw, args.seed, range(args.trials), TrialOptions(), limits
    )
    plans = plan(skill, robot, setups.starts, setups.object_positions, object_yaw=setups.object_yaws)
    stiffness = stiffness_along_cylinder(plans, skill, robot)
    names = system_names(skill.systems)
    print(f"chips can, {args.trials} trials (seed {args.seed}), selected; median d^T S d in 1/s (x dt = per step)")
    print(f"{'mode':>4} {'steps':>9} {'system':>12} {'trials':>6} " + " ".join(f"{d:>10}" for d in DIRECTIONS))
    for m, mode in enumerate(skill.modes):
        rows = (plans.mode == m).nonzero().flatten()
        if len(rows) == 0:
            continue
        selected = mode.selected.tolist()
        start = 0
        for t in range(1, len(selected) + 1):  # contiguous runs of one selected system
            if t == len(selected) or selected[t] != selected[start]:
                values = stiffness[rows, start:t].reshape(-1, 3).median(0).values
                print(
                    f"{m:>4} {f'{start}-{t - 1}':>9} {names[selected[start]]:>12} {len(rows):>6} "
                    + " ".join(f"{float(v):>10.3f}" for v in values)
                )
                start = t
        close = skill.close_step
        values = stiffness[rows, close - 10 : close].reshape(-1, 3).median(0).values
        print(
            f"{m:>4} {f'{close - 10}-{close - 1}':>9} {'pre-close':>12} {len(rows):>6} "
            + " ".join(f"{float(v):>10.3f}" for v in values)
        )


if __name__ == "__main__":
    main()
