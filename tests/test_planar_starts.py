"""The planar experiments' multi-start commands: the same starts for every trial."""

import pytest
import torch

from experiments import planar, planar_box_opening, planar_grasp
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
    arm = scale.arm()
    skill = Skill.fit(task.positions, task.angles, systems_2d(), task.n_phases, joint_states=planar.teach(arm, task))
    args = planar.arguments("", "unused").parse_args(["--line-starts", "3", "--max-iter", "5"])
    q0, pos, ang = planar.trial_setups(task, 0, 3)
    together = planar.solve(
        skill, arm, "M2", q0, pos, ang, args, planar.initial_commands(skill, arm, task, q0, pos, ang, args)
    )
    starts = planar.initial_commands(skill, arm, task, q0[2:], pos[2:], ang[2:], args)  # the taught IK alone too
    alone = planar.solve(skill, arm, "M2", q0[2:], pos[2:], ang[2:], args, starts)
    torch.testing.assert_close(alone.q[0], together.q[2], rtol=0, atol=1e-12)
    assert alone.warm_start[0] == together.warm_start[2]


def test_the_teachers_joint_states_follow_the_demonstrations_at_the_demo_pose():
    """Forward kinematics of the taught joint states, carried into the object frame by scipy's
    rotation (an independent transform), gives back every demonstration."""
    from scipy.spatial.transform import Rotation

    scale = planar.SCALES["paper"]
    arm = scale.arm()
    for module in (planar_grasp, planar_box_opening):
        task = module.make_task(scale, 1)
        task.demo_pose = (
            task.demo_pose[0] + torch.tensor([0.1, -0.2], dtype=F64),
            torch.tensor(0.2, dtype=F64),
        )  # turned
        joints = planar.teach(arm, task)
        assert joints.shape == (*task.angles.shape, 3)
        position, angle = arm.fk(joints)
        local = (
            Rotation.from_euler("z", -0.2)
            .apply(
                torch.cat((position - task.demo_pose[0], torch.zeros(*position.shape[:-1], 1, dtype=F64)), -1)
                .reshape(-1, 3)
                .numpy()
            )[:, :2]
            .reshape(position.shape)
        )
        torch.testing.assert_close(torch.from_numpy(local), task.positions, rtol=0, atol=1e-3)
        torch.testing.assert_close(planar.wrap(angle - 0.2 - task.angles), torch.zeros_like(angle), rtol=0, atol=1e-2)
        assert (joints.diff(dim=1).abs() < torch.pi / 2).all()  # one branch along the path, no jumps


def test_trial_starts_are_never_a_demonstrations_start():
    g = planar.trial_generator(0, 0)
    first = planar.initial_state(g)
    again = planar.initial_state(planar.trial_generator(0, 0), avoid=torch.stack((first + 2 * torch.pi, first + 1.0)))
    assert (planar.wrap(again - first).abs().max() >= planar.MIN_START_DISTANCE) and not torch.equal(again, first)
    torch.testing.assert_close(planar.initial_state(planar.trial_generator(0, 0), avoid=first[None] + 1.0), first)


def test_every_trial_starts_from_zero_lines_and_each_demonstration():
    scale = planar.SCALES["paper"]
    task = planar_grasp.make_task(scale, 0)
    arm = scale.arm()
    skill = Skill.fit(task.positions, task.angles, systems_2d(), task.n_phases, joint_states=planar.teach(arm, task))
    q0, pos, ang = planar.trial_setups(task, 0, 2)
    parse = planar.arguments("", "unused").parse_args

    def starts(*argv):
        return planar.initial_commands(skill, arm, task, q0, pos, ang, parse(list(argv)))

    u = starts("--line-starts", "2")
    assert u.shape == (2, 1 + 2 + 6, 60, 3)
    torch.testing.assert_close(u[:, :3], planar.start_commands(q0, 60, 0.1, 2), rtol=0, atol=0)
    taught = planar.taught_commands(arm, task, skill.joint_states, q0, pos, ang, 0.1, 10)
    torch.testing.assert_close(u[:, 3:], taught, rtol=0, atol=0)
    replay = starts("--warm-starts", "demos")
    assert replay.shape == (2, 1 + 6, 60, 3)
    torch.testing.assert_close(replay[:, 1:], skill.warm_start(q0, 0.1), rtol=0, atol=0)
    # The replay starts at the trial's start and ends at the demonstration's final state.
    end = q0[:, None] + 0.1 * replay[:, 1:].sum(2)
    torch.testing.assert_close(end, skill.joint_states[:, -1].expand(2, 6, 3), rtol=0, atol=1e-9)
    assert starts("--warm-starts", "none") is None
    assert starts("--warm-starts", "none", "--line-starts", "1").shape == (2, 2, 60, 3)


def test_the_taught_start_shows_each_demonstration_at_the_trials_turned_object():
    """From step ``start`` on, the taught start's states put the hand on the demonstration's
    object-frame poses around the trial's object, moved and turned (carried back by scipy's
    rotation, an independent transform); before, the joints move on a straight line from the
    trial's start; the commands integrate to those states."""
    from scipy.spatial.transform import Rotation

    scale = planar.SCALES["paper"]
    arm = scale.arm()
    for module in (planar_grasp, planar_box_opening):
        task = module.make_task(scale, 2)
        joints = planar.teach(arm, task)
        q0 = torch.tensor([[0.3, -1.2, 0.8], [2.9, 1.1, -1.4]], dtype=F64)
        # Moved and turned within both tasks' trial ranges, where every demonstration stays in reach.
        # (Turned further, some grasp approaches leave the arm's reach: the start is then best effort.)
        pos = task.demo_pose[0] + torch.tensor([[0.15, -0.1], [-0.15, -0.1]], dtype=F64)
        ang = torch.tensor([-0.25, 0.25], dtype=F64)
        start, dt = 10, 0.1
        u = planar.taught_commands(arm, task, joints, q0, pos, ang, dt, start)
        M, T = task.angles.shape
        assert u.shape == (2, M, T, 3)
        states = q0[:, None, None] + dt * u.cumsum(2)
        for b in range(2):
            position, angle = arm.fk(states[b, :, start:])
            local = (
                Rotation.from_euler("z", -ang[b].item())
                .apply(
                    torch.cat((position - pos[b], torch.zeros(*position.shape[:-1], 1, dtype=F64)), -1)
                    .reshape(-1, 3)
                    .numpy()
                )[:, :2]
                .reshape(position.shape)
            )
            torch.testing.assert_close(torch.from_numpy(local), task.positions[:, start:], rtol=0, atol=1e-3)
            heading = planar.wrap(angle - ang[b] - task.angles[:, start:])
            torch.testing.assert_close(heading, torch.zeros_like(heading), rtol=0, atol=1e-2)
        line = states[:, :, : start + 1] - q0[:, None, None]  # the transit: equal joint steps towards the path
        torch.testing.assert_close(line, line[:, :, -1:] * torch.arange(1, start + 2, dtype=F64)[:, None] / (start + 1))
        assert (states[:, :, start:].diff(dim=2).abs() < torch.pi / 2).all()  # the teacher's branch, no jumps


def test_the_box_holds_the_handle_while_the_gripper_closes_by_default():
    anchor = planar_box_opening.HANDLE_ANCHOR
    # The demonstration reaches the handle (the closed lid's edge) at the anchor's step.
    task = planar_box_opening.make_task(planar.SCALES["metre"], 0)
    torch.testing.assert_close(task.positions[0, anchor[0]], torch.tensor([0.25, 0.0], dtype=F64), rtol=0, atol=0.01)
    assert anchor[1] == planar_box_opening.GRASP_STEPS + 1
    args = planar_box_opening.parse([])
    assert planar.anchors(args) == [anchor] and args.anchor_cov == "key"
    assert args.line_starts == 0 and args.warm_starts == "taught"  # the starts of every planar task
    assert planar.anchors(planar_box_opening.parse(["--no-anchor"])) == []
    assert planar.anchors(planar_box_opening.parse(["--anchor", "30", "2"])) == [(30, 2)]
    assert planar.anchors(planar.arguments("", "unused").parse_args([])) == []  # the grasp: none


def test_a_far_side_box_start_is_a_local_minimum_of_the_old_starts_not_a_cheaper_winding():
    """Trial 0 of seed 0 starts with the hand on the base's side of the hinge (polar angle about
    -175 degrees). From the zero commands, 8 lines and the replay its best plan swings the lid
    round the hinge; from the taught start the same cost is at least 10 times lower and the lid
    opens: the winding was a local minimum, not the cheaper plan."""
    scale = planar.SCALES["paper"]
    arm = scale.arm()
    task = planar_box_opening.make_task(scale, 0)
    joints = planar.teach(arm, task)
    args = planar_box_opening.parse([])
    with pytest.warns(UserWarning):  # one demonstration
        skill = Skill.fit(
            task.positions,
            task.angles,
            systems_2d(),
            task.n_phases,
            anchors=planar.anchors(args),
            anchor_cov=args.anchor_cov,
            joint_states=joints,
        )
    q0, pos, ang = (x[:1] for x in planar.trial_setups(task, 0, 1, avoid=joints[:, 0]))
    hand, _ = planar.object_frame(*arm.fk(q0[0]), pos[0], ang[0])
    assert torch.atan2(hand[1], hand[0]) < -0.9 * torch.pi
    plans = {}
    for name, argv in (("old", ["--line-starts", "8", "--warm-starts", "demos"]), ("taught", [])):
        a = planar_box_opening.parse(argv)
        result = planar.solve(
            skill, arm, "M2", q0, pos, ang, a, planar.initial_commands(skill, arm, task, q0, pos, ang, a)
        )
        plans[name] = result.cost[0].item(), planar.score_plan(task, arm, q0[0], result.q[0], pos[0], ang[0])
    assert not plans["old"][1]["success"] and plans["taught"][1]["success"]
    assert plans["taught"][0] < plans["old"][0] / 10
