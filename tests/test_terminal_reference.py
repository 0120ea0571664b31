"""A terminal reference at the demonstrations' final states: the plan ends where they end."""

import pytest
import torch

from experiments import planar, planar_grasp
from torchgeom import Skill, ilqr, systems_2d, systems_3d
from torchgeom.rotations import approach_frame

F64 = torch.float64


def test_the_planar_grasp_ends_at_the_demonstrated_radius():
    """The last phase's mean radius lies 1.7 cm outside the demonstrations' final radius; with a
    terminal reference the reproductions that reach the grasp end on it."""
    scale = planar.SCALES["metre"]
    task = planar_grasp.make_task(scale, 0)
    positions, angles = task.positions, task.angles
    final_radius = positions[:, -1].norm(dim=-1).mean()
    q0, obj_pos, obj_angle = planar.trial_setups(task, 0, 8)  # the experiment's trials
    arm = scale.arm("pi")
    errors, costs = {}, {}
    for steps in (0, 3):
        skill = Skill.fit(positions, angles, systems_2d(), 3, terminal_steps=steps)
        residual, precision = skill.residual(arm, "system:1", obj_pos, obj_angle)
        result = ilqr(
            residual,
            q0,
            skill.n_steps,
            0.1,
            0.1,
            precision,
            track_from=10,
            joint_limits=arm.joint_limits,
            max_iter=30,
            compute_gains=False,
        )
        p = torch.stack([planar.object_frame(*arm.fk(result.q[b]), obj_pos[b], obj_angle[b])[0][-1] for b in range(8)])
        errors[steps], costs[steps] = (p.norm(dim=-1) - final_radius).abs(), result.cost
    grasped = (costs[0] < 100) & (costs[3] < 100)  # the others end in another basin, far away
    assert grasped.sum() >= 2
    assert (errors[0][grasped] > 0.01).all(), errors[0]
    assert (errors[3][grasped] < 1e-3).all(), errors[3]


def _approaches(g, M=5, T=30):
    x = torch.linspace(0.45, 0.15, T, dtype=F64)[None, :].expand(M, T)
    yz = 0.02 * torch.randn(M, 1, 2, dtype=F64, generator=g).expand(M, T, 2)
    pos = torch.cat((x[..., None], yz + torch.tensor([0.0, 0.1], dtype=F64)), -1)
    pos = pos + 0.002 * torch.randn(M, T, 3, dtype=F64, generator=g)
    return pos, approach_frame(torch.tensor([-1.0, 0.0, 0.0], dtype=F64).expand(M, T, 3))


@pytest.mark.parametrize("references", ["stepwise", "blended"])
def test_terminal_steps_take_the_final_states_mean_and_keep_the_rest(references, generator):
    pos, R = _approaches(generator)
    base = Skill.fit(pos, R, systems_3d(), 3, references=references)
    phase = Skill.fit(pos, R, systems_3d(), 3, references=references, terminal_steps=4)
    final = Skill.fit(pos, R, systems_3d(), 3, references=references, terminal_steps=4, terminal_cov="final")
    for n, system in enumerate(base.systems):
        for skill in (phase, final):
            ref, old = skill.references[n], base.references[n]
            torch.testing.assert_close(ref.means[:-4], old.means[:-4], rtol=0, atol=0)
            torch.testing.assert_close(ref.means[-4:], skill.terminal[n].mean.expand(4, -1), rtol=0, atol=0)
        # The terminal mean is the Frechet mean of the final states (Cartesian: their average).
        x = system.encode(pos[:, -1], R[:, -1])
        torch.testing.assert_close(phase.terminal[n].mean[0], system.manifold.mean(x), rtol=0, atol=1e-10)
        torch.testing.assert_close(phase.references[n].covs, base.references[n].covs, rtol=0, atol=0)
        torch.testing.assert_close(
            final.references[n].covs[-4:], final.terminal[n].cov.expand(4, -1, -1), rtol=0, atol=0
        )
    torch.testing.assert_close(phase.terminal[0].mean[0, :3], pos[:, -1].mean(0), rtol=0, atol=1e-12)
    assert torch.equal(phase.selected, base.selected)  # covariances, hence the selection, unchanged
    assert "end" in final.report() and "end" not in phase.report()
    assert final.stability().labels[-1] == "end"


def test_bad_terminal_options(generator):
    pos, R = _approaches(generator)
    for steps in (-1, 31, 2.0, True):
        with pytest.raises(ValueError, match="terminal_steps"):
            Skill.fit(pos, R, systems_3d(), 3, terminal_steps=steps)
    with pytest.raises(ValueError, match="terminal_cov"):
        Skill.fit(pos, R, systems_3d(), 3, terminal_steps=2, terminal_cov="last")
