"""The simulator's counts and indices: NumPy integers are counts, bools and floats are not, and
a refused one raises an error naming the argument and the expected range; a trial's object pose
noise is its :class:`Perturbation`'s draw."""

from __future__ import annotations

import numpy as np
import pytest

from torchgeom import checks
from torchgeom.sim import Perturbation, World, run_teacher, run_trial, run_trials
from torchgeom.sim.execute import physics_steps

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
PLAN = np.repeat(HOME[None], 4, 0)
DT = 0.05
NUMPY_INTS = (np.int64(2), np.int32(2), np.uint8(2))
NOT_INTS = (True, 2.0, 2.5, np.float64(2.0), "2")


def _solver_failure(**options):
    """A trial whose plan had failed: validated, then scored ``solver`` without running."""
    return run_trial("baseball", PLAN, DT, q_start=HOME, solver_reason="max_iter", **options)


def test_check_int_accepts_numpy_integers_and_refuses_bools_and_floats():
    for value in NUMPY_INTS:
        assert checks.check_int("k", value, 0, 3) == 2 and type(checks.check_int("k", value, 0)) is int
    for value in NOT_INTS:
        with pytest.raises(ValueError, match=r"k must be an int in \[0, 3\], got"):
            checks.check_int("k", value, 0, 3)
    with pytest.raises(ValueError, match=r"k must be an int >= n = 3, got np.int64\(2\)"):
        checks.check_int("k", np.int64(2), 3, low_name="n")
    with pytest.raises(ValueError, match=r"k must be an int in \[0, T - 1 = 3\], got 4"):
        checks.check_int("k", 4, 0, 3, "T - 1")


@pytest.mark.parametrize("value", NUMPY_INTS)
def test_a_trial_takes_numpy_close_steps_and_seeds(value):
    assert _solver_failure(close_step=value, seed=value).reason == "solver"


@pytest.mark.parametrize("value", [True, 2.0, np.float64(1.0)])
def test_a_trial_refuses_a_bool_or_float_close_step(value):
    with pytest.raises(ValueError, match=r"close_step must be an int in \[0, T - 1 = 3\]"):
        _solver_failure(close_step=value)


@pytest.mark.parametrize("value", [*NOT_INTS, -1])
def test_a_trial_refuses_a_seed_that_is_not_a_count(value):
    with pytest.raises(ValueError, match=r"seed must be an int >= 0"):
        _solver_failure(seed=value)


def test_a_trial_takes_a_numpy_dt_and_refuses_a_bool():
    assert _solver_failure().reason == "solver"
    assert run_trial("baseball", PLAN, np.float32(DT), q_start=HOME, solver_reason="max_iter").reason == "solver"
    with pytest.raises(TypeError, match="dt must be a real number"):
        run_trial("baseball", PLAN, True, q_start=HOME, solver_reason="max_iter")


def test_a_batch_takes_numpy_close_steps_seeds_and_workers():
    plans, starts = np.stack([PLAN, PLAN]), np.stack([HOME, HOME])
    kwargs = dict(q_starts=starts, solver_reasons=["max_iter", "max_iter"])
    for closes in (np.array([1, 3]), np.int64(2), None):
        verdicts = run_trials(
            "baseball", plans, DT, close_steps=closes, seeds=np.arange(2), workers=np.int64(1), **kwargs
        )
        assert [v.reason for v in verdicts] == ["solver", "solver"]
    with pytest.raises(ValueError, match=r"close_steps\[1\] must be an int in \[0, T - 1 = 3\], got np.int64\(4\)"):
        run_trials("baseball", plans, DT, close_steps=np.array([1, 4]), **kwargs)
    with pytest.raises(ValueError, match=r"close_steps\[0\] must be an int in \[0, T - 1 = 3\], got True"):
        run_trials("baseball", plans, DT, close_steps=[True, 1], **kwargs)
    with pytest.raises(ValueError, match=r"seeds\[1\] must be an int >= 0, got 1.5"):
        run_trials("baseball", plans, DT, seeds=[0, 1.5], **kwargs)
    with pytest.raises(ValueError, match=r"seeds must hold 2 entries"):
        run_trials("baseball", plans, DT, seeds=np.arange(3), **kwargs)


def test_physics_steps_counts_a_numpy_T_and_names_a_bad_one():
    assert physics_steps(np.int64(3), DT, 1 / 240) == [12, 12, 12]
    for bad in (3.0, True, 0):
        with pytest.raises(ValueError, match=r"T must be an int >= 1"):
            physics_steps(bad, DT, 1 / 240)


def test_world_counts():
    world = World()
    try:
        world.step(np.int64(2))
        world.step(0)
        for bad in (True, 2.0, -1):
            with pytest.raises(ValueError, match=r"n must be an int >= 0"):
                world.step(bad)
        for size in ((2.0, 2), (2, True), (0, 2)):
            with pytest.raises(ValueError, match=r"(width|height) must be an int >= 1"):
                world.camera_image(*size, eye=(1.0, 1.0, 1.0), target=(0.0, 0.0, 0.0))
    finally:
        world.close()
    for bad in (150.5, True, 0):
        with pytest.raises(ValueError, match=r"solver_iterations must be an int >= 1"):
            World(solver_iterations=bad)
    World(solver_iterations=np.int32(50)).close()


@pytest.mark.parametrize("seed", [1.5, True, -1])
def test_the_teacher_names_a_seed_that_is_not_a_count(seed):
    with pytest.raises(ValueError, match=r"seed must be an int >= 0"):
        run_teacher("chips_can", n_demos=1, seed=seed, validate=False)


def test_a_perturbation_checks_its_seed_and_its_ranges():
    p = Perturbation(0.01, 0.1)
    offset, yaw = p.sample(np.int64(4))
    assert np.array_equal(offset, p.sample(4)[0]) and yaw == p.sample(4)[1]
    for bad in (1.5, True, -1):
        with pytest.raises(ValueError, match=r"seed must be an int >= 0"):
            p.sample(bad)
    for kwargs, name in (({"position": -0.01}, "position"), ({"yaw": float("nan")}, "yaw"), ({"yaw": True}, "yaw")):
        with pytest.raises((TypeError, ValueError), match=rf"Perturbation.{name} must be"):
            Perturbation(**kwargs)


def test_a_trial_perturbs_the_object_pose_by_the_perturbations_draw(monkeypatch):
    from torchgeom.sim import execute

    seen = {}

    def simulate(spec, plan, dt, q0, close, position, yaw, record_frames, controller, event):
        seen["pose"] = position, yaw

    monkeypatch.setattr(execute, "_simulate", simulate)
    p = Perturbation(0.01, 0.1)
    run_trial(
        "baseball",
        PLAN,
        DT,
        q_start=HOME,
        object_position=[0.5, 0.1, 0.0],
        object_yaw=0.2,
        seed=np.int64(7),
        perturbation=p,
    )
    offset, turn = p.draw(np.random.default_rng(7))
    position, yaw = seen["pose"]
    assert np.array_equal(position, np.array([0.5, 0.1, 0.0]) + offset) and yaw == 0.2 + turn
    assert np.array_equal(p.perturb([0.5, 0.1, 0.0], 0.2, np.random.default_rng(7))[0], position)
