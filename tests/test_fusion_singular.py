"""Fusion near singular charts: residuals fade with the distance to their chart's singular set,
so demonstrations along the cylindrical axis (top grasps) no longer break the fused cost."""

import math

import torch

from torchgeom import Panda, Skill, ilqr, systems_3d
from torchgeom.control.residuals import PoseResidual
from torchgeom.coordinates import Cylindrical, Polar, Spherical
from torchgeom.rotations import approach_frame, rot_z

F64 = torch.float64
DOWN = approach_frame(torch.tensor([0.0, 0.0, -1.0], dtype=F64))


class Slider:
    """A 3-DoF Cartesian robot: the hand at ``q``, pointing down."""

    dof = 3

    def fk(self, q, *, check=True):
        return q, DOWN.expand(*q.shape[:-1], 3, 3)

    def fk_jacobian(self, q, *, check=True):
        J = torch.zeros(*q.shape[:-1], 6, 3, dtype=q.dtype)
        J[..., :3, :] = torch.eye(3, dtype=q.dtype)
        return q, DOWN.expand(*q.shape[:-1], 3, 3), J


def _top_grasps(g, M=6, T=30, lateral=5e-4):
    """Descents along the object's axis (within ``lateral`` of it), pointing down, yaw scattered."""
    z = torch.linspace(0.45, 0.16, T, dtype=F64)
    xy = (lateral * torch.randn(M, 1, 2, dtype=F64, generator=g)).expand(M, T, 2)
    yaw = 0.05 * torch.randn(M, 1, dtype=F64, generator=g).expand(M, T)
    return torch.cat((xy, z.expand(M, T)[..., None]), -1), rot_z(yaw.cos(), yaw.sin()) @ DOWN


def test_singular_distances(generator):
    p = torch.randn(200, 3, dtype=F64, generator=generator)
    torch.testing.assert_close(Cylindrical().singular_distance(p), p[:, :2].norm(dim=-1))
    torch.testing.assert_close(Polar().singular_distance(p[:, :2]), p[:, :2].norm(dim=-1))
    origin = torch.nn.functional.normalize(torch.randn(3, dtype=F64, generator=generator), dim=0)
    ray = -torch.linspace(0, 6, 60001, dtype=F64)[:, None] * origin  # the centre and the antipodal ray
    brute = torch.cdist(p, ray).min(-1).values
    torch.testing.assert_close(Spherical(origin).singular_distance(p), brute, rtol=0, atol=1e-4)  # grid step 1e-4


def test_faded_residual_jacobian_is_exact_and_bounded_at_the_axis(generator):
    skill = Skill.fit(*_top_grasps(generator), systems_3d(), 2)
    means = skill.references[1].means  # cylindrical
    L = 0.01
    faded = PoseResidual(Slider(), Cylindrical(), means, fade_length=L)
    plain = PoseResidual(Slider(), Cylindrical(), means)
    q = torch.tensor([0.3, 0.2, 0.3], dtype=F64).expand(1, means.shape[0], 3).clone()
    f, J = faded.jacobian(q)
    # Central differences of the faded residual.
    eps = 1e-6
    fd = torch.stack([(faded(q + eps * e) - faded(q - eps * e)) / (2 * eps) for e in torch.eye(3, dtype=F64)], -1)
    torch.testing.assert_close(J, fd, rtol=0, atol=1e-6)
    w = -math.expm1(-((q[0, 0, :2].norm() / L) ** 2).item())
    torch.testing.assert_close(f, w * plain(q))
    norms = []
    for rho in (1e-3, 1e-5, 1e-7):
        near = torch.tensor([rho, 0.0, 0.3], dtype=F64).expand(1, means.shape[0], 3)
        norms.append((plain.jacobian(near)[1].abs().max().item(), faded.jacobian(near)[1].abs().max().item()))
    assert norms[-1][0] > 1e6 * norms[0][0] / 1e4  # unfaded: grows as 1 / rho
    assert max(n[1] for n in norms) < 10 / L  # faded: bounded
    assert all(math.isfinite(n[1]) for n in norms)


def test_fusion_equals_selection_where_the_cylindrical_chart_fades(generator):
    """Along the axis the Cartesian system dominates the selection, and fusion follows it."""
    skill = Skill.fit(*_top_grasps(generator, T=30), systems_3d(), 3, floor=None, reg=1e-6)
    assert (skill.selected == 0).all(), skill.report()
    q0 = torch.tensor([[0.3, 0.2, 0.5], [-0.2, 0.25, 0.3]], dtype=F64)
    plans = {s: _solve(skill, s, q0) for s in ("selected", "fusion")}
    unfaded = _solve(skill, "fusion", q0, fade=0.0)
    assert all(r == "converged" for p in plans.values() for r in p.reason)
    end = {s: p.q[:, -1] for s, p in plans.items()}
    assert (end["fusion"] - end["selected"]).abs().max() < 2e-4
    assert (unfaded.q[:, -1] - end["selected"]).abs().max() > 2 * (end["fusion"] - end["selected"]).abs().max()


def _solve(skill, strategy, q0, **options):
    residual, precision = skill.residual(Slider(), strategy, **options)
    return ilqr(residual, q0, skill.n_steps, 0.1, 0.1, precision, track_from=5, max_iter=50, compute_gains=False)


def test_fusion_of_top_grasps_on_the_panda_converges(generator):
    """The trial's failure: top grasps within 0.5 mm of the axis, the regularisation 1e-6, every
    fused plan ended "singular step" before the residuals faded."""
    panda = Panda()
    skill = Skill.fit(*_top_grasps(generator, T=20), systems_3d(), 3, floor=None, reg=1e-6)
    home = torch.tensor([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.785], dtype=F64)
    q0 = home + 0.1 * torch.randn(2, 7, dtype=F64, generator=generator)
    residual, precision = skill.residual(panda, "fusion", torch.tensor([0.5, 0.0, 0.0], dtype=F64))
    # The default Levenberg-Marquardt damping needs about 33 iterations here (Gauss-Newton 18).
    result = ilqr(
        residual,
        q0,
        20,
        0.1,
        0.1,
        precision,
        track_from=5,
        joint_limits=panda.joint_limits,
        max_iter=60,
        compute_gains=False,
    )
    assert result.reason == ["converged", "converged"], result.reason
    assert (result.cost < 10).all(), result.cost
