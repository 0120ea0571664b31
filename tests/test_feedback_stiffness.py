"""The gains as the hand's corrective stiffness: a joint-space gain ``-c I`` on the Panda is ``c I``
at the hand (its orientation kept), a gain that ignores a joint leaves that joint's hand direction
alone; the cylinder's radial, azimuthal and vertical directions are those of the hand's own
cylindrical coordinates in a turned, shifted frame."""

from __future__ import annotations

import math

import torch

from torchgeom import Panda
from torchgeom.control import cylindrical_directions, directional_stiffness, hand_stiffness

HOME = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], dtype=torch.float64)


def test_an_isotropic_joint_gain_is_an_isotropic_hand_stiffness_on_the_panda():
    q = torch.stack((HOME, HOME + 0.2))
    _, _, J = Panda().fk_jacobian(q)
    S = hand_stiffness(-7.0 * torch.eye(7, dtype=torch.float64).expand(2, 7, 7), J)
    torch.testing.assert_close(S, 7.0 * torch.eye(3, dtype=torch.float64).expand(2, 3, 3), rtol=0, atol=1e-10)


def test_a_gain_that_ignores_a_direction_leaves_it_alone():
    J = torch.zeros(6, 3, dtype=torch.float64)
    J[:3] = torch.eye(3, dtype=torch.float64)  # three prismatic joints along x, y, z
    K = -torch.diag(torch.tensor([4.0, 0.0, 9.0], dtype=torch.float64))
    S = hand_stiffness(K, J)
    values = directional_stiffness(S, torch.eye(3, dtype=torch.float64))
    torch.testing.assert_close(values, torch.tensor([4.0, 0.0, 9.0], dtype=torch.float64), rtol=0, atol=1e-12)


def test_the_cylinders_directions_at_the_hand():
    yaw, phi = 0.7, -2.1
    c, s = math.cos(yaw), math.sin(yaw)
    R = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    origin = torch.tensor([0.5, -0.2, 0.1], dtype=torch.float64)
    local = lambda v: R @ torch.tensor(v, dtype=torch.float64)  # noqa: E731
    hand = origin + local([0.08 * math.cos(phi), 0.08 * math.sin(phi), 0.12])
    d = cylindrical_directions(hand, origin, R)
    expected = torch.stack(
        (local([math.cos(phi), math.sin(phi), 0]), local([-math.sin(phi), math.cos(phi), 0]), local([0, 0, 1]))
    )
    torch.testing.assert_close(d, expected, rtol=0, atol=1e-12)
