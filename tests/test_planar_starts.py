"""The planar experiments' multi-start commands: the same starts for every trial."""

import torch

from experiments import planar, planar_box_opening
from torchgeom import Skill, systems_2d

F64 = torch.float64


def test_start_commands_are_zero_then_lines_shared_by_every_trial(generator):
    q0 = torch.randn(3, 3, dtype=F64, generator=generator)
    u = planar.start_commands(q0, 60, 0.1, 4)
    assert u.shape == (3, 5, 60, 3)
    assert torch.equal(u[:, 0], torch.zeros(3, 60, 3, dtype=F64))
    assert torch.equal(u[0], u[2])  # independent of the trial
    end = q0[:, None] + 0.1 * u[:, 1:].sum(2)  # constant velocity over the horizon
    theta = end - q0[:, None]
    assert (theta.abs() <= 1.0).all() and (theta.std(1) > 0.1).all()
    torch.testing.assert_close(u[:, 1:, 0], u[:, 1:, -1], rtol=0, atol=0)


def test_a_trials_plan_does_not_depend_on_its_batch():
    scale = planar.SCALES["paper"]
    task = planar_box_opening.make_task(scale, 0)
    skill = Skill.fit(task.positions, task.angles, systems_2d(), task.n_phases)
    args = planar.arguments("", "unused").parse_args(["--starts", "3", "--max-iter", "5"])
    q0, pos, ang = planar.trial_setups(task, 0, 3)
    arm = scale.arm()
    together = planar.solve(skill, arm, "M2", q0, pos, ang, args)
    alone = planar.solve(skill, arm, "M2", q0[2:], pos[2:], ang[2:], args)
    torch.testing.assert_close(alone.q[0], together.q[2], rtol=0, atol=1e-12)
    assert alone.start[0] == together.start[2]
