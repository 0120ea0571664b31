"""One grasp orientation for demonstrations taught with either finger order (experiments.panda)."""

import math

import torch

from experiments import panda
from torchgeom import Skill, systems_3d
from torchgeom.rotations import approach_frame

F64 = torch.float64


def _top_grasps(g, M=6, T=12):
    """Top grasps ``(M, T, 3)``, ``(M, T, 3, 3)`` with small twists; demonstrations 1, 3 and 4 are
    turned by half a turn about the approach, as a teacher does where the wrist's limit stops it."""
    pos = torch.tensor([0.2, 0.0, 0.1], dtype=F64) + 0.002 * torch.randn(M, T, 3, dtype=F64, generator=g)
    twist = 0.03 * torch.randn(M, T, dtype=F64, generator=g)
    R = approach_frame(torch.tensor([0.0, 0.0, -1.0], dtype=F64).expand(M, T, 3), twist)
    turned = torch.tensor([False, True, False, True, True, False])
    return pos, torch.where(turned[:, None, None, None], R @ panda.HALF_TURN, R), R, turned


def test_the_half_turned_demonstrations_are_turned_back(generator):
    pos, R, original, turned = _top_grasps(generator)
    out = panda.one_grasp_orientation(R, step=8)
    torch.testing.assert_close(out, original, rtol=0, atol=1e-15)
    # Both orders are the same physical grasp: the approach axis is untouched.
    torch.testing.assert_close(out[..., 2], R[..., 2], rtol=0, atol=0)
    # The first demonstration is the reference: turning it turns every one the other way.
    flipped_first = torch.cat((R[:1] @ panda.HALF_TURN, R[1:]))
    torch.testing.assert_close(panda.one_grasp_orientation(flipped_first, 8), original @ panda.HALF_TURN, rtol=0, atol=1e-14)


def test_mixed_finger_orders_put_the_mean_a_quarter_turn_off(generator):
    """Why it matters: the Cartesian mean of the mixed set turns the fingers' closing axis by
    about 90 degrees from every demonstration's; after one_grasp_orientation it is the demonstrations'."""
    pos, R, original, _ = _top_grasps(generator)

    def closing_axis_error(rotations):
        skill = Skill.fit(pos, rotations, systems_3d(), 2)
        _, mean_R = skill.systems[0].decode(skill.references[0].means[-1])
        cos = (mean_R[:, 1] @ original[:, -1, :, 1].T).abs()  # the fingers close along the hand's y
        return math.degrees(float(torch.arccos(cos.clamp(max=1)).max()))

    assert closing_axis_error(R) > 60
    assert closing_axis_error(panda.one_grasp_orientation(R, 8)) < 10


def test_the_finger_order_most_demonstrations_share_is_kept(generator):
    """Five of six taught in one order and the first in the other: the first is turned, not the
    five (each keeps the wrist roll it was taught with where it can), in float32 too."""
    pos, R, original, _ = _top_grasps(generator)
    first_odd = torch.cat((original[:1] @ panda.HALF_TURN, original[1:]))
    torch.testing.assert_close(panda.one_grasp_orientation(first_odd, 8), original, rtol=0, atol=1e-15)
    out = panda.one_grasp_orientation(first_odd.float(), 8)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, original.float(), rtol=0, atol=1e-6)
