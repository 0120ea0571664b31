"""Tests of torchgeom.robots: the analytic planar arm and URDF chains (Panda vs PyBullet)."""

from __future__ import annotations

import math

import pytest
import torch

from torchgeom.robots import (
    PANDA_PYBULLET_ARM_JOINTS,
    PANDA_PYBULLET_LINKS,
    Panda,
    PlanarArm,
    SerialChain,
    panda_urdf_path,
)

BATCH_SHAPES = [(), (5,), (2, 3)]


def random_q(shape: tuple[int, ...], lower: torch.Tensor, upper: torch.Tensor, seed: int) -> torch.Tensor:
    """Uniform joint positions ``shape + (dof,)`` within ``[lower, upper]``, float64."""
    generator = torch.Generator().manual_seed(seed)
    u = torch.rand(*shape, lower.numel(), generator=generator, dtype=torch.float64)
    return lower + (upper - lower) * u


def rotation_error(r1: torch.Tensor, r2: torch.Tensor) -> torch.Tensor:
    """``||R1 - R2||_F / sqrt(2)`` (about the angle between them, precise near zero)."""
    return torch.linalg.matrix_norm(r1 - r2) / math.sqrt(2.0)


def vee(m: torch.Tensor) -> torch.Tensor:
    """Axial vector of the skew part of ``(..., 3, 3)``."""
    s = 0.5 * (m - m.transpose(-1, -2))
    return torch.stack((s[..., 2, 1], s[..., 0, 2], s[..., 1, 0]), dim=-1)


SKEW_ARM_URDF = """<robot name="skew_arm">
  <link name="base"/>
  <link name="a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="c"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="tool"><inertial><mass value="0.1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="a"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.7 1.1"/>
    <axis xyz="0.2 0.5 1.0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="a"/><child link="b"/>
    <origin xyz="0.0 0.25 0.05" rpy="-1.2 0.4 -0.5"/>
    <limit lower="-1.5" upper="1.0" effort="1" velocity="1"/>
  </joint>
  <joint name="j3" type="continuous">
    <parent link="b"/><child link="c"/>
    <origin xyz="0.3 0.0 -0.1" rpy="2.0 1.3 0.2"/>
    <axis xyz="0 1 0"/>
  </joint>
  <joint name="fixed_tool" type="fixed">
    <parent link="c"/><child link="tool"/>
    <origin xyz="0.05 0.02 0.15" rpy="0.1 0.2 -2.5"/>
  </joint>
</robot>
"""


# ----------------------------------------------------------------------------- PlanarArm


def test_planar_fk_hand_computed():
    arm = PlanarArm([1.0, 0.5])
    position, angle = arm.fk([math.pi / 2, -math.pi / 2])
    torch.testing.assert_close(position, torch.tensor([0.5, 1.0], dtype=torch.float64))
    torch.testing.assert_close(angle, torch.tensor(0.0, dtype=torch.float64))

    arm3 = PlanarArm([1.0, 1.0, 1.0])
    position, angle = arm3.fk(torch.tensor([0.0, math.pi / 2, math.pi / 2], dtype=torch.float64))
    torch.testing.assert_close(position, torch.tensor([0.0, 1.0], dtype=torch.float64), atol=1e-15, rtol=0)
    torch.testing.assert_close(angle, torch.tensor(math.pi, dtype=torch.float64))
    points = arm3.link_positions(torch.tensor([0.0, math.pi / 2, math.pi / 2], dtype=torch.float64))
    expected = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], dtype=torch.float64)
    torch.testing.assert_close(points, expected, atol=1e-15, rtol=0)


@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_planar_shapes_and_jacobian_vs_finite_differences(batch):
    arm = PlanarArm([0.6, 0.4, 0.3], joint_limits=([-2.0] * 3, [2.0] * 3))
    lower, upper = arm.joint_limits
    q = random_q(batch, lower, upper, seed=1)
    position, angle = arm.fk(q)
    jac = arm.jacobian(q)
    assert position.shape == (*batch, 2)
    assert angle.shape == batch
    assert jac.shape == (*batch, 3, 3)
    assert arm.link_positions(q).shape == (*batch, 4, 2)
    torch.testing.assert_close(arm.link_positions(q)[..., -1, :], position)

    h = 1e-6
    columns = []
    for j in range(arm.dof):
        step = torch.zeros(arm.dof, dtype=torch.float64)
        step[j] = h
        (p_plus, a_plus), (p_minus, a_minus) = arm.fk(q + step), arm.fk(q - step)
        columns.append(torch.cat((p_plus - p_minus, (a_plus - a_minus).unsqueeze(-1)), dim=-1) / (2 * h))
    torch.testing.assert_close(jac, torch.stack(columns, dim=-1), atol=1e-8, rtol=0)


def test_planar_dtype_follows_q_and_defaults():
    arm = PlanarArm([1.0, 1.0])
    assert arm.dof == 2
    assert arm.joint_limits is None
    assert arm.link_lengths.dtype == torch.float64
    position, angle = arm.fk(torch.zeros(4, 2, dtype=torch.float32))
    assert position.dtype == angle.dtype == torch.float32
    assert arm.jacobian(torch.zeros(2, dtype=torch.float32)).dtype == torch.float32
    assert arm.fk([0.1, 0.2])[0].dtype == torch.float64


def test_planar_bad_inputs():
    arm = PlanarArm([1.0, 1.0])
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 2\).*got \(4, 3\)"):
        arm.fk(torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 2\).*got \(\)"):
        arm.jacobian(torch.tensor(0.0))
    with pytest.raises(TypeError, match="q must be a floating-point tensor"):
        arm.fk(torch.zeros(2, dtype=torch.int64))
    with pytest.raises(ValueError, match="q must be finite"):
        arm.link_positions(torch.tensor([0.0, float("nan")]))
    with pytest.raises(ValueError, match="link_lengths must be positive"):
        PlanarArm([1.0, -1.0])
    with pytest.raises(ValueError, match=r"link_lengths must have shape \(dof,\)"):
        PlanarArm([[1.0, 1.0]])
    with pytest.raises(ValueError, match=r"joint_limits\[0\] must have shape \(2,\), got \(3,\)"):
        PlanarArm([1.0, 1.0], joint_limits=([0.0] * 3, [1.0] * 2))
    with pytest.raises(ValueError, match="lower <= upper"):
        PlanarArm([1.0, 1.0], joint_limits=([1.0, 0.0], [0.0, 1.0]))


# ----------------------------------------------------------------------------- Panda


@pytest.fixture(scope="module")
def panda() -> Panda:
    return Panda()


@pytest.fixture(scope="module")
def bullet():
    """A DIRECT-mode PyBullet client with the Panda loaded on a fixed base: ``(pybullet, client, body)``."""
    pybullet = pytest.importorskip("pybullet")
    client = pybullet.connect(pybullet.DIRECT)
    body = pybullet.loadURDF(panda_urdf_path(), useFixedBase=True, physicsClientId=client)
    yield pybullet, client, body
    pybullet.disconnect(physicsClientId=client)


def bullet_link_pose(bullet, q: torch.Tensor, link: int) -> tuple[torch.Tensor, torch.Tensor]:
    """PyBullet's world pose of ``link``'s URDF frame at arm configuration ``q`` (7,)."""
    pybullet, client, body = bullet
    for joint, value in zip(PANDA_PYBULLET_ARM_JOINTS, q.tolist()):
        pybullet.resetJointState(body, joint, value, physicsClientId=client)
    state = pybullet.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
    position, quaternion_xyzw = state[4], state[5]  # worldLinkFramePosition / Orientation
    rotation = pybullet.getMatrixFromQuaternion(quaternion_xyzw)  # row-major
    return (
        torch.tensor(position, dtype=torch.float64),
        torch.tensor(rotation, dtype=torch.float64).reshape(3, 3),
    )


@pytest.mark.pybullet
@pytest.mark.parametrize("end_link, count", [("panda_hand", 200), ("panda_grasptarget", 30)])
def test_panda_fk_matches_pybullet(bullet, end_link, count):
    robot = Panda(end_link)
    q = random_q((count,), *robot.joint_limits, seed=7)
    position, rotation = robot.fk(q)
    reference = [bullet_link_pose(bullet, q_i, PANDA_PYBULLET_LINKS[end_link]) for q_i in q]
    ref_position = torch.stack([r[0] for r in reference])
    ref_rotation = torch.stack([r[1] for r in reference])
    position_error = torch.linalg.vector_norm(position - ref_position, dim=-1)
    angle_error = rotation_error(rotation, ref_rotation)
    assert position_error.max() < 1e-6, f"max position error {position_error.max():.3g} m"
    assert angle_error.max() < 1e-6, f"max rotation error {angle_error.max():.3g} rad"


@pytest.mark.pybullet
def test_panda_joint_limits_and_indices_match_pybullet(bullet, panda):
    pybullet, client, body = bullet
    infos = [pybullet.getJointInfo(body, j, physicsClientId=client) for j in PANDA_PYBULLET_ARM_JOINTS]
    assert panda.joint_names == tuple(info[1].decode() for info in infos)
    assert all(info[2] == pybullet.JOINT_REVOLUTE for info in infos)
    lower, upper = panda.joint_limits
    torch.testing.assert_close(lower, torch.tensor([info[8] for info in infos], dtype=torch.float64), atol=0, rtol=0)
    torch.testing.assert_close(upper, torch.tensor([info[9] for info in infos], dtype=torch.float64), atol=0, rtol=0)
    for name, link in PANDA_PYBULLET_LINKS.items():
        assert pybullet.getJointInfo(body, link, physicsClientId=client)[12].decode() == name


def test_panda_basics(panda):
    assert panda.dof == 7
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert panda_urdf_path().endswith("franka_panda/panda.urdf")
    position, rotation = panda.fk(torch.zeros(7, dtype=torch.float64))
    # Zero configuration: the hand is 0.088 m forward, 0.333 + 0.316 + 0.384 - 0.107 m up, pointing down.
    torch.testing.assert_close(position, torch.tensor([0.088, 0.0, 0.926], dtype=torch.float64), atol=1e-12, rtol=0)
    torch.testing.assert_close(rotation @ rotation.T, torch.eye(3, dtype=torch.float64), atol=1e-12, rtol=0)
    assert rotation[2, 2] < -0.999999


@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_panda_batch_shapes(panda, batch):
    q = random_q(batch, *panda.joint_limits, seed=3)
    position, rotation = panda.fk(q)
    jac = panda.jacobian(q)
    assert position.shape == (*batch, 3)
    assert rotation.shape == (*batch, 3, 3)
    assert jac.shape == (*batch, 6, 7)
    flat_position, flat_rotation, flat_jac = panda.fk_jacobian(q.reshape(-1, 7))
    torch.testing.assert_close(position.reshape(-1, 3), flat_position)
    torch.testing.assert_close(rotation.reshape(-1, 3, 3), flat_rotation)
    torch.testing.assert_close(jac.reshape(-1, 6, 7), flat_jac)


def chain_and_box(name: str) -> tuple[SerialChain, torch.Tensor, torch.Tensor]:
    """A chain by name and a box of joint values to sample from."""
    if name == "panda":
        robot = Panda()
        return robot, *robot.joint_limits
    robot = SerialChain(SKEW_ARM_URDF, "tool")
    return robot, torch.full((3,), -2.0, dtype=torch.float64), torch.full((3,), 2.0, dtype=torch.float64)


@pytest.mark.parametrize("name", ["panda", "skew_arm"])
def test_chain_jacobian_vs_finite_differences(name):
    robot, lower, upper = chain_and_box(name)
    q = random_q((20,), lower, upper, seed=11)
    jac = robot.jacobian(q)
    _, rotation = robot.fk(q)
    h = 1e-5
    steps = h * torch.eye(robot.dof, dtype=torch.float64)  # (dof joints, dof)
    p_plus, r_plus = robot.fk(q.unsqueeze(-2) + steps)  # (20, dof, ...)
    p_minus, r_minus = robot.fk(q.unsqueeze(-2) - steps)
    linear = ((p_plus - p_minus) / (2 * h)).transpose(-1, -2)  # (20, 3, 7)
    # R(q + h e_j) R(q - h e_j)^T ~ I + [2 h w_j]x, with w_j in the base frame.
    angular = (vee(r_plus @ r_minus.transpose(-1, -2)) / (2 * h)).transpose(-1, -2)
    torch.testing.assert_close(jac[..., :3, :], linear, atol=1e-8, rtol=0)
    torch.testing.assert_close(jac[..., 3:, :], angular, atol=1e-8, rtol=0)
    # The one-sided form of the brief, R(q + h e_j) R(q)^T ~ I + [h w_j]x, agrees to O(h).
    one_sided = (vee(r_plus @ rotation.unsqueeze(-3).transpose(-1, -2)) / h).transpose(-1, -2)
    torch.testing.assert_close(jac[..., 3:, :], one_sided, atol=1e-4, rtol=0)


@pytest.mark.parametrize("name", ["panda", "skew_arm"])
def test_chain_fk_is_differentiable(name):
    robot, lower, upper = chain_and_box(name)
    q = random_q((4,), lower, upper, seed=5).requires_grad_(True)
    position, rotation = robot.fk(q)
    # Autograd through fk reproduces the linear rows of the analytic Jacobian ...
    rows = [torch.autograd.grad(position[:, i].sum(), q, retain_graph=True)[0] for i in range(3)]
    torch.testing.assert_close(torch.stack(rows, dim=-2), robot.jacobian(q.detach())[..., :3, :])

    # ... and a scalar of position and rotation passes gradcheck.
    def scalar(q_: torch.Tensor) -> torch.Tensor:
        p, r = robot.fk(q_)
        return (p * torch.tensor([1.0, -2.0, 0.5], dtype=p.dtype)).sum() + (r[..., 0, 2] + r[..., 1, 0]).sum()

    assert torch.autograd.gradcheck(scalar, (q[:2].detach().requires_grad_(True),))


def test_panda_dtype_follows_q(panda):
    q = random_q((3,), *panda.joint_limits, seed=2)
    position64, rotation64 = panda.fk(q)
    position32, rotation32 = panda.fk(q.float())
    assert position32.dtype == rotation32.dtype == panda.jacobian(q.float()).dtype == torch.float32
    torch.testing.assert_close(position32.double(), position64, atol=1e-5, rtol=0)
    assert panda.fk(q.tolist())[0].dtype == torch.float64  # non-tensor input: float64
    assert panda.fk(q)[0].dtype == torch.float64  # the float64 chain is unchanged by the float32 one


def test_serial_chain_from_urdf_with_base_link(panda):
    """The chain panda_link2 -> panda_hand composes with panda_link0 -> panda_link2."""
    upper_arm = SerialChain.from_urdf(panda_urdf_path(), "panda_hand", base_link="panda_link2")
    shoulder = SerialChain.from_urdf(panda_urdf_path(), "panda_link2")
    assert upper_arm.joint_names == panda.joint_names[2:]
    assert shoulder.joint_names == panda.joint_names[:2]
    q = random_q((6,), *panda.joint_limits, seed=9)
    p_02, r_02 = shoulder.fk(q[:, :2])
    p_2e, r_2e = upper_arm.fk(q[:, 2:])
    position, rotation = panda.fk(q)
    torch.testing.assert_close(position, p_02 + (r_02 @ p_2e.unsqueeze(-1)).squeeze(-1))
    torch.testing.assert_close(rotation, r_02 @ r_2e)


@pytest.mark.pybullet
def test_serial_chain_general_urdf_matches_pybullet(tmp_path):
    """Roll, pitch and yaw in every origin, an unnormalised axis, a missing axis (URDF: x) and a continuous joint."""
    pybullet = pytest.importorskip("pybullet")
    path = tmp_path / "skew_arm.urdf"
    path.write_text(SKEW_ARM_URDF)
    robot = SerialChain.from_urdf(path, "tool")
    assert robot.joint_names == ("j1", "j2", "j3")
    lower, upper = robot.joint_limits
    torch.testing.assert_close(lower, torch.tensor([-2.0, -1.5, -math.inf], dtype=torch.float64))
    torch.testing.assert_close(upper, torch.tensor([2.0, 1.0, math.inf], dtype=torch.float64))
    q = random_q((50,), torch.full((3,), -2.0, dtype=torch.float64), torch.full((3,), 2.0, dtype=torch.float64), seed=4)
    position, rotation = robot.fk(q)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        for i, q_i in enumerate(q.tolist()):
            for joint, value in enumerate(q_i):
                pybullet.resetJointState(body, joint, value, physicsClientId=client)
            state = pybullet.getLinkState(body, 3, computeForwardKinematics=True, physicsClientId=client)
            ref_rotation = torch.tensor(pybullet.getMatrixFromQuaternion(state[5]), dtype=torch.float64).reshape(3, 3)
            assert torch.linalg.vector_norm(position[i] - torch.tensor(state[4], dtype=torch.float64)) < 1e-6
            assert rotation_error(rotation[i], ref_rotation) < 1e-6
    finally:
        pybullet.disconnect(physicsClientId=client)


def test_urdf_parser_noise_is_silenced(capfd):
    Panda()
    captured = capfd.readouterr()
    assert "Unknown tag" not in captured.err + captured.out


def test_panda_bad_inputs(panda):
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 7\).*got \(5, 6\)"):
        panda.fk(torch.zeros(5, 6, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 7\).*got \(\)"):
        panda.jacobian(torch.tensor(0.0))
    with pytest.raises(TypeError, match="q must be a floating-point tensor, got dtype torch.int64"):
        panda.fk(torch.zeros(7, dtype=torch.int64))
    with pytest.raises(ValueError, match=r"q must be finite.*shape \(2, 7\)"):
        panda.fk(torch.full((2, 7), float("nan")))
    with pytest.raises(ValueError, match="q must be finite"):
        panda.fk_jacobian(torch.tensor([0.0] * 6 + [float("inf")]))
    with pytest.raises(ValueError, match="end_link 'no_such_link'"):
        Panda("no_such_link")
    with pytest.raises(ValueError, match="7 arm joints"):
        Panda("panda_link4")
    with pytest.raises(ValueError, match="use SerialChain.from_urdf"):
        SerialChain(panda_urdf_path(), "panda_hand")


def test_planar_fk_jacobian_matches_fk_and_jacobian():
    arm = PlanarArm([0.5, 0.4, 0.3])
    q = torch.randn(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(11))
    p, a, J = arm.fk_jacobian(q)
    p2, a2 = arm.fk(q)
    assert torch.allclose(p, p2, atol=1e-15) and torch.equal(a, a2)
    assert torch.allclose(J, arm.jacobian(q))


# ----------------------------------------------------------------------------- fused kernel

PRISMATIC_ARM_URDF = """<robot name="slider_arm">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="tool"/>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="a"/>
    <origin xyz="0.1 0.0 0.2" rpy="0.2 0.1 -0.3"/>
    <axis xyz="1 1 0"/>
    <limit lower="-0.5" upper="0.5" effort="1" velocity="1"/>
  </joint>
  <joint name="turn" type="revolute">
    <parent link="a"/><child link="b"/>
    <origin xyz="0.0 0.3 0.0" rpy="0.0 0.7 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/>
  </joint>
  <joint name="fixed_mid" type="fixed">
    <parent link="b"/><child link="c"/>
    <origin xyz="0.2 0.0 0.05" rpy="1.0 0.0 0.5"/>
  </joint>
  <joint name="lift" type="prismatic">
    <parent link="c"/><child link="tool"/>
    <origin xyz="0.0 0.0 0.1" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.3" effort="1" velocity="1"/>
  </joint>
</robot>
"""


@pytest.mark.parametrize("name", ["panda", "panda_grasptarget", "skew_arm", "prismatic"])
def test_fused_kernel_matches_pytorch_kinematics(name):
    """The fused kernel against pytorch-kinematics' own FK and Jacobian on the same parsed chain."""
    if name == "prismatic":
        robot = SerialChain(PRISMATIC_ARM_URDF, "tool")
        lower, upper = robot.joint_limits
        assert robot._kernel.kinds == ("prismatic", "revolute", "prismatic")
    elif name == "panda_grasptarget":
        robot = Panda("panda_grasptarget")
        lower, upper = robot.joint_limits
    else:
        robot, lower, upper = chain_and_box(name)
    q = random_q((300,), lower, upper, seed=21)
    position, rotation, jac = robot.fk_jacobian(q)
    ref_jac, ref_pose = robot.pk_chain.jacobian(q, ret_eef_pose=True)
    torch.testing.assert_close(position, ref_pose[:, :3, 3], atol=1e-12, rtol=0)
    torch.testing.assert_close(rotation, ref_pose[:, :3, :3], atol=1e-12, rtol=0)
    torch.testing.assert_close(jac, ref_jac, atol=1e-12, rtol=0)
    # float32 follows q and stays close.
    p32, r32, j32 = robot.fk_jacobian(q.float())
    assert p32.dtype == r32.dtype == j32.dtype == torch.float32
    torch.testing.assert_close(j32.double(), jac, atol=2e-5, rtol=0)


def test_fused_kernel_second_derivatives_match_finite_differences(panda):
    """Plain torch operations: autograd differentiates the kernel twice (pytorch-kinematics' backward could not)."""
    q = random_q((2,), *panda.joint_limits, seed=8).requires_grad_(True)
    (hessian_row,) = torch.autograd.grad(panda.jacobian(q)[:, 0, 3].sum(), q)  # d J[0, 3] / dq
    h = 1e-6
    steps = h * torch.eye(7, dtype=torch.float64)
    fd = (
        panda.jacobian(q.detach().unsqueeze(-2) + steps)[..., 0, 3]
        - panda.jacobian(q.detach().unsqueeze(-2) - steps)[..., 0, 3]
    ) / (2 * h)
    torch.testing.assert_close(hessian_row, fd, atol=1e-7, rtol=0)
    assert hessian_row.abs().max() > 1e-3
