"""The planar experiments' scorers on hand-made trajectories that must pass and must fail.

Trajectories are written in the object frame and carried to the robot frame by scipy's
``Rotation`` (an independent computation of the object transform), for translated and rotated
objects, so a scorer that reads the object frame wrongly (R instead of R^T, the angle's sign)
fails here.
"""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from experiments import planar, planar_box_opening, planar_grasp
from experiments.planar_box_opening import BoxScorer
from experiments.planar_grasp import GraspScorer

F64 = torch.float64
OBJECTS = [((0.0, 0.0), 0.0), ((0.3, 3.1), 0.0), ((-0.4, 2.6), 0.5), ((1.2, 0.9), -2.4)]


def to_robot(position: np.ndarray, angle: np.ndarray, object_position, object_angle):
    """Object-frame poses ``(T, 2)``, ``(T,)`` in the robot frame."""
    rotation = Rotation.from_euler("z", object_angle)
    world = rotation.apply(np.c_[position, np.zeros(len(position))])[:, :2] + np.asarray(object_position)
    return torch.tensor(world, dtype=F64), torch.tensor(angle + object_angle, dtype=F64)


def call(scorer, position: torch.Tensor, angle: torch.Tensor, object_position, object_angle, substeps: int = 1) -> dict:
    """``scorer`` on robot-frame poses ``(T, 2)``, ``(T,)`` at the steps, the hand resting at its
    first pose before the first step (a motion of ``1 + T`` samples, one per step)."""
    position, angle = torch.cat((position[:1], position)), torch.cat((angle[:1], angle))
    return scorer(
        position, angle, torch.as_tensor(object_position, dtype=F64), torch.as_tensor(object_angle, dtype=F64), substeps
    )


def grasp_score(scorer, along, lateral, pointing=0.0, direction=-2.0, obj=OBJECTS[0]):
    """Score a 5-step approach ending with the object's centre at ``(along, lateral)`` in the
    gripper's frame, the gripper coming from polar angle ``direction`` and turned by ``pointing``."""
    heading = direction + math.pi + pointing
    axis = np.array([math.cos(heading), math.sin(heading)])
    normal = np.array([-axis[1], axis[0]])
    end = -(along * axis + lateral * normal)  # the end effector, object at the origin
    start = end - 2 * scorer.standoff * axis
    path = np.linspace(start, end, 5)
    return call(scorer, *to_robot(path, np.full(5, heading), *obj), obj[0], obj[1])


@pytest.mark.parametrize("obj", OBJECTS)
@pytest.mark.parametrize("unit", [1.0, 4.0])
def test_grasp_scorer_passes_inside_the_capture_range_and_fails_outside(obj, unit):
    s = GraspScorer.at(unit)
    inside, outside = 0.95, 1.05
    for direction in (-2.8, -1.6, -0.4):
        result = grasp_score(s, s.standoff, 0.0, direction=direction, obj=obj)
        assert result["success"] and abs(result["along_error"]) < 1e-12 and abs(result["lateral_error"]) < 1e-12
        for along, lateral, ok in [
            (s.standoff + inside * s.along_tol, 0.0, True),
            (s.standoff - inside * s.along_tol, inside * s.lateral_tol, True),
            (s.standoff, -inside * s.lateral_tol, True),
            (s.standoff + outside * s.along_tol, 0.0, False),
            (s.standoff - outside * s.along_tol, 0.0, False),
            (s.standoff, outside * s.lateral_tol, False),
            (s.standoff, -outside * s.lateral_tol, False),
        ]:
            result = grasp_score(s, along, lateral, direction=direction, obj=obj)
            assert result["success"] is ok, (along, lateral, direction, result)
            assert result["along_error"] == pytest.approx(along - s.standoff, abs=1e-9)
            assert result["lateral_error"] == pytest.approx(lateral, abs=1e-9)


@pytest.mark.parametrize("obj", OBJECTS)
def test_grasp_scorer_fails_a_gripper_not_pointing_at_the_object(obj):
    s = GraspScorer.at(4.0)
    # At the stand-off the right distance but turned: the object leaves the opening sideways.
    limit = math.asin(s.lateral_tol / s.standoff)
    heading_ok = grasp_score(s, s.standoff * math.cos(0.9 * limit), s.standoff * math.sin(0.9 * limit), obj=obj)
    turned = grasp_score(s, s.standoff * math.cos(1.2 * limit), s.standoff * math.sin(1.2 * limit), obj=obj)
    backwards = grasp_score(s, -s.standoff, 0.0, obj=obj)  # the object behind the gripper
    assert heading_ok["success"] and not turned["success"] and not backwards["success"]


def test_grasp_scorer_reads_only_the_last_step():
    s = GraspScorer.at(1.0)
    good = grasp_score(s, s.standoff, 0.0)
    assert good["success"]
    # Move the object: the same robot-frame path now ends 3 tolerances away.
    path, heading = to_robot(np.array([[0.0, -1.0], [0.0, -s.standoff]]), np.full(2, math.pi / 2), (0.0, 0.0), 0.0)
    moved = call(s, path, heading, [0.0, 3 * s.along_tol], 0.0)
    assert moved["success"] is False and moved["along_error"] == pytest.approx(3 * s.along_tol)


def test_scorer_constants_follow_the_task_and_scale():
    g1, g4 = GraspScorer.at(1.0), GraspScorer.at(4.0)
    assert (g1.standoff, g1.along_tol, g1.lateral_tol) == pytest.approx((0.15, 0.02, 0.015))
    assert (g4.standoff, g4.along_tol, g4.lateral_tol) == pytest.approx((0.6, 0.08, 0.06))
    b1, b4 = BoxScorer.at(1.0), BoxScorer.at(4.0)
    assert (b1.lid, b1.radius_tol, b4.lid, b4.radius_tol) == pytest.approx((0.25, 0.02, 1.0, 0.08))
    assert b1.held_from == b4.held_from == planar_box_opening.N_REACH + planar_box_opening.GRASP_STEPS
    assert b1.open_angle == pytest.approx(math.radians(100)) and b1.angle_tol == pytest.approx(math.radians(10))
    # Half the grasp task's 8 cm opening along the lid's 25 cm arc, the same angle at both scales.
    assert b1.capture_tol == b4.capture_tol == pytest.approx(0.04 / 0.25)


def lid_path(
    scorer: BoxScorer,
    radius_offset: float = 0.0,
    final_angle: float | None = None,
    chord: bool = False,
    via: float = 0.0,
):
    """A 60-step box opening in the object frame: reach to the handle, open along the arc (or the
    chord), hold; ``radius_offset`` added to the radius over the opening and hold; ``via`` an
    angle the opening passes through (halfway) on its way to the final angle."""
    T, n = planar_box_opening.N_STEPS, planar_box_opening.N_REACH
    final = scorer.open_angle if final_angle is None else final_angle
    s = np.linspace(0, 1, n)[:, None]
    reach = (1 - s) * np.array([1.8 * scorer.lid, 0.6 * scorer.lid]) + s * np.array([scorer.lid, 0.0])
    h = n // 2
    opening = np.r_[np.linspace(0, via, h + 1)[1:], np.linspace(via, final, n - h + 1)[1:]]
    phi = np.r_[opening, np.full(T - 2 * n, final)]
    if chord:  # straight from the handle to the open position, as a Cartesian-only skill may do
        a = np.linspace(0, 1, n + 1)[1:, None]
        edge, opened = np.array([scorer.lid, 0.0]), scorer.lid * np.array([math.cos(final), math.sin(final)])
        opening = (1 - a) * edge + a * opened
        hold = np.repeat(opened[None], T - 2 * n, 0)
        rest = np.r_[opening, hold]
    else:
        rest = (scorer.lid + radius_offset) * np.c_[np.cos(phi), np.sin(phi)]
    return np.r_[reach, rest], np.r_[np.full(n, math.pi / 2), phi + math.pi / 2]


@pytest.mark.parametrize("obj", OBJECTS)
@pytest.mark.parametrize("unit", [1.0, 4.0])
def test_box_scorer_passes_on_the_arc_and_fails_off_it(obj, unit):
    s = BoxScorer.at(unit)
    pose = (torch.tensor(obj[0], dtype=F64), torch.tensor(obj[1], dtype=F64))

    def score(**kw):
        return call(s, *to_robot(*lid_path(s, **kw), *obj), *pose)

    exact = score()
    assert exact["success"] and exact["max_radius_error"] < 1e-9
    assert exact["final_angle_deg"] == pytest.approx(100.0)
    assert score(radius_offset=0.95 * s.radius_tol)["success"]
    assert score(radius_offset=-0.95 * s.radius_tol)["success"]
    assert not score(radius_offset=1.05 * s.radius_tol)["success"]
    assert not score(radius_offset=-1.05 * s.radius_tol)["success"]
    assert score(final_angle=s.open_angle + 0.9 * s.angle_tol)["success"]
    assert not score(final_angle=s.open_angle - 1.1 * s.angle_tol)["success"]
    assert not score(final_angle=s.open_angle + 1.1 * s.angle_tol)["success"]
    chord = score(chord=True)  # cuts inside the arc: the handle slips out
    assert not chord["success"] and chord["max_radius_error"] > s.radius_tol
    # On the arc all along, but round the hinge the other way first: the lid would go through the box.
    backwards = score(via=-math.radians(120))
    assert backwards["max_radius_error"] < 1e-9 and not backwards["success"]
    assert backwards["lid_range_deg"][0] == pytest.approx(-120.0, abs=0.1)
    # ... and the long way round, ending at the right angle modulo a turn: the lid cannot turn 460 degrees.
    around = score(via=math.radians(280), final_angle=s.open_angle + 2 * math.pi)
    assert around["max_radius_error"] < 1e-9 and not around["success"]
    # Opening a little past the target and coming back stays a success.
    assert score(via=s.open_angle + 0.9 * s.angle_tol)["success"]
    assert not score(via=s.open_angle + 1.1 * s.angle_tol)["success"]


def test_box_scorer_allows_the_grasp_steps_and_only_those():
    s = BoxScorer.at(4.0)
    position, angle = lid_path(s)
    late = position.copy()
    late[s.held_from - 1] *= 1.5  # off the handle one step before it must hold it: allowed
    assert call(s, *to_robot(late, angle, (0.0, 0.0), 0.0), (0.0, 0.0), 0.0)["success"]
    late = position.copy()
    late[s.held_from] *= 1.5  # off the handle once it must hold it: fails
    assert not call(s, *to_robot(late, angle, (0.0, 0.0), 0.0), (0.0, 0.0), 0.0)["success"]


def test_demonstrations_pass_their_own_scorer_at_both_scales():
    """The teacher's demonstrations, replayed in the robot frame of a turned object, succeed."""
    for scale in planar.SCALES.values():
        for module in (planar_grasp, planar_box_opening):
            task = module.make_task(scale, seed=0)
            obj_pos, obj_angle = torch.tensor([0.2, 0.5], dtype=F64) * scale.unit, torch.tensor(0.4, dtype=F64)
            for position, angle in zip(task.positions, task.angles):
                world, heading = to_robot(position.numpy(), angle.numpy(), obj_pos.numpy(), 0.4)
                assert call(task.score, world, heading, obj_pos, obj_angle)["success"], (scale.name, task.name)


def meet_arc_at(scorer: BoxScorer, meet: float, at_step: int) -> tuple[np.ndarray, np.ndarray]:
    """A box opening whose reach meets the lid's arc at polar angle ``meet`` at step ``at_step``
    (straight from the demonstrated start), then follows the arc to the open lid and holds it."""
    T = planar_box_opening.N_STEPS
    s = np.linspace(0, 1, at_step + 1)[:, None]
    start, met = np.array([1.8 * scorer.lid, 0.6 * scorer.lid]), scorer.lid * np.array([math.cos(meet), math.sin(meet)])
    reach = (1 - s) * start + s * met
    phi = np.r_[np.linspace(meet, scorer.open_angle, 20)[1:], np.full(T - at_step - 20, scorer.open_angle)]
    arc = scorer.lid * np.c_[np.cos(phi), np.sin(phi)]
    return np.r_[reach, arc], np.r_[np.full(at_step + 1, math.pi / 2), phi + math.pi / 2]


@pytest.mark.parametrize("obj", OBJECTS)
def test_box_scorer_needs_the_closed_lids_handle_captured(obj):
    """A plan that meets the arc away from the closed lid's handle opens nothing, however well it
    then follows the arc; one that meets it within the gripper's reach of the handle succeeds."""
    s = BoxScorer.at(4.0)
    pose = (torch.tensor(obj[0], dtype=F64), torch.tensor(obj[1], dtype=F64))
    for meet, ok in [
        (0.0, True),
        (0.9 * s.capture_tol, True),
        (-0.9 * s.capture_tol, True),
        (1.1 * s.capture_tol, False),
        (math.radians(18), False),
        (math.radians(46), False),
    ]:
        result = call(s, *to_robot(*meet_arc_at(s, meet, 19), *obj), *pose)
        assert result["success"] is ok, (meet, result)
        assert result["max_radius_error"] < 1e-9 and result["final_angle_deg"] == pytest.approx(100.0)
        assert (result["capture_step"] is not None) is ok
    # Captured exactly at the last step allowed, or arriving three steps late.
    assert call(s, *to_robot(*meet_arc_at(s, 0.0, s.held_from), *obj), *pose)["capture_step"] == s.held_from
    late = call(s, *to_robot(*meet_arc_at(s, 0.0, s.held_from + 3), *obj), *pose)
    assert late["capture_step"] is None and not late["success"]


def test_box_scorer_holds_the_handle_from_the_capture_on():
    """Captured at step 19, then off the arc at step 20 (before ``held_from``): the handle slipped."""
    s = BoxScorer.at(4.0)
    position, angle = meet_arc_at(s, 0.0, 19)
    assert call(s, *to_robot(position, angle, (0.0, 0.0), 0.0), (0.0, 0.0), 0.0)["success"]
    position[20] *= 1.5
    result = call(s, *to_robot(position, angle, (0.0, 0.0), 0.0), (0.0, 0.0), 0.0)
    assert result["capture_step"] == 19 and not result["success"] and result["max_radius_error"] > s.radius_tol


def test_motion_samples_the_joints_straight_line_through_each_step(generator):
    """The states sit at indices ``(t + 1) K``, the start at 0; between them the joints move on a
    straight line (forward kinematics of a hand-interpolated point agrees), no joint turning more
    than the resolution between samples, with as few samples as that allows."""
    arm = planar.SCALES["paper"].arm()
    q0 = torch.randn(3, dtype=F64, generator=generator)
    q = q0 + torch.cumsum(0.3 * torch.randn(6, 3, dtype=F64, generator=generator), 0)
    position, angle, k = planar.motion(arm, q0, q, resolution=0.01)
    step = torch.cat((q0[None], q)).diff(dim=0).abs().max().item()
    assert k == math.ceil(step / 0.01) and position.shape == (1 + 6 * k, 2) and angle.shape == (1 + 6 * k,)
    p, a = arm.fk(torch.cat((q0[None], q)))
    torch.testing.assert_close(position[::k], p, rtol=0, atol=1e-12)
    torch.testing.assert_close(angle[::k], a, rtol=0, atol=1e-12)
    third = arm.fk(q[1] + (3 / k) * (q[2] - q[1]))  # the third sample after q[1]
    torch.testing.assert_close(position[2 * k + 3], third[0], rtol=0, atol=1e-12)
    # A plan that does not move has one sample per step.
    assert planar.motion(arm, q0, q0.expand(4, 3))[2] == 1


def test_box_scorer_fails_a_hand_that_enters_the_closed_box_before_the_capture():
    """The hand comes up to the handle through the box, or past the box's far side: only the
    second opens the lid. Between two steps on either side of the box the straight motion
    crosses it, which only the motion's samples between the steps show."""
    s = BoxScorer.at(4.0)
    n = planar_box_opening.N_REACH
    _, angle = lid_path(s)
    for start, ok in [((0.5 * s.lid, -2 * s.depth), False), ((1.5 * s.lid, -2 * s.depth), True)]:
        position, _ = lid_path(s)
        position[:n] = np.linspace(start, (s.lid, 0.0), n)
        result = call(s, *to_robot(position, angle, (0.3, 3.1), 0.5), (0.3, 3.1), 0.5)
        assert result["success"] is ok and result["entered_box"] is not ok and (result["reason"] is None) is ok
        assert result["capture_step"] == s.held_from  # the lid path rests at the handle until then
    # Two steps: below-left of the box, then below-right; the hand rests there, then reaches the handle.
    position, _ = lid_path(s)
    position[:2] = [(-0.5 * s.lid, -0.5 * s.depth), (1.5 * s.lid, -0.5 * s.depth)]
    position[2:n] = np.linspace(position[1], (s.lid, 0.0), n - 2)
    world, heading = to_robot(position, angle, (0.0, 0.0), 0.0)
    assert call(s, world, heading, (0.0, 0.0), 0.0)["success"]  # the steps alone miss the crossing
    world, heading = torch.cat((world[:1], world)), torch.cat((heading[:1], heading))  # at rest before step 0
    k = 8
    fraction = torch.arange(k, dtype=F64) / k
    dense = torch.cat(
        ((world[:-1, None] + fraction[None, :, None] * world.diff(dim=0)[:, None]).reshape(-1, 2), world[-1:])
    )
    dense_heading = torch.cat(((heading[:-1, None] + fraction * heading.diff()[:, None]).reshape(-1), heading[-1:]))
    result = s(dense, dense_heading, torch.zeros(2, dtype=F64), torch.tensor(0.0, dtype=F64), k)
    assert not result["success"] and result["reason"] == "entered box"
    assert result["capture_step"] == s.held_from and result["entered_box"]


def test_box_scorer_sees_the_radius_lost_between_steps():
    """The teacher's joint path at the demo pose opens the lid; the same path with the opening
    skipped in one step (states on the arc before and after) passes a scorer that reads the
    steps only, but the arm's straight joint motion leaves the arc in between."""
    scale = planar.SCALES["paper"]
    task, arm = planar_box_opening.make_task(scale, 0), scale.arm()
    q = planar.teach(arm, task)[0]
    pose = task.demo_pose
    first = planar.score_plan(task, arm, q[0], q, *pose)
    assert first["success"] and first["reason"] is None
    jump = q.clone()
    jump[24:38] = q[38]  # from 15 degrees open to 90 in one step, then held
    on_steps = call(task.score, *arm.fk(jump), *pose)
    assert on_steps["success"] and on_steps["max_radius_error"] < task.score.radius_tol
    whole = planar.score_plan(task, arm, q[0], jump, *pose)
    assert not whole["success"] and whole["reason"] == "radius" and whole["max_radius_error"] > task.score.radius_tol
