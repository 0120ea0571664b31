"""Real robots' logs through resampling and alignment: quaternion series whose sign flips,
headings that wrap at +-pi, uneven time stamps, and demonstrations of different lengths and
close steps. None of these may reach the means a skill is fitted to.

The logs are of one known motion (:func:`_motion`), so every resampled pose is checked against
the motion itself at the time the resampling puts it, to interpolation accuracy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchgeom import Skill, demonstrations, systems_2d
from torchgeom.alignment import align_at_close
from torchgeom.manifolds import Sphere
from torchgeom.recordings import Recording
from torchgeom.rotations import quaternion_to_matrix, rotation_error

F64 = torch.float64
AXIS = np.ones(3) / np.sqrt(3)  # matrix_to_quaternion's pivot turns the quaternion's sign at 4 pi / 3 about it
CLOSE_TIME, END_TIME = 1.0, 1.5


def _angle(t: np.ndarray) -> np.ndarray:
    """The hand's rotation angle about :data:`AXIS`: from pi / 2 through pi (t = 0.75) and 4 pi / 3
    (t = 1.25) to 3 pi / 2, so both a canonical hemisphere (w >= 0) and the pivot of
    ``matrix_to_quaternion`` flip the quaternion's sign along it."""
    return math.pi / 2 + (2 * math.pi / 3) * t


def _motion(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions ``(T, 3)``, quaternions ``(T, 4)`` of one continuous sign, joints ``(T, 7)`` at times ``t (T,)``."""
    positions = np.stack((0.4 + 0.1 * np.sin(2 * t), 0.1 * np.cos(3 * t), 0.3 - 0.1 * t), -1)
    half = _angle(t)[:, None] / 2
    quaternions = np.concatenate((np.cos(half), np.sin(half) * AXIS), -1)
    joints = 0.3 * np.sin(t[:, None] + np.arange(7))
    return positions, quaternions, joints


def _log(t: np.ndarray, alternate_signs: bool = False) -> Recording:
    """A recording of :func:`_motion` stamped ``t``, closing at :data:`CLOSE_TIME` (one of the stamps)."""
    positions, quaternions, joints = _motion(t)
    if alternate_signs:  # a logger that writes q and -q in turn: the same rotations
        quaternions = quaternions * (-1.0) ** np.arange(len(t))[:, None]
    return Recording(
        object_name="chips_can",
        time=t,
        joint_positions=joints,
        gripper=(t >= CLOSE_TIME).astype(np.float64),
        ee_position=positions,
        ee_quaternion=quaternions,
        object_position=np.array([0.55, 0.0, 0.125]),
        object_quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
    )


def _aligned_times(before: int, after: int) -> np.ndarray:
    """The times ``(before + after - 1,)`` the alignment puts its steps at: equally spaced up to
    the closing, and from it on."""
    return np.concatenate((np.linspace(0, CLOSE_TIME, before), np.linspace(CLOSE_TIME, END_TIME, after)[1:]))


def _assert_follows_the_motion(aligned, m: int, times: np.ndarray, atol: float) -> None:
    """Row ``m`` of ``aligned`` is :func:`_motion` at ``times``, to ``atol`` (m, rad)."""
    positions, quaternions, joints = (torch.from_numpy(x) for x in _motion(times))
    torch.testing.assert_close(aligned.positions[m], positions, rtol=0, atol=atol)
    torch.testing.assert_close(aligned.joints[m], joints, rtol=0, atol=atol)
    assert float(rotation_error(aligned.rotations[m], quaternion_to_matrix(quaternions)).max()) < atol


# -- quaternion signs --------------------------------------------------------------------
def test_quaternion_sign_flips_do_not_enter_the_rotations():
    """A log at 10 Hz writing q and -q in turn, aligned with one at 20 Hz: resampled (from 11
    to 21 steps before the closing, 6 to 11 after), its rotations follow the motion through
    the angle pi and through the quaternion pivot's sign change, as the other log's do."""
    logs = [
        _log(np.linspace(0, END_TIME, 16), alternate_signs=True),
        _log(np.linspace(0, END_TIME, 31), alternate_signs=True),
    ]
    aligned = align_at_close(logs)
    assert (aligned.close_step, aligned.n_steps) == (20, 31)
    times = _aligned_times(21, 11)
    for m in range(2):
        _assert_follows_the_motion(aligned, m, times, atol=2e-3)  # nlerp over 0.21 rad steps: ~1e-4


# -- planar headings ---------------------------------------------------------------------
def _wrap(angle: torch.Tensor) -> torch.Tensor:
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def _headings_through_pi(T: int = 9, M: int = 3) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Planar demonstrations ``(M, T, 2)`` whose heading turns from pi - 0.4 to pi + 0.4, logged
    wrapped into (-pi, pi], so every one jumps from near pi to near -pi between the same two
    samples; and the unwrapped headings ``(M, T)``."""
    s = torch.linspace(0, 1, T, dtype=F64)
    heading = math.pi - 0.4 + 0.8 * s + 0.03 * torch.arange(M, dtype=F64)[:, None]
    positions = torch.stack((0.5 - 0.2 * s, 0.1 * s), -1) + 0.01 * torch.arange(M, dtype=F64)[:, None, None]
    return positions, _wrap(heading), heading


def test_headings_that_wrap_at_pi_are_resampled_through_pi():
    positions, logged, heading = _headings_through_pi()
    assert (logged.diff(dim=1).abs() > 6).any()  # premise: the log jumps by 2 pi
    _, resampled = demonstrations.prepare(positions, logged, n_steps=33)
    expected = heading[:, :1] + 0.8 * torch.linspace(0, 1, 33, dtype=F64)  # the headings are linear in time
    torch.testing.assert_close(_wrap(resampled - expected), torch.zeros_like(expected), rtol=0, atol=1e-12)
    # Their Frechet mean on the circle at each step, over the demonstrations, stays near pi.
    points = torch.stack((resampled.cos(), resampled.sin()), -1).transpose(0, 1)  # (33, M, 2)
    mean = Sphere(1).mean(points)
    mean_heading = torch.atan2(mean[:, 1], mean[:, 0])
    torch.testing.assert_close(_wrap(mean_heading - expected.mean(0)), torch.zeros(33, dtype=F64), rtol=0, atol=1e-9)


@pytest.mark.parametrize("references", ["stepwise", "blended"])
def test_a_skill_fitted_to_headings_through_pi_keeps_its_references_near_pi(references):
    """Headings resampled through 0 would sweep round the whole circle: the references' mean
    heading would barely move, but their heading's standard deviation would reach ~0.9 rad."""
    positions, logged, _ = _headings_through_pi()
    skill = Skill.fit(positions, logged, systems_2d(), 3, n_steps=33, references=references)
    means, covs = skill.references[0].means, skill.references[0].covs  # Cartesian: (x, y, cos, sin)
    heading = torch.atan2(means[:, 3], means[:, 2])
    assert float(_wrap(heading - math.pi).abs().max()) < 0.45  # the headings span pi +- 0.43
    assert float(covs[:, 2, 2].sqrt().max()) < 0.3  # the phases' spread of headings: ~0.2


# -- uneven time stamps ------------------------------------------------------------------
def _fast_then_slow(rng: np.random.Generator) -> np.ndarray:
    """Stamps at 50 Hz up to 0.6 s, then at 200 Hz to the end, each jittered by up to 1 ms
    (but the start, the closing and the end)."""
    t = np.concatenate((0.02 * np.arange(31), 0.6 + 0.005 * np.arange(1, 181))) + rng.uniform(-1e-3, 1e-3, 211)
    t[[0, 110, 210]] = 0.0, CLOSE_TIME, END_TIME
    return t


def test_uneven_stamps_give_the_poses_of_the_uniformly_sampled_motion():
    """A log at 50 Hz then 200 Hz, aligned with the same motion logged at 100 Hz: both rows
    are the motion at the aligned steps' times, to interpolation accuracy, and so agree."""
    uneven = _fast_then_slow(np.random.default_rng(0))
    logs = [_log(np.linspace(0, END_TIME, 151)), _log(uneven)]
    aligned = align_at_close(logs)
    assert (logs[0].close_step, logs[1].close_step) == (100, 110)
    assert (aligned.close_step, aligned.n_steps) == (110, 211)
    times = _aligned_times(111, 101)
    for m in range(2):
        _assert_follows_the_motion(aligned, m, times, atol=1e-4)  # linear interpolation at 50 Hz: ~5e-5
    torch.testing.assert_close(aligned.positions[0], aligned.positions[1], rtol=0, atol=2e-4)


@pytest.mark.parametrize("dt", [0.05, 0.01, 1 / 30])
def test_uniform_stamps_keep_the_index_resampling_bit_for_bit(dt):
    """The teacher's stamps (``arange(T) * dt``, uneven by rounding alone) and stamps uneven by
    less than UNIFORM_RTOL resample exactly as without stamps."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 40, 3, generator=g, dtype=F64)
    R = quaternion_to_matrix(torch.randn(2, 40, 4, generator=g, dtype=F64))
    stamps = torch.arange(40, dtype=F64) * dt
    nudged = stamps + 0.4 * demonstrations.UNIFORM_RTOL * dt * torch.rand(40, generator=g, dtype=F64)
    assert not torch.equal(nudged.diff(), stamps.diff())
    for times in (stamps.expand(2, 40), nudged.expand(2, 40)):
        for n in (25, 40, 67):
            plain, stamped = demonstrations.prepare(x, R, n), demonstrations.prepare(x, R, n, times)
            assert all(torch.equal(a, b) for a, b in zip(plain, stamped)), n
            assert torch.equal(
                demonstrations.resample_joint_states(x, n), demonstrations.resample_joint_states(x, n, times=times)
            )


@pytest.mark.parametrize("n", [7, 40, 113])
def test_time_and_index_resampling_agree_on_uniform_stamps(n):
    """The time-stamped interpolation, forced onto uniform stamps, puts every step where the
    index interpolation does (to 1e-12 relative: the rounding of the stamps)."""
    x = torch.randn(40, 3, dtype=F64)
    stamps = torch.arange(40, dtype=F64) * 0.05
    i, a = demonstrations._index_weights(40, n, x)
    j, b = demonstrations._time_weights(stamps, n, x)
    by_index, by_time = (1 - a) * x[i] + a * x[i + 1], (1 - b) * x[j] + b * x[j + 1]
    torch.testing.assert_close(by_time, by_index, rtol=0, atol=1e-12 * float(x.abs().max()))


def test_uneven_stamps_are_refused_when_they_do_not_match_or_do_not_increase():
    x = torch.randn(1, 5, 3, dtype=F64)
    R = torch.eye(3, dtype=F64).expand(1, 5, 3, 3)
    with pytest.raises(ValueError, match=r"times\[0\] must have shape \(5,\) to match its samples, got \(4,\)"):
        demonstrations.prepare(x, R, 8, torch.arange(4, dtype=F64)[None])
    with pytest.raises(ValueError, match=r"times\[0\] must increase strictly"):
        demonstrations.prepare(x, R, 8, torch.tensor([[0.0, 1.0, 1.0, 2.0, 3.0]], dtype=F64))
    with pytest.raises(ValueError, match=r"times must hold one series per demonstration \(1\), got 2"):
        demonstrations.prepare(x, R, 8, torch.arange(10, dtype=F64).reshape(2, 5))


# -- lengths and close steps -------------------------------------------------------------
@pytest.mark.parametrize("stamps", ["uniform", "uneven"])
def test_every_demonstration_closes_at_the_common_step(stamps):
    """Logs of 20, 35 and 28 steps closing at steps 8, 20 and 15: each one's pose and joints at
    its own closing land on the common close step exactly, its ends stay its ends, and its
    gripper is open before the close step and closed exactly from it on."""
    rng = np.random.default_rng(1)
    logs = []
    for T, c in ((20, 8), (35, 20), (28, 15)):
        t = np.arange(T) * 0.05
        if stamps == "uneven":
            t = np.cumsum(np.concatenate(([0.0], rng.uniform(0.01, 0.09, T - 1))))
        positions, quaternions, joints = _motion(t)
        logs.append(
            Recording(
                object_name="bowl",
                time=t,
                joint_positions=joints,
                gripper=(np.arange(T) >= c).astype(np.float64),
                ee_position=positions,
                ee_quaternion=quaternions,
                object_position=np.zeros(3),
                object_quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
            )
        )
    aligned = align_at_close(logs)
    close = aligned.close_step
    assert (close, aligned.n_steps) == (20, 35)  # the longest approach (21 steps) and the longest rest (15)
    for m, rec in enumerate(logs):
        c = rec.close_step
        for step, own in ((0, 0), (close, c), (-1, -1)):
            assert torch.equal(aligned.positions[m, step], torch.from_numpy(rec.ee_position[own])), (m, step)
            assert torch.equal(aligned.joints[m, step], torch.from_numpy(rec.joint_positions[own])), (m, step)
            assert float(rotation_error(aligned.rotations[m, step], rec.ee_rotation()[own])) < 1e-12
        assert bool((aligned.gripper[m, :close] == 0).all()) and bool((aligned.gripper[m, close:] == 1).all()), m


def test_a_held_command_switches_at_its_samples_time_on_uneven_stamps():
    """Each step takes the last command at or before its time: no blend, no early switch."""
    commands = torch.tensor([0.0, 0.0, 1.0, 1.0, 0.0], dtype=F64)
    stamps = torch.tensor([0.0, 0.1, 0.15, 0.5, 1.0], dtype=F64)
    held = demonstrations.resample_held(commands, 11, stamps)  # at 0, 0.1, ..., 1
    assert torch.equal(held, torch.tensor([0.0, 0.0, 1, 1, 1, 1, 1, 1, 1, 1, 0], dtype=F64))
    with pytest.raises(ValueError, match=r"time must increase strictly"):
        demonstrations.resample_held(commands, 11, stamps.flip(0))
    with pytest.raises(ValueError, match=r"values must have shape \(T >= 2, ...\), got \(1,\)"):
        demonstrations.resample_held(commands[:1], 11)
