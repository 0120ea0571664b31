"""Bad inputs that used to escape from deep inside torch (or pass silently) raise errors naming the argument."""

import pytest
import torch

from torchgeom import Cartesian2D, Euclidean, ManifoldGaussian, PhaseModel, PlanarArm, Skill, ilqr, systems_2d
from torchgeom.control.residuals import PoseResidual

F64 = torch.float64
ARM = PlanarArm([0.5, 0.4, 0.3])
T = 5


def _residual(object_position=None):
    system = Cartesian2D()
    means = system.encode(torch.tensor([0.5, 0.2], dtype=F64), torch.tensor(0.3, dtype=F64)).expand(T, 4)
    return PoseResidual(ARM, system, means, object_position)


def _eye_precision(r=3):
    return torch.eye(r, dtype=F64).expand(T, r, r)


def _planar_demos():
    t = torch.linspace(0, 1, 20, dtype=F64)
    pos = torch.stack((0.5 - 0.3 * t, 0.2 * t), -1).expand(4, 20, 2) + 0.01 * torch.randn(4, 20, 2, dtype=F64)
    return pos, (0.3 * t).expand(4, 20) + 0.01 * torch.randn(4, 20, dtype=F64)


def test_object_position_of_another_batch_than_q0_names_it():
    residual = _residual(torch.zeros(5, 2, dtype=F64))  # 5 object poses, 4 problems
    with pytest.raises(ValueError, match=r"object_position.*must have B = 4"):
        ilqr(residual, torch.zeros(4, 3, dtype=F64), T, 0.1, 0.1, _eye_precision())


def test_jacobian_of_another_dtype_than_q0_is_a_type_error():
    inner = _residual()

    class Float32Jacobian:
        def __call__(self, q):
            return inner(q)

        def jacobian(self, q):
            f, J = inner.jacobian(q)
            return f, J.float()

    with pytest.raises(TypeError, match=r"residual.jacobian must return f and J of dtype torch.float64.*torch.float32"):
        ilqr(Float32Jacobian(), torch.zeros(2, 3, dtype=F64), T, 0.1, 0.1, _eye_precision())


def test_empty_precision_is_refused():
    with pytest.raises(ValueError, match=r"precision must have shape .* r >= 1, got \(5, 0, 0\)"):
        ilqr(lambda q: q[..., :0], torch.zeros(2, 3, dtype=F64), T, 0.1, 0.1, torch.zeros(T, 0, 0, dtype=F64))


@pytest.mark.parametrize("n_phases", [True, 2.0, "2"])
def test_n_phases_must_be_an_int_not_a_bool(n_phases):
    pos, ang = _planar_demos()
    with pytest.raises(ValueError, match=r"n_phases must be"):
        Skill.fit(pos, ang, systems_2d(), n_phases)
    with pytest.raises(ValueError, match=r"n_phases must be an int in \[1, T = 20\]"):
        PhaseModel.fit(pos, n_phases)


@pytest.mark.parametrize("value", ["1", None, True])
def test_numbers_given_as_strings_or_bools_name_the_argument(value):
    pos, ang = _planar_demos()
    if value is not None:
        with pytest.raises(TypeError, match=r"tie_margin must be a real number"):
            Skill.fit(pos, ang, systems_2d(), 2, tie_margin=value)
    with pytest.raises(TypeError, match=r"reg must be a real number"):
        Skill.fit(pos, ang, systems_2d(), 2, reg=value if value is not None else "a")
    with pytest.raises(TypeError, match=r"reg must be a real number"):
        ManifoldGaussian.fit(Euclidean(2), pos[0], reg="a")
    with pytest.raises(TypeError, match=r"reg must be a real number"):
        PhaseModel.fit(pos, 2, reg="a")


def test_negative_margins_and_regularisations_are_value_errors():
    pos, ang = _planar_demos()
    with pytest.raises(ValueError, match=r"tie_margin must be a finite number >= 0, got -1.0"):
        Skill.fit(pos, ang, systems_2d(), 2, tie_margin=-1)
    with pytest.raises(ValueError, match=r"reg must be a finite number >= 0, got inf"):
        ManifoldGaussian.fit(Euclidean(2), pos[0], reg=float("inf"))


def test_column_weights_are_refused_not_broadcast_to_n_gaussians():
    """Weights (N, 1) used to broadcast against (N, d) samples into N uniform weightings: N Gaussians."""
    x = torch.randn(10, 3, dtype=F64)
    w = torch.rand(10, dtype=F64)
    with pytest.raises(ValueError, match=r"weights must have shape \(\.\.\., N\) with N = 10 .* got \(10, 1\)"):
        ManifoldGaussian.fit(Euclidean(3), x, w[:, None])
    with pytest.raises(ValueError, match=r"N = 10"):
        Euclidean(3).mean(x, w[:, None])
    # The (N,) weights it meant: one Gaussian, the weighted moments.
    g = ManifoldGaussian.fit(Euclidean(3), x, w, reg=0.0)
    mean = (w[:, None] * x).sum(0) / w.sum()
    torch.testing.assert_close(g.mean, mean)
    torch.testing.assert_close(g.cov, torch.einsum("n,ni,nj->ij", w, x - mean, x - mean) / w.sum())
