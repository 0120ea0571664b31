"""Skill files and device/dtype moves: bit-for-bit round trips of every strategy, criterion and
reference mode; the version check; malformed files; float32 plans near float64 ones."""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from conftest import assert_same_tree

from torchgeom import Panda, PlanarArm, Skill, ilqr, systems_2d, systems_3d
from torchgeom.control.residuals import object_frame
from torchgeom.skill_io import SCHEMA_VERSION, encode

F64 = torch.float64
PANDA = Panda()
HOME = torch.tensor([0.0, -0.4, 0.0, -2.2, 0.0, 1.8, math.pi / 4], dtype=F64)
OBJECT_3D = (torch.tensor([0.5, 0.05, 0.1], dtype=F64), torch.eye(3, dtype=F64))
ARM = PlanarArm([0.5, 0.4, 0.3])
OBJECT_2D = (torch.tensor([0.3, 0.6], dtype=F64), torch.tensor(0.3, dtype=F64))
DT = 0.05


def _joint_paths(home: torch.Tensor, spread: float, M: int, T: int, g: torch.Generator) -> torch.Tensor:
    """``(M, T, D)`` smooth joint paths from near ``home`` to spread-out ends (reachable poses)."""
    D = home.shape[0]
    start = home + 0.05 * torch.randn(M, 1, D, dtype=F64, generator=g)
    end = (
        home
        + spread * torch.randn(1, 1, D, dtype=F64, generator=g)
        + 0.03 * torch.randn(M, 1, D, dtype=F64, generator=g)
    )
    s = torch.linspace(0, 1, T, dtype=F64)[None, :, None]
    return start + (3 * s**2 - 2 * s**3) * (end - start)


def _skill(dim: int, criterion: str, references: str, **kw) -> tuple[Skill, object, tuple]:
    """A skill fitted to a robot's own joint paths (so that every pose is reachable)."""
    g = torch.Generator().manual_seed(3)
    if dim == 3:
        robot, obj, q = PANDA, OBJECT_3D, _joint_paths(HOME, 0.4, 5, 30, g)
    else:
        robot, obj, q = ARM, OBJECT_2D, _joint_paths(torch.tensor([0.3, 0.8, 0.5], dtype=F64), 0.6, 5, 30, g)
    p, o = object_frame(*robot.fk(q), *obj)
    systems = systems_3d() if dim == 3 else systems_2d()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # selection-stability warnings: beside the point here
        skill = Skill.fit(p, o, systems, 3, references=references, criterion=criterion, joint_states=q, **kw)
    return skill, robot, obj


def _plan(skill: Skill, robot, obj, strategy: str, dtype=F64, max_iter: int = 3):
    q0 = skill.joint_states[:2, 0].to(dtype) + 0.02  # on the skill's device
    residual, precision = skill.residual(robot, strategy, *(x.to(q0) for x in obj))
    limits = getattr(robot, "joint_limits", None)
    return ilqr(
        residual,
        q0,
        skill.n_steps,
        DT,
        0.1,
        precision,
        track_from=5,
        joint_limits=limits,
        u_init=skill.warm_start(q0, DT),
        max_iter=max_iter,
    )


def _strategies(skill: Skill) -> list[str]:
    return ["selected", "fusion"] + [f"system:{i}" for i in range(len(skill.systems))]


@pytest.mark.parametrize("dim", [2, 3], ids=["planar", "panda"])
@pytest.mark.parametrize("criterion", ["logdet", "likelihood"])
@pytest.mark.parametrize("references", ["stepwise", "blended"])
def test_round_trip_gives_identical_references_selection_residuals_and_plans(dim, criterion, references, tmp_path):
    skill, robot, obj = _skill(dim, criterion, references)
    path = skill.save(tmp_path / "skill.pt", metadata={"note": "x", "starts": torch.ones(2, 3)})
    loaded, metadata = Skill.read(path)
    assert metadata["note"] == "x" and torch.equal(metadata["starts"], torch.ones(2, 3))
    assert_same_tree(encode(vars(skill)), encode(vars(loaded)))
    assert torch.equal(loaded.selected, skill.selected) and loaded.report() == skill.report()
    q = skill.joint_states[:2]
    for strategy in _strategies(skill):
        (r1, p1), (r2, p2) = skill.residual(robot, strategy, *obj), loaded.residual(robot, strategy, *obj)
        assert torch.equal(p1, p2)
        f1, J1 = r1.jacobian(q)
        f2, J2 = r2.jacobian(q)
        assert torch.equal(f1, f2) and torch.equal(J1, J2), strategy
    for strategy in ("selected", "fusion"):
        a, b = _plan(skill, robot, obj, strategy), _plan(loaded, robot, obj, strategy)
        for name in ("u", "q", "cost", "gains", "warm_start"):
            assert torch.equal(getattr(a, name), getattr(b, name)), (strategy, name)
        assert a.reason == b.reason


def test_round_trip_keeps_the_terminal_reference_and_the_warm_starts(tmp_path):
    skill, robot, obj = _skill(3, "logdet", "blended", terminal_steps=4, terminal_cov="final")
    assert skill.terminal is not None
    loaded = Skill.load(skill.save(tmp_path / "s.pt"))
    assert_same_tree(encode(vars(skill)), encode(vars(loaded)))
    q0 = skill.joint_states[:, 0]
    assert torch.equal(skill.warm_start(q0, DT), loaded.warm_start(q0, DT))
    assert torch.equal(skill.stability().flip_factor, loaded.stability().flip_factor)


def test_the_file_is_plain_data(tmp_path):
    skill, _, _ = _skill(2, "logdet", "stepwise")
    payload = torch.load(skill.save(tmp_path / "s.pt"), weights_only=True)  # no pickled classes
    assert payload["schema_version"] == SCHEMA_VERSION and payload["format"] == "torchgeom.skill"
    import torchgeom

    assert payload["package_version"] == torchgeom.__version__
    assert set(payload["state"]) == set(vars(skill))


def test_unknown_schema_version_is_refused_clearly(tmp_path):
    skill, _, _ = _skill(2, "logdet", "stepwise")
    path = skill.save(tmp_path / "s.pt")
    payload = torch.load(path, weights_only=True)
    payload["schema_version"] = 99
    torch.save(payload, path)
    with pytest.raises(ValueError, match=r"s\.pt: schema_version is 99 .*reads schema versions \[1, 2\]"):
        Skill.load(path)


def test_malformed_files_are_refused_naming_the_file_and_the_field(tmp_path):
    skill, _, _ = _skill(2, "logdet", "stepwise")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a skill")
    with pytest.raises(ValueError, match="junk.pt: not a readable torchgeom skill file"):
        Skill.load(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match="other.pt: not a torchgeom skill file"):
        Skill.load(other)
    with pytest.raises(ValueError, match="missing.pt: no such skill file"):
        Skill.load(tmp_path / "missing.pt")
    path = skill.save(tmp_path / "nan.pt")
    payload = torch.load(path, weights_only=True)
    payload["state"]["references"][1]["fields"]["covs"][3, 0, 0] = float("nan")
    torch.save(payload, path)
    with pytest.raises(ValueError, match=r"nan.pt: state.references\[1\].covs: holds NaN"):
        Skill.load(path)


def test_save_refuses_values_it_cannot_store_by_name(tmp_path):
    skill, _, _ = _skill(2, "logdet", "stepwise")
    skill.extra = {"callback": len}  # not print: a Ray driver started earlier in the session replaces it
    with pytest.raises(TypeError, match=r"extra.callback: cannot save a value of type builtin_function_or_method"):
        skill.save(tmp_path / "s.pt")


def _floating_tensors(tree):
    if isinstance(tree, torch.Tensor):
        yield tree
    elif isinstance(tree, dict):
        for v in tree.values():
            yield from _floating_tensors(v)
    elif isinstance(tree, list):
        for v in tree:
            yield from _floating_tensors(v)


#: Measured (max over the plans' joint angles, both criteria): converged float32 plans lie within
#: 3.9e-5 rad (planar, selected), 3.1e-5 rad (Panda, selected) and 3.2e-4 rad (Panda, fusion)
#: of the float64 plans, their costs within 5e-6 relative. The tolerances leave a factor 5.
F32_CASES = [(2, "selected", 2e-4), (3, "selected", 2e-4), (3, "fusion", 2e-3)]


@pytest.mark.parametrize("dim, strategy, tol", F32_CASES, ids=["planar-selected", "panda-selected", "panda-fusion"])
def test_a_float64_skill_moved_to_float32_plans_near_the_float64_plan(dim, strategy, tol, tmp_path):
    skill, robot, obj = _skill(dim, "logdet", "blended")
    reference = _plan(skill, robot, obj, strategy, max_iter=40)
    moved = Skill.load(skill.save(tmp_path / "s.pt"))
    assert moved.to(dtype=torch.float32) is moved
    tensors = list(_floating_tensors(encode(vars(moved))))
    assert tensors and all(t.dtype == torch.float32 for t in tensors)
    assert moved.selected.dtype == torch.int64 and torch.equal(moved.selected, skill.selected)
    residual, precision = moved.residual(robot, strategy, *obj)
    f, J = residual.jacobian(moved.joint_states[:1].float())
    assert precision.dtype == f.dtype == J.dtype == torch.float32
    low = _plan(moved, robot, obj, strategy, dtype=torch.float32, max_iter=40)
    assert low.q.dtype == torch.float32 and low.gains.dtype == torch.float32
    assert all(r == "converged" for r in reference.reason + low.reason), (reference.reason, low.reason)
    error = (low.q.double() - reference.q).abs().max().item()
    assert error < tol, error
    torch.testing.assert_close(low.cost.double(), reference.cost, rtol=5e-5, atol=0.0)


def test_to_keeps_a_float64_skill_and_refuses_integer_dtypes():
    skill, robot, obj = _skill(2, "logdet", "stepwise")
    before = encode(vars(skill))
    skill.to(device="cpu", dtype=F64)
    assert_same_tree(before, encode(vars(skill)))
    with pytest.raises(TypeError, match="dtype must be a floating"):
        skill.to(dtype=torch.int32)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_skill_moved_to_the_gpu_plans_there():
    skill, robot, obj = _skill(3, "logdet", "blended")
    reference = _plan(skill, robot, obj, "selected", max_iter=20)
    skill.to(device="cuda", dtype=torch.float32)
    result = _plan(skill, robot, obj, "selected", dtype=torch.float32, max_iter=20)
    assert result.q.is_cuda and result.q.dtype == torch.float32
    assert (result.q.double().cpu() - reference.q).abs().max().item() < 2e-4
