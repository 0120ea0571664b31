"""One grasp orientation for demonstrations taught with either finger order (``Skill.fit``'s
``symmetry``), decided in each system's own coordinates."""

import math
import warnings

import pytest
import torch

from torchgeom import Skill, systems_2d, systems_3d
from torchgeom.rotations import HALF_TURN, approach_frame

F64 = torch.float64


def _top_grasps(g, M=6, T=12, turned=(False, True, False, True, True, False)):
    """Top grasps ``(M, T, 3)``, ``(M, T, 3, 3)`` near the object's axis with small twists; the
    demonstrations in ``turned`` are turned by half a turn about the approach, as a teacher does
    where the wrist's limit stops it."""
    pos = torch.tensor([0.2, 0.0, 0.1], dtype=F64) + 0.002 * torch.randn(M, T, 3, dtype=F64, generator=g)
    twist = 0.03 * torch.randn(M, T, dtype=F64, generator=g)
    R = approach_frame(torch.tensor([0.0, 0.0, -1.0], dtype=F64).expand(M, T, 3), twist)
    turned = torch.tensor(turned)
    return pos, torch.where(turned[:, None, None, None], R @ HALF_TURN, R), R, turned


def _fit(pos, R, **kwargs):
    return Skill.fit(pos, R, systems_3d(), 2, symmetry=HALF_TURN, symmetry_step=8, **kwargs)


def test_the_half_turned_demonstrations_are_turned_back_in_every_system(generator):
    """Away from every chart's singular set, the systems agree: the three turned ones are turned
    back (the fit equals one of the untouched demonstrations) and the approach axis is kept."""
    pos, R, original, turned = _top_grasps(generator)
    skill = _fit(pos, R)
    assert skill.turned.tolist() == [turned.tolist()] * 3
    plain = Skill.fit(pos, original, systems_3d(), 2)
    for fitted, reference in zip(skill.references, plain.references):
        torch.testing.assert_close(fitted.means, reference.means, rtol=0, atol=1e-12)
    # What is derived from the demonstrations after the fit sees them as fitted, not as taught.
    for n in range(3):
        torch.testing.assert_close(skill.fitted_demonstrations(n)[1], original, rtol=0, atol=1e-15)
    torch.testing.assert_close(skill.fusion_weights(), plain.fusion_weights(), rtol=0, atol=1e-9)
    untouched = Skill.fit(pos, R, systems_3d(), 2)
    assert untouched.turned is None and untouched.symmetry is None
    assert torch.equal(untouched.fitted_demonstrations(1)[1], R)  # (prepared: a copy)


def test_the_reference_is_the_order_most_demonstrations_share(generator):
    """Five of six in one order and the first in the other: the first is turned, not the five
    (each keeps the wrist roll it was taught with where it can), in float32 too."""
    pos, R, _, _ = _top_grasps(generator, turned=(True, False, False, False, False, False))
    assert _fit(pos, R).turned[0].tolist() == [True] + [False] * 5
    assert _fit(pos.float(), R.float()).turned[0].tolist() == [True] + [False] * 5


def test_mixed_finger_orders_put_the_mean_a_quarter_turn_off(generator):
    """Why it matters: the Cartesian mean of the mixed set turns the fingers' closing axis by
    about 90 degrees from every demonstration's; with the symmetry it is the demonstrations'."""
    pos, R, original, _ = _top_grasps(generator)

    def closing_axis_error(skill):
        _, mean_R = skill.systems[0].decode(skill.references[0].means[-1])
        cos = (mean_R[:, 1] @ original[:, -1, :, 1].T).abs()  # the fingers close along the hand's y
        return math.degrees(float(torch.arccos(cos.clamp(max=1)).max()))

    assert closing_axis_error(Skill.fit(pos, R, systems_3d(), 2)) > 60
    assert closing_axis_error(_fit(pos, R)) < 10


# Azimuths 0 and pi put the phase means' cylindrical angle at the circle's cut locus, which the
# Fréchet mean warns of; the decisions tested here do not use the means.
@pytest.mark.filterwarnings("ignore:.*mean did not reach")
def test_the_decision_is_each_systems_own_near_the_cylinders_axis(generator):
    """One hand orientation in the object frame on both sides of the axis: alike in Cartesian
    coordinates, but the cylindrical frame turns half a turn with the azimuth, so there the
    demonstrations on the far side are turned (and only there), which makes their cylindrical
    orientations one cluster."""
    M, T = 6, 12
    side = torch.tensor([1.0, 1.0, 1.0, 1.0, -1.0, -1.0], dtype=F64)  # azimuth 0 or pi
    pos = torch.zeros(M, T, 3, dtype=F64)
    pos[..., 0] = 0.05 * side[:, None]
    pos = pos + 0.001 * torch.randn(M, T, 3, dtype=F64, generator=generator)
    twist = 0.02 * torch.randn(M, T, dtype=F64, generator=generator)
    R = approach_frame(torch.tensor([0.0, 0.0, -1.0], dtype=F64).expand(M, T, 3), twist)
    skill = _fit(pos, R)
    cartesian, cylindrical, _ = skill.turned.tolist()
    assert cartesian == [False] * 6
    assert cylindrical == [False] * 4 + [True] * 2

    def spread(rotations):  # largest angle between two demonstrations' cylindrical orientations at the key step
        q = skill.systems[1].encode(pos[:, 8], rotations[:, 8])[:, -4:]
        return math.degrees(float(2 * torch.arccos((q @ q.T).abs().clamp(max=1)).max()))

    turned = torch.where(torch.tensor(cylindrical)[:, None, None, None], R @ HALF_TURN, R)
    assert spread(R) > 170 and spread(turned) < 10


def test_every_system_keeps_the_reference_demonstrations_finger_order(generator):
    """Four grasps on one side of the axis (two of them taught turned) and two on the far side:
    each system decides its own turns, but towards one reference, the first system's majority."""
    M, T = 6, 12
    side = torch.tensor([1.0, 1.0, 1.0, 1.0, -1.0, -1.0], dtype=F64)
    pos = torch.zeros(M, T, 3, dtype=F64)
    pos[..., 0] = 0.05 * side[:, None]
    pos = pos + 0.001 * torch.randn(M, T, 3, dtype=F64, generator=generator)
    twist = 0.02 * torch.randn(M, T, dtype=F64, generator=generator)
    R = approach_frame(torch.tensor([0.0, 0.0, -1.0], dtype=F64).expand(M, T, 3), twist)
    R = torch.where(torch.tensor([False, False, True, True, False, False])[:, None, None, None], R @ HALF_TURN, R)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the cylindrical angle's mean at the cut locus
        skill = _fit(pos, R)
    # On the near side, where the three frames agree, every system uses the reference's finger
    # order (the hand's y axis, along which the fingers close, on the same side): a majority
    # taken in each system's own coordinates would have turned the cylindrical and spherical
    # ones the other way there (the far side's two and the near side's two taught turned make
    # four in those frames).
    reference_y = R[0, 8, :, 1]
    for n in range(3):
        y = skill.fitted_demonstrations(n)[1][:4, 8, :, 1]  # (4, 3) in the object frame
        assert (y @ reference_y > 0).all(), n
    # The turns differ per system only where the frames do: the far side's cylindrical frame
    # turned with the azimuth.
    assert skill.turned.tolist()[:2] == [
        [False, False, True, True, False, False],
        [False, False, True, True, True, True],
    ]


def test_the_turned_decisions_survive_save_and_load(generator, tmp_path):
    pos, R, _, turned = _top_grasps(generator)
    skill = _fit(pos, R)
    loaded = Skill.load(skill.save(tmp_path / "skill.pt"))
    assert torch.equal(loaded.turned, skill.turned) and torch.equal(loaded.symmetry, HALF_TURN)
    torch.testing.assert_close(loaded.fusion_weights(), skill.fusion_weights(), rtol=0, atol=0)


@pytest.mark.parametrize(
    "symmetry, match",
    [
        (torch.eye(2, dtype=F64), "shape"),
        (torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=F64)), "rotation"),
        (approach_frame(torch.tensor([0.0, 0.0, 1.0], dtype=F64), torch.tensor(math.pi / 2, dtype=F64)), "own inverse"),
        (HALF_TURN.expand(2, 3, 3), r"\(3, 3\)"),
    ],
)
def test_a_bad_symmetry_is_refused_by_name(generator, symmetry, match):
    pos, R, _, _ = _top_grasps(generator)
    with pytest.raises(ValueError, match=match) as err:
        Skill.fit(pos, R, systems_3d(), 2, symmetry=symmetry)
    assert "symmetry" in str(err.value)


def test_symmetry_needs_rotations_and_a_step_inside_the_horizon(generator):
    pos, R, _, _ = _top_grasps(generator)
    with pytest.raises(ValueError, match="symmetry_step"):
        Skill.fit(pos, R, systems_3d(), 2, symmetry=HALF_TURN, symmetry_step=12)
    with pytest.raises(ValueError, match="symmetry_step"):  # checked without a symmetry too
        Skill.fit(pos, R, systems_3d(), 2, symmetry_step=1.5)
    with pytest.raises(ValueError, match=r"system must be an int in \[0, the number of systems - 1 = 2\]"):
        _fit(pos, R).fitted_demonstrations(3)

    with pytest.raises(ValueError, match="symmetry needs rotation matrices"):
        Skill.fit(pos[..., :2], torch.zeros(6, 12, dtype=F64), systems_2d(), 2, symmetry=HALF_TURN)
