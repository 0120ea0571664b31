"""Dwell references at key steps inside the horizon (``Skill.fit(anchors=...)``)."""

import math

import pytest
import torch

from torchgeom import PlanarArm, Skill, ilqr, systems_2d
from torchgeom.control import residuals

F64 = torch.float64
T, KEY = 40, 24  # steps; the step at which every demonstration is at the grasp


def _reach_grasp_retreat(g, M=4):
    """Planar demonstrations ``(M, T, 2)``, ``(M, T)``: from a spread of starts to a grasp point at
    ``(0.3, 0)`` reached at step ``KEY``, then back out along +y; pointing down (-y)."""
    s = torch.linspace(0, 1, KEY + 1, dtype=F64)[None, :, None]
    start = torch.tensor([0.5, 0.4], dtype=F64) + 0.1 * torch.randn(M, 1, 2, dtype=F64, generator=g)
    grasp = torch.tensor([0.3, 0.0], dtype=F64)
    reach = (1 - s) * start + s * grasp
    up = torch.linspace(0, 0.3, T - KEY, dtype=F64)[1:]
    retreat = grasp + torch.stack((torch.zeros_like(up), up), -1)
    positions = torch.cat((reach, retreat.expand(M, -1, -1)), 1) + 1e-3 * torch.randn(M, T, 2, dtype=F64, generator=g)
    angles = -math.pi / 2 + 0.05 * torch.randn(M, T, dtype=F64, generator=g)
    return positions, angles


@pytest.mark.parametrize("references", ["stepwise", "blended"])
def test_anchor_steps_take_the_key_states_mean_and_keep_the_rest(references, generator):
    pos, ang = _reach_grasp_retreat(generator)
    base = Skill.fit(pos, ang, systems_2d(), 3, references=references)
    skill = Skill.fit(pos, ang, systems_2d(), 3, references=references, anchors=[(KEY, 5), (8, 1)])
    window = torch.zeros(T, dtype=torch.bool)
    window[KEY - 4 : KEY + 1] = True
    window[8] = True
    assert skill.anchors == [(KEY, 5), (8, 1)]
    for n in range(2):
        ref, old = skill.references[n], base.references[n]
        torch.testing.assert_close(ref.means[~window], old.means[~window], rtol=0, atol=0)
        torch.testing.assert_close(ref.covs, old.covs, rtol=0, atol=0)
    assert torch.equal(skill.selected, base.selected)
    # Independent references of the means at the key step: the average position and heading
    # (Cartesian), the average radius and polar angle (polar). Angles within a half circle of
    # each other have their Frechet mean on S^1 at the average of the unwrapped angles.
    cart = skill.references[0].means[KEY - 4 : KEY + 1]
    heading = ang[:, KEY].mean()
    for row in cart:
        torch.testing.assert_close(row[:2], pos[:, KEY].mean(0), rtol=0, atol=1e-12)
        torch.testing.assert_close(row[2:], torch.stack((heading.cos(), heading.sin())), rtol=0, atol=1e-9)
    torch.testing.assert_close(skill.references[0].means[8, :2], pos[:, 8].mean(0), rtol=0, atol=1e-12)
    polar = skill.references[1].means[KEY]
    radius = pos[:, KEY].norm(dim=-1)
    phi = torch.atan2(pos[:, KEY, 1], pos[:, KEY, 0])
    torch.testing.assert_close(polar[2], radius.mean(), rtol=0, atol=1e-9)  # (cos phi, sin phi, rho, ...)
    torch.testing.assert_close(polar[:2], torch.stack((phi.mean().cos(), phi.mean().sin())), rtol=0, atol=1e-9)
    # The phase means average the grasp with the approach and the retreat: far from it.
    assert (base.references[0].means[KEY, :2] - pos[:, KEY].mean(0)).norm() > 0.03


def test_a_terminal_reference_is_the_anchor_at_the_last_step(generator):
    pos, ang = _reach_grasp_retreat(generator)
    terminal = Skill.fit(pos, ang, systems_2d(), 3, terminal_steps=4)
    anchored = Skill.fit(pos, ang, systems_2d(), 3, anchors=[(T - 1, 4)])
    for a, b in zip(terminal.references, anchored.references):
        torch.testing.assert_close(a.means, b.means, rtol=0, atol=1e-12)
        torch.testing.assert_close(a.covs, b.covs, rtol=0, atol=0)


def test_the_plan_is_at_the_grasp_at_the_anchored_step(generator):
    """A reach, grasp and retreat: without an anchor the plan passes the grasp centimetres off
    (the phase mean averages it with the approach); an anchor with the phase's covariance pulls
    it closer, one with the key states' own covariance puts it on the grasp."""
    pos, ang = _reach_grasp_retreat(generator)
    arm = PlanarArm([0.5, 0.4, 0.3])
    g = torch.Generator().manual_seed(3)
    q0 = torch.tensor([0.4, 1.2, 0.8], dtype=F64) + 0.1 * torch.randn(6, 3, dtype=F64, generator=g)
    obj_pos = torch.tensor([0.2, -0.1], dtype=F64) + 0.05 * torch.randn(6, 2, dtype=F64, generator=g)
    obj_angle = 0.2 * torch.randn(6, dtype=F64, generator=g)
    errors = {}
    for name, options in {
        "none": {},
        "phase": {"anchors": [(KEY, 3)]},
        "key": {"anchors": [(KEY, 3)], "anchor_cov": "key"},
    }.items():
        skill = Skill.fit(pos, ang, systems_2d(), 3, **options)
        residual, precision = skill.residual(arm, "system:0", obj_pos, obj_angle)
        result = ilqr(residual, q0, T, 0.1, 0.1, precision, track_from=5, max_iter=50, compute_gains=False)
        p = residuals.object_frame(*arm.fk(result.q), obj_pos, obj_angle)[0]  # (B, T, 2)
        errors[name] = (p[:, KEY] - pos[:, KEY].mean(0)).norm(dim=-1)
    assert (errors["none"] > 0.05).all(), errors
    assert (errors["phase"] < errors["none"] - 0.03).all(), errors
    assert (errors["key"] < 3e-3).all(), errors


def test_key_covariance_anchors_are_decisions_of_their_own(generator):
    pos, ang = _reach_grasp_retreat(generator)
    skill = Skill.fit(
        pos, ang, systems_2d(), 3, anchors=[(KEY, 3)], anchor_cov="key", terminal_steps=2, terminal_cov="final"
    )
    for n, system in enumerate(skill.systems):
        key = skill.anchor_gaussians[n]
        assert key.mean.shape[0] == 1
        torch.testing.assert_close(
            key.mean[0], system.manifold.mean(system.encode(pos[:, KEY], ang[:, KEY])), rtol=0, atol=1e-12
        )
        torch.testing.assert_close(
            skill.references[n].covs[KEY - 2 : KEY + 1], key.cov.expand(3, -1, -1), rtol=0, atol=0
        )
        torch.testing.assert_close(skill.scores[n, KEY - 2 : KEY + 1], key.logdet().expand(3), rtol=0, atol=1e-12)
        assert skill.regularisation[n].shape[0] == 3 + 1 + 1  # phases, the anchor, the terminal reference
    stability = skill.stability()
    assert stability.labels == ["P1", "P2", "P3", f"a{KEY}", "end"]
    assert f"a{KEY}" in skill.report()
    assert torch.equal(stability.selected[3], skill.selected[KEY])


def test_anchors_survive_saving_and_float32(generator, tmp_path):
    pos, ang = _reach_grasp_retreat(generator)
    skill = Skill.fit(pos, ang, systems_2d(), 3, anchors=[(KEY, 2)])
    loaded = Skill.load(skill.save(tmp_path / "s.pt"))
    assert loaded.anchors == [(KEY, 2)]
    torch.testing.assert_close(loaded.references[1].means, skill.references[1].means, rtol=0, atol=0)
    single = Skill.fit(pos.float(), ang.float(), systems_2d(), 3, anchors=[(KEY, 2)])
    assert single.references[0].means.dtype == torch.float32
    torch.testing.assert_close(
        single.references[0].means[KEY].double(), skill.references[0].means[KEY], rtol=0, atol=1e-5
    )


@pytest.mark.parametrize(
    "anchors, match",
    [
        ([(T, 1)], "0 <= step < T"),
        ([(-1, 1)], "0 <= step < T"),
        ([(5, 0)], "1 <= n <= step"),
        ([(5, 7)], "1 <= n <= step"),
        ([(5.0, 1)], "pairs"),
        ([(True, 1)], "pairs"),
        ([(5,)], "pairs"),
        ([(10, 3), (8, 1)], "overlaps"),
        ([(T - 2, 1)], "overlaps"),  # the terminal steps below are the last 3
    ],
)
def test_bad_anchors(anchors, match, generator):
    pos, ang = _reach_grasp_retreat(generator)
    with pytest.raises(ValueError, match=match):
        Skill.fit(pos, ang, systems_2d(), 3, anchors=anchors, terminal_steps=3)


def test_bad_anchor_cov(generator):
    pos, ang = _reach_grasp_retreat(generator)
    with pytest.raises(ValueError, match="anchor_cov"):
        Skill.fit(pos, ang, systems_2d(), 3, anchors=[(KEY, 2)], anchor_cov="final")


def test_zero_spread_names_the_floor_and_the_way_out():
    pos = torch.zeros(2, 10, 2, dtype=F64)
    ang = torch.zeros(2, 10, dtype=F64)
    with pytest.raises(ValueError, match="object's origin.*floor=None"):
        Skill.fit(pos, ang, systems_2d(), 2)


def test_counts_read_from_numpy_arrays_are_ints_and_bools_are_not(generator):
    import numpy as np

    pos, ang = _reach_grasp_retreat(generator)
    plain = Skill.fit(pos, ang, systems_2d(), 3, anchors=[(KEY, 5)], terminal_steps=2)
    steps = np.array([KEY, 5, 2, 3])  # e.g. a close step read from a recording
    skill = Skill.fit(pos, ang, systems_2d(), steps[3], anchors=[(steps[0], steps[1])], terminal_steps=steps[2])
    assert skill.anchors == [(KEY, 5)] and all(type(v) is int for v in skill.anchors[0])
    assert type(skill.phases.n_phases) is int
    for a, b in zip(skill.references, plain.references):
        torch.testing.assert_close(a.means, b.means, rtol=0, atol=0)
    with pytest.raises(ValueError, match="anchors must be pairs"):
        Skill.fit(pos, ang, systems_2d(), 3, anchors=[(KEY, True)])
    with pytest.raises(ValueError, match="terminal_steps must be an int"):
        Skill.fit(pos, ang, systems_2d(), 3, terminal_steps=np.bool_(True))
