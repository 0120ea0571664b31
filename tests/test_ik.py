"""Inverse kinematics: targets from forward kinematics are reached, unreachable ones reported."""

from __future__ import annotations

import math

import pytest
import torch

from torchgeom import Panda, PlanarArm
from torchgeom.robots.ik import IKFailure, cartesian_path, solve_ik
from torchgeom.rotations import rotation_error

HOME = (0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.785)


@pytest.fixture(scope="module")
def panda() -> Panda:
    return Panda()


def _random_configurations(robot, n, generator, dtype, margin=0.1):
    """Configurations drawn within the limits shrunk by ``margin`` of their range."""
    lo, hi = robot.joint_limits
    lo, hi = lo + margin * (hi - lo), hi - margin * (hi - lo)
    return (lo + (hi - lo) * torch.rand(n, robot.dof, generator=generator, dtype=torch.float64)).to(dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_reaches_random_reachable_poses(panda, dtype, generator):
    q_true = _random_configurations(panda, 12, generator, dtype)
    position, rotation = panda.fk(q_true)
    res = solve_ik(panda, position, rotation, n_starts=16, generator=generator)
    assert res.q.dtype == dtype and res.q.shape == (12, 7)
    # The errors are recomputed from fk, independently of the solver's bookkeeping.
    p, R = panda.fk(res.q)
    assert float((p - position).norm(dim=-1).max()) <= 1e-5 * (1 + 1e-3)
    assert float(rotation_error(R, rotation).max()) <= 1e-4 * (1 + 1e-3)
    torch.testing.assert_close(res.position_error, (p - position).norm(dim=-1), rtol=0, atol=1e-6)
    lo, hi = panda.joint_limits
    assert bool(((res.q >= lo.to(dtype)) & (res.q <= hi.to(dtype))).all())


def test_unreachable_poses_are_reported_not_raised(panda, generator):
    rotation = torch.eye(3, dtype=torch.float64).expand(3, 3, 3)
    # 2 m away from a robot of about 1.1 m reach, and straight through the base.
    position = torch.tensor([[2.0, 0.0, 0.5], [0.0, 2.0, 0.3], [0.0, 0.0, -1.5]], dtype=torch.float64)
    res = solve_ik(panda, position, rotation, generator=generator)
    assert bool((res.position_error > 0.5).all())
    p, _ = panda.fk(res.q)
    torch.testing.assert_close(res.position_error, (p - position).norm(dim=-1))


def test_warm_start_keeps_its_branch(panda, generator):
    """From a nearby warm start the solution is the nearby one, not another random start's."""
    q_true = torch.tensor([HOME], dtype=torch.float64)
    position, rotation = panda.fk(q_true)
    q_init = q_true + 0.05
    res = solve_ik(panda, position + 0.01, rotation, q_init, generator=generator)
    assert float(res.position_error[0]) <= 1e-5
    assert float((res.q - q_true).abs().max()) < 0.2


def test_seeded_generator_is_deterministic(panda):
    q = _random_configurations(panda, 4, torch.Generator().manual_seed(3), torch.float64)
    position, rotation = panda.fk(q)
    a = solve_ik(panda, position, rotation, generator=torch.Generator().manual_seed(7))
    b = solve_ik(panda, position, rotation, generator=torch.Generator().manual_seed(7))
    assert torch.equal(a.q, b.q)


def test_planar_arm(generator):
    arm = PlanarArm([0.5, 0.4, 0.3], joint_limits=([-2.0] * 3, [2.0] * 3))
    q_true = torch.rand(6, 3, generator=generator, dtype=torch.float64) * 2 - 1
    position, angle = arm.fk(q_true)
    res = solve_ik(arm, position, angle + 2 * math.pi, generator=generator)  # angles wrap
    p, a = arm.fk(res.q)
    assert float((p - position).norm(dim=-1).max()) <= 1e-5 * (1 + 1e-3)
    assert float((torch.remainder(a - angle + math.pi, 2 * math.pi) - math.pi).abs().max()) <= 1e-4


def test_cartesian_path_tracks_a_line_without_jumps(panda):
    home = torch.tensor(HOME, dtype=torch.float64)
    p0, R0 = panda.fk(home)
    s = torch.linspace(0, 1, 40, dtype=torch.float64)[:, None]
    # A 12 cm lift while turning 0.3 rad about the hand's approach axis.
    positions = p0 + s * torch.tensor([0.0, 0.05, 0.12], dtype=torch.float64)
    angle = 0.3 * s[:, 0]
    c, si, z, o = torch.cos(angle), torch.sin(angle), torch.zeros_like(angle), torch.ones_like(angle)
    turn = torch.stack((torch.stack((c, -si, z), -1), torch.stack((si, c, z), -1), torch.stack((z, z, o), -1)), -2)
    rotations = R0 @ turn
    q = cartesian_path(panda, home, positions, rotations)
    assert q.shape == (40, 7)
    p, R = panda.fk(q)
    assert float((p - positions).norm(dim=-1).max()) <= 1e-4
    assert float(rotation_error(R, rotations).max()) <= 1e-3
    steps = torch.cat((q[:1] - home, q.diff(dim=0))).abs().amax(-1)
    assert float(steps.max()) < 0.1


def test_cartesian_path_batched_matches_single(panda):
    home = torch.tensor(HOME, dtype=torch.float64)
    p0, R0 = panda.fk(home)
    s = torch.linspace(0, 1, 5, dtype=torch.float64)[:, None]
    positions = torch.stack((p0 + s * torch.tensor([0.0, 0.0, 0.1]), p0 + s * torch.tensor([0.05, 0.0, 0.0])))
    rotations = R0.expand(2, 5, 3, 3)
    q = cartesian_path(panda, home.expand(2, 7), positions, rotations)
    single = cartesian_path(panda, home, positions[1], rotations[1])
    torch.testing.assert_close(q[1], single)


def test_cartesian_path_raises_for_unreachable_waypoint(panda):
    home = torch.tensor(HOME, dtype=torch.float64)
    p0, R0 = panda.fk(home)
    positions = torch.stack((p0, p0 + torch.tensor([1.5, 0.0, 0.0], dtype=torch.float64)))
    with pytest.raises(IKFailure, match="waypoint 1 of 2"):
        cartesian_path(panda, home, positions, R0.expand(2, 3, 3))


def test_inputs_are_validated(panda):
    eye = torch.eye(3, dtype=torch.float64)[None]
    with pytest.raises(ValueError, match=r"position must have shape \(B, 3\)"):
        solve_ik(panda, torch.zeros(3, dtype=torch.float64), eye)
    with pytest.raises(ValueError, match="rotation must hold rotation matrices"):
        solve_ik(panda, torch.zeros(1, 3, dtype=torch.float64), 2 * eye)
    with pytest.raises(ValueError, match=r"q_init must have shape \(1, 7\)"):
        solve_ik(panda, torch.zeros(1, 3, dtype=torch.float64), eye, torch.zeros(1, 6, dtype=torch.float64))
    with pytest.raises(ValueError, match="position must be finite"):
        solve_ik(panda, torch.full((1, 3), math.nan, dtype=torch.float64), eye)
    with pytest.raises(ValueError, match="n_starts"):
        solve_ik(panda, torch.zeros(1, 3, dtype=torch.float64), eye, n_starts=0)
    with pytest.raises(ValueError, match="rotations must have shape"):
        cartesian_path(panda, torch.zeros(7, dtype=torch.float64), torch.zeros(4, 3, dtype=torch.float64), eye)
