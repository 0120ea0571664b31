"""Loading a skill file checks the skill's attributes: a missing or mangled field is refused
with an error naming the file and the field, not an AttributeError deep in a later call."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

from torchgeom import Skill, systems_2d
from torchgeom.skill_io import encode

F64 = torch.float64


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A planar skill with joint states and a terminal reference, saved once; its payload."""
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, 20, dtype=F64)
    pos = torch.stack((0.5 - 0.3 * t, 0.1 * t), -1) + 0.01 * torch.randn(4, 20, 2, dtype=F64, generator=g)
    ori = math.pi + 0.05 * torch.randn(4, 20, dtype=F64, generator=g)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        skill = Skill.fit(pos, ori, systems_2d(), 2, terminal_steps=3, joint_states=torch.zeros(4, 20, 3, dtype=F64))
    path = skill.save(tmp_path_factory.mktemp("skill") / "s.pt")
    return skill, torch.load(path, weights_only=True)


def _load_with(tmp_path, payload, name, value=None, drop=False):
    state = dict(payload["state"])
    if drop:
        del state[name]
    else:
        state[name] = value
    path = tmp_path / "mangled.pt"
    torch.save({**payload, "state": state}, path)
    return Skill.load(path)


def test_the_checked_fields_are_the_skills_attributes(saved):
    """Premise of the cases below: every field they drop is one the skill holds."""
    skill, payload = saved
    assert set(payload["state"]) == set(vars(skill))


@pytest.mark.parametrize(
    "name",
    [
        "systems",
        "h",
        "phases",
        "gaussians",
        "terminal",
        "references",
        "regularisation",
        "scores",
        "criterion",
        "tie_margin",
        "demonstrations",
        "joint_states",
        "scale",
    ],
)
def test_a_missing_field_is_named(saved, tmp_path, name):
    _, payload = saved
    with pytest.raises(ValueError, match=rf"mangled\.pt: field 'state\.{name}' is missing"):
        _load_with(tmp_path, payload, name, drop=True)


def _cases(skill):
    """(field, encoded replacement, what the message must say)."""
    other = encode(skill.references[:1], "x")  # one system's references where there are two
    return [
        ("h", "uniform", r"state\.h: expected a floating tensor \(K, T\), got 'uniform'"),
        ("h", torch.ones(2, 20, dtype=torch.int64), r"state\.h: expected a floating tensor"),
        ("h", skill.h[0], r"state\.h: expected a floating tensor \(K, T\), got \(20,\)"),
        ("scores", skill.scores[:, :5], r"state\.scores: expected a floating tensor \(2, 20\), got \(2, 5\)"),
        ("scores", skill.scores[:1], r"state\.scores: expected a floating tensor \(2, 20\), got \(1, 20\)"),
        ("systems", [], r"state\.systems: expected a non-empty list of coordinate systems"),
        ("systems", [1.0, 2.0], r"state\.systems: expected a non-empty list of coordinate systems"),
        ("references", other, r"state\.references: expected a list of 2 References of 20 steps"),
        ("gaussians", encode(skill.gaussians[:1], "x"), r"state\.gaussians: expected a list of 2 ManifoldGaussian"),
        ("terminal", "none", r"state\.terminal: expected None or a list of 2 ManifoldGaussian"),
        ("phases", encode(skill.gaussians[0], "x"), r"state\.phases: expected a PhaseModel with K components"),
        ("criterion", "bic", r"state\.criterion: expected 'logdet' or 'likelihood', got 'bic'"),
        ("terminal_cov", "full", r"state\.terminal_cov: expected 'phase' or 'final', got 'full'"),
        ("tie_margin", -1.0, r"state\.tie_margin: expected a number >= 0, got -1\.0"),
        ("tie_margin", True, r"state\.tie_margin: expected a number >= 0"),
        ("scale", "1", r"state\.scale: expected a number, got '1'"),
        (
            "demonstrations",
            encode((skill.demonstrations[0][:, :5], skill.demonstrations[1]), "x"),
            r"state\.demonstrations: expected a tuple \(positions \(M, 20, p\), orientations\)",
        ),
        (
            "joint_states",
            skill.joint_states[0],
            r"state\.joint_states: expected None or a floating tensor \(M, 20, D\)",
        ),
        ("regularisation", [torch.zeros(3)] * 2, r"state\.regularisation: expected a list of 2 floating tensors"),
    ]


def test_a_mangled_field_is_named_with_what_was_expected(saved, tmp_path):
    skill, payload = saved
    for name, value, message in _cases(skill):
        with pytest.raises(ValueError, match=r"mangled\.pt: " + message):
            _load_with(tmp_path, payload, name, value)


def test_optional_fields_may_be_none(saved, tmp_path):
    skill, payload = saved
    loaded = _load_with(tmp_path, payload, "joint_states", None)
    assert loaded.joint_states is None and torch.equal(loaded.selected, skill.selected)


def test_a_file_from_before_anchors_loads_and_reports(saved, tmp_path):
    """Skill files written before anchors and the symmetry existed lack their fields: a skill
    without anchors and with no demonstration turned."""
    skill, payload = saved
    state = {
        k: v for k, v in payload["state"].items() if k not in ("anchors", "anchor_gaussians", "turned", "symmetry")
    }
    path = tmp_path / "old.pt"
    torch.save({**payload, "state": state}, path)
    loaded = Skill.load(path)
    assert (
        loaded.anchors == [] and loaded.anchor_gaussians is None and loaded.turned is None and loaded.symmetry is None
    )
    assert loaded.report() == skill.report()


# The saved planar skill has 4 demonstrations and 2 systems.
@pytest.mark.parametrize(
    "value", ["garbage", torch.zeros(2, 4), torch.zeros(3, 4, dtype=torch.bool), torch.zeros(2, 6, dtype=torch.bool)]
)
def test_a_mangled_turned_field_is_named(saved, tmp_path, value):
    _, payload = saved
    with pytest.raises(
        ValueError,
        match=r"mangled\.pt: state\.turned: expected None or a boolean tensor \(2, M\), M the demonstrations",
    ):
        _load_with(
            tmp_path,
            {**payload, "state": {**payload["state"], "symmetry": torch.diag(torch.tensor([-1.0, -1, 1]))}},
            "turned",
            value,
        )


@pytest.mark.parametrize(
    "turned, symmetry",
    [
        (None, torch.eye(3)),  # a symmetry without decisions
        (torch.zeros(2, 4, dtype=torch.bool), None),  # decisions without a symmetry
        (torch.zeros(2, 4, dtype=torch.bool), torch.diag(torch.tensor([-1.0, 1, 1]))),  # not a rotation
        (
            torch.zeros(2, 4, dtype=torch.bool),
            torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),
        ),  # a quarter turn: not its own inverse
    ],
)
def test_a_mangled_symmetry_is_refused(saved, tmp_path, turned, symmetry):
    _, payload = saved
    with pytest.raises(
        ValueError,
        match=r"state\.symmetry: expected a rotation \(3, 3\) with S @ S = I where turned is given, else None",
    ):
        _load_with(tmp_path, {**payload, "state": {**payload["state"], "turned": turned}}, "symmetry", symmetry)


@pytest.mark.parametrize("value", ["garbage", [(25, 2)], [(3,)], [(1.5, 2)]])
def test_mangled_anchors_are_named(saved, tmp_path, value):
    _, payload = saved
    with pytest.raises(ValueError, match=r"mangled\.pt: state\.anchors: expected a list of pairs \(step, n\)"):
        _load_with(tmp_path, payload, "anchors", encode(value, "x"))
