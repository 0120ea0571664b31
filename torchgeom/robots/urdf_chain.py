"""Serial robots described by a URDF, through pytorch-kinematics.

``SerialChain`` parses the URDF with pytorch-kinematics and evaluates it with the
fused kernel of :mod:`torchgeom.robots.kinematics`, behind the library's conventions:
any leading batch shape, dtype and device following ``q``, poses as
``(position (..., 3), rotation (..., 3, 3))`` of the end link in the robot's base
frame, and the geometric Jacobian ``(..., 6, dof)``. The parsed
``pytorch_kinematics.SerialChain`` stays available as :attr:`SerialChain.pk_chain`
(the reference of the tests).

``Panda`` is the Franka Panda of PyBullet's data package: the very file PyBullet
loads, so planning and simulation share one kinematic description.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import numpy as np
import torch
import yourdfpy
from torch import Tensor

from torchgeom.checks import as_float_tensor, check_finite, check_last_dim
from torchgeom.robots.kinematics import ChainKernel

if TYPE_CHECKING:
    import pytorch_kinematics as pk

__all__ = [
    "SerialChain",
    "Panda",
    "panda_urdf_path",
    "PANDA_PYBULLET_ARM_JOINTS",
    "PANDA_PYBULLET_LINKS",
]

# Tags PyBullet understands and urdf_parser_py does not: reported, then ignored.
_HARMLESS_TAGS = ('Unknown tag "material"', 'Unknown tag "contact"')


@contextlib.contextmanager
def _quiet_urdf_parser() -> Iterator[None]:
    """Drop urdf_parser_py's reports of harmless unknown tags; pass every other report on."""
    try:
        from pytorch_kinematics.urdf_parser_py.xml_reflection import core
    except ImportError:  # another pytorch-kinematics layout: leave its reports alone
        yield
        return
    original: Callable[[str], None] = core.on_error

    def on_error(message: str) -> None:
        if not message.startswith(_HARMLESS_TAGS):
            original(message)

    core.on_error = on_error
    try:
        yield
    finally:
        core.on_error = original


def _exact_offsets(chain: pk.Chain, robot: yourdfpy.URDF) -> None:
    """Replace the frame offsets and joint axes of a parsed tree by float64 ones, in place.

    pytorch-kinematics converts URDF origins through float32 (errors of 1e-8 to
    1e-7 m and rad that survive ``.to(torch.float64)``), and gives a revolute joint
    without an ``<axis>`` the z axis where the URDF specification (and PyBullet)
    says x. yourdfpy reads the URDF's numbers in float64 with the specification's
    defaults, so that a float64 chain is exact to float64 rounding. URDF links have
    no origin of their own: their offsets are the identity.
    """
    import pytorch_kinematics.transforms as tf

    joints = robot.joint_map
    for name in chain.get_frame_names(exclude_fixed=False):
        frame = chain.find_frame(name)
        joint = joints.get(frame.joint.name)
        if joint is not None:
            origin = None if joint.origin is None else torch.from_numpy(np.asarray(joint.origin, dtype=np.float64))
            frame.joint.offset = None if origin is None else tf.Transform3d(matrix=origin[None])
            if frame.joint.joint_type != "fixed":
                axis = torch.from_numpy(np.asarray(joint.axis, dtype=np.float64))
                frame.joint.axis = axis / torch.linalg.vector_norm(axis)
        if frame.link.name in robot.link_map:
            frame.link.offset = None


def _read_urdf(urdf_text: str) -> yourdfpy.URDF:
    """The URDF's kinematic description (no meshes are loaded)."""
    return yourdfpy.URDF.load(
        io.StringIO(urdf_text),
        build_scene_graph=False,
        build_collision_scene_graph=False,
        load_meshes=False,
        load_collision_meshes=False,
    )


class SerialChain:
    """A serial chain of a URDF, from ``base_link`` to ``end_link``.

    Args:
        urdf_text: the URDF document (XML text).
        end_link: name of the end link (the frame whose pose ``fk`` returns).
        base_link: name of the base link; ``None`` for the URDF's root link.
        name: a label for ``repr`` (``from_urdf`` uses the file name).
    """

    def __init__(self, urdf_text: str, end_link: str, base_link: str | None = None, name: str = "") -> None:
        if not isinstance(urdf_text, str):
            raise TypeError(f"urdf_text must be a str, got {type(urdf_text).__name__}")
        if not urdf_text.lstrip().startswith("<"):
            raise ValueError(
                f"urdf_text must be URDF XML text, got {urdf_text[:60]!r}; use SerialChain.from_urdf(path, ...) for a file"
            )
        # pytorch_kinematics imports pyplot (its ik module): imported here, when a chain is
        # built, so that `import torchgeom` loads no plotting library.
        import pytorch_kinematics as pk

        with _quiet_urdf_parser():
            full = pk.build_chain_from_urdf(urdf_text)
            _exact_offsets(full, _read_urdf(urdf_text))
        try:
            chain = pk.SerialChain(full, end_link, base_link or "", dtype=torch.float64)
        except (KeyError, ValueError, AttributeError) as err:
            raise ValueError(
                f"cannot build a serial chain from base_link {base_link!r} to end_link {end_link!r}: {err!r}"
            ) from err
        self._pk_chain = chain
        self._kernel = ChainKernel(chain)
        self._joint_names = tuple(chain.get_joint_parameter_names())
        lower, upper = chain.get_joint_limits()
        self._lower = torch.tensor(lower, dtype=torch.float64)
        self._upper = torch.tensor(upper, dtype=torch.float64)
        self.end_link = end_link
        self.base_link = base_link
        self.name = name

    @classmethod
    def from_urdf(cls, path: str | os.PathLike, end_link: str, base_link: str | None = None) -> SerialChain:
        """Read the URDF file at ``path`` and build the chain ``base_link -> end_link``."""
        with open(path, encoding="utf-8") as handle:
            text = handle.read()
        return cls(text, end_link, base_link, name=os.path.basename(os.fspath(path)))

    @property
    def dof(self) -> int:
        """Number of movable joints in the chain."""
        return len(self._joint_names)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the movable joints, base to tip (the order of ``q``'s last axis)."""
        return self._joint_names

    @property
    def joint_limits(self) -> tuple[Tensor, Tensor]:
        """``(lower (dof,), upper (dof,))`` float64 limits from the URDF (``-inf``/``inf`` if absent)."""
        return self._lower.clone(), self._upper.clone()

    def __repr__(self) -> str:
        label = f"{self.name}: " if self.name else ""
        base = self.base_link or "<root>"
        return f"{type(self).__name__}({label}{base} -> {self.end_link}, dof={self.dof})"

    @property
    def pk_chain(self) -> pk.SerialChain:
        """The float64 CPU ``pytorch_kinematics.SerialChain`` parsed from the URDF (exact offsets)."""
        return self._pk_chain

    def _flatten(self, q: object, check: bool) -> tuple[Tensor, torch.Size]:
        """Validate ``q`` (..., dof) and return it as ``(B, dof)`` plus the batch shape."""
        if check:
            q = as_float_tensor("q", q)
            check_last_dim("q", q, self.dof, f"joint angles of {', '.join(self._joint_names)}")
            check_finite("q", q)
        return q.reshape(-1, self.dof), q.shape[:-1]

    def fk(self, q: Tensor, *, check: bool = True) -> tuple[Tensor, Tensor]:
        """Pose of the end link in the base frame.

        Made of plain torch operations: differentiable by autograd to any order.

        Args:
            q: ``(..., dof)`` joint positions (radians for revolute joints).
            check: validate ``q`` (turn off inside batched solvers, where one
                diverged problem must not raise for the whole batch).

        Returns:
            position ``(..., 3)`` and rotation matrix ``(..., 3, 3)``.
        """
        flat, batch = self._flatten(q, check)
        position, rotation, _ = self._kernel(flat, jacobian=False)
        return position.reshape(*batch, 3), rotation.reshape(*batch, 3, 3)

    def jacobian(self, q: Tensor, *, check: bool = True) -> Tensor:
        """Geometric Jacobian of the end-link origin, in the base frame.

        Args:
            q: ``(..., dof)`` joint positions.
            check: validate ``q``.

        Returns:
            ``(..., 6, dof)``: linear-velocity rows ``(vx, vy, vz)``, then
            angular-velocity rows ``(wx, wy, wz)``.
        """
        return self.fk_jacobian(q, check=check)[2]

    def fk_jacobian(self, q: Tensor, *, check: bool = True) -> tuple[Tensor, Tensor, Tensor]:
        """``fk`` and ``jacobian`` from one forward-kinematics pass.

        Returns:
            position ``(..., 3)``, rotation ``(..., 3, 3)``, Jacobian ``(..., 6, dof)``.
        """
        flat, batch = self._flatten(q, check)
        position, rotation, jac = self._kernel(flat)
        return position.reshape(*batch, 3), rotation.reshape(*batch, 3, 3), jac.reshape(*batch, 6, self.dof)


# PyBullet's indices for the Panda of its data package (joint i moves link i).
PANDA_PYBULLET_ARM_JOINTS: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6)
PANDA_PYBULLET_LINKS: dict[str, int] = {"panda_link8": 7, "panda_hand": 8, "panda_grasptarget": 11}


def panda_urdf_path() -> str:
    """Path of ``franka_panda/panda.urdf`` in PyBullet's data package (the file PyBullet loads)."""
    import pybullet_data

    return os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")


class Panda(SerialChain):
    """The 7-DoF Franka Panda arm of PyBullet's data package, base ``panda_link0``.

    Args:
        end_link: ``"panda_hand"`` (PyBullet link 8, the default) or
            ``"panda_grasptarget"`` (link 11, 0.105 m ahead of the hand, between
            the fingertips); any link of the arm works.
    """

    def __init__(self, end_link: str = "panda_hand") -> None:
        path = panda_urdf_path()
        with open(path, encoding="utf-8") as handle:
            text = handle.read()
        super().__init__(text, end_link, None, name="panda.urdf")
        if self.dof != 7:
            raise ValueError(
                f"end_link must lie beyond the 7 arm joints of the Panda, got {end_link!r} ({self.dof} joints)"
            )
