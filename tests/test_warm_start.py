"""Warm starts from demonstrations with joint states: alignment with the solver's time index,
and a lower cost than zero commands within the same iterations on a strongly weighted problem."""

import math

import pytest
import torch

from torchgeom import PlanarArm, Skill, ilqr, systems_2d
from torchgeom.control import rollout
from torchgeom.control.residuals import object_frame
from torchgeom.control.warm_start import demonstration_commands

F64 = torch.float64
ARM = PlanarArm([0.5, 0.4, 0.3])
OBJECT = (torch.tensor([0.1, 0.7], dtype=F64), torch.tensor(0.2, dtype=F64))


def _joint_demonstrations(g: torch.Generator, M: int = 4, T: int = 50) -> torch.Tensor:
    """Smooth joint trajectories ``(M, T, 3)``: each from its own start to its own goal."""
    s = torch.linspace(0, 1, T, dtype=F64)[None, :, None]
    start = torch.tensor([0.6, 1.2, 0.8], dtype=F64) + 0.02 * torch.randn(M, 1, 3, dtype=F64, generator=g)
    goal = torch.tensor([1.4, 0.6, -0.3], dtype=F64) + 0.005 * torch.randn(M, 1, 3, dtype=F64, generator=g)
    return start + (goal - start) * (3 * s**2 - 2 * s**3)


@pytest.mark.parametrize("shift", ["offset", "fade"])
def test_commands_replay_the_demonstrations_from_the_start(shift, generator):
    d = _joint_demonstrations(generator)
    q0 = torch.randn(2, 3, dtype=F64, generator=generator)
    u = demonstration_commands(d, q0, dt=0.1, shift=shift)
    assert u.shape == (2, 4, 50, 3)
    for b in range(2):
        q = rollout(q0[b].expand(4, 3), u[b], 0.1)  # states q_1 .. q_T
        s = torch.ones(50, 1, dtype=F64) if shift == "offset" else 1 - torch.arange(50, dtype=F64)[:, None] / 49
        expected = d + s * (q0[b] - d[:, :1])  # q_{t+1} = d_t + s_t (q0 - d_0)
        torch.testing.assert_close(q, expected, rtol=0, atol=1e-12)
    assert u[:, :, 0].abs().max() < 1e-12  # q_1 = q0: the first reference is the demonstrations' start
    if shift == "fade":  # the plan ends at the demonstrations' final states
        torch.testing.assert_close(rollout(q0[0].expand(4, 3), u[0], 0.1)[:, -1], d[:, -1], rtol=0, atol=1e-12)


def test_commands_resample_to_the_horizon_and_validate(generator):
    d = _joint_demonstrations(generator, M=2, T=11)
    q0 = d[0, :1]
    u = demonstration_commands([d[0], d[1]], q0, dt=0.5, horizon=21, shift="offset")
    q = rollout(q0.expand(2, 3), u[0], 0.5)
    torch.testing.assert_close(q[:, ::2], d + (q0 - d[:, :1]), rtol=0, atol=1e-12)  # every other step a sample
    with pytest.raises(ValueError, match="joint_states\\[0\\]"):
        demonstration_commands(d[:, :, :2], q0, dt=0.1)
    with pytest.raises(ValueError, match="shift"):
        demonstration_commands(d, q0, dt=0.1, shift="nearest")
    with pytest.raises(ValueError, match="horizon"):
        demonstration_commands(d, q0, dt=0.1, horizon=1)


def test_warm_start_beats_zero_commands_on_a_strongly_weighted_problem(generator):
    d = _joint_demonstrations(generator)
    p, a = object_frame(*ARM.fk(d), *OBJECT)
    # A tight floor (0.1 mm, 0.1 mrad) on nearly noiseless demonstrations: precisions up to ~1e8.
    skill = Skill.fit(p, a, systems_2d(), 6, floor=(2e-4, 1e-4), joint_states=d)
    q0 = d[:, 0] + 0.05 * torch.randn(4, 3, dtype=F64, generator=generator)
    residual, precision = skill.residual(ARM, "selected", *OBJECT)
    assert torch.linalg.eigvalsh(precision).max() > 1e6  # strongly weighted indeed
    starts = skill.warm_start(q0, dt=0.1)  # (B, M, T, D)
    assert starts.shape == (4, 4, skill.n_steps, 3)
    kw = dict(horizon=skill.n_steps, dt=0.1, control_weight=0.1, precision=precision, max_iter=3, compute_gains=False)
    cold = ilqr(residual, q0, **kw)
    warm = ilqr(residual, q0, u_init=starts[torch.arange(4), torch.arange(4)], **kw)  # each its own demonstration
    assert (warm.cost < 0.1 * cold.cost).all(), (warm.cost, cold.cost)


def test_skill_warm_start_needs_joint_states(generator):
    d = _joint_demonstrations(generator)
    p, a = object_frame(*ARM.fk(d), *OBJECT)
    with pytest.raises(ValueError, match="joint_states"):
        Skill.fit(p, a, systems_2d(), 2).warm_start(d[:, 0], dt=0.1)
    with pytest.raises(ValueError, match="one trajectory per demonstration"):
        Skill.fit(p, a, systems_2d(), 2, joint_states=d[:2])
    assert math.isfinite(Skill.fit(p, a, systems_2d(), 2, joint_states=list(d)).warm_start(d[:, 0], 0.1).sum().item())


def test_joint_states_resample_to_the_longest_by_default_and_name_a_bad_trajectory():
    from torchgeom.demonstrations import resample_joint_states

    short = torch.tensor([[0.0, 1.0], [2.0, 3.0]], dtype=torch.float64)  # 2 steps
    long = torch.linspace(0, 1, 5, dtype=torch.float64)[:, None].expand(5, 2)
    out = resample_joint_states([short, long])
    assert out.shape == (2, 5, 2)
    # linear interpolation: the short trajectory's midpoint at step 2 of 5
    torch.testing.assert_close(out[0, 2], torch.tensor([1.0, 2.0], dtype=torch.float64), rtol=0, atol=1e-15)
    torch.testing.assert_close(out[1], long, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"joint_states\[1\] must be a \(T_m >= 2, 2\) tensor like joint_states\[0\]"):
        resample_joint_states([short, torch.zeros(4, 3, dtype=torch.float64)])
    with pytest.raises(ValueError, match=r"joint_states\[0\] must be a \(T_m >= 2, 7\) tensor \(D from q0\)"):
        resample_joint_states([short], 4, dof=7)
    with pytest.raises(ValueError, match="at least one demonstration"):
        resample_joint_states([])
