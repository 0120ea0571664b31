"""Trial set-ups: where each trial starts and where its object stands.

Trial ``i`` of seed ``s`` on an object draws from a generator of its own
(:func:`trial_generator`), so its set-up depends on neither the number of trials nor the
method: every method sees the same trials, and a resumed sweep draws the same ones. Its start
comes from the Gaussian of the demonstrations' start configurations, never a demonstration's
own start (:func:`torchgeom.recordings.sample_starts`); with object noise, its object's pose
is perturbed too (:meth:`TrialOptions.perturbation`).
"""

from __future__ import annotations

import hashlib
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from torchgeom import checks
from torchgeom.imitation.options import TrialOptions
from torchgeom.recordings import sample_starts

__all__ = ["TrialSetups", "trial_entropy", "trial_generator", "trial_seed", "draw_setups", "nested_subset"]


def trial_entropy(*parts: object) -> int:
    """64 bits from a SHA-256 of ``parts`` joined by spaces: the seed of one trial's generator,
    independent of every other trial's."""
    digest = hashlib.sha256(" ".join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:8], "little")


def trial_generator(tag: str, seed: int, trial: int) -> np.random.Generator:
    """The generator of trial ``trial`` of seed ``seed`` on ``tag`` (e.g. an object's name)."""
    return np.random.default_rng(trial_entropy("panda trial", tag, seed, trial))


def trial_seed(seed: int, trial: int) -> int:
    """The simulator seed of trial ``trial`` of a sweep of seed ``seed``."""
    return seed * 1_000_003 + trial


@dataclass(frozen=True, eq=False)
class TrialSetups:
    """``n`` trials' set-ups: ``trials (n,)`` their indices, ``starts (n, D)`` their joint
    states, ``object_positions (n, 3)`` and ``object_yaws (n,)`` their objects' poses and
    ``seeds (n,)`` their simulator seeds."""

    trials: np.ndarray
    starts: np.ndarray
    object_positions: np.ndarray
    object_yaws: np.ndarray
    seeds: np.ndarray

    def __len__(self) -> int:
        return int(self.trials.shape[0])


def draw_setups(
    tag: str,
    demo_starts: np.ndarray | torch.Tensor,
    nominal_position: Sequence[float],
    nominal_yaw: float,
    seed: int,
    trials: Sequence[int],
    options: TrialOptions = TrialOptions(),
    joint_limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> TrialSetups:
    """The set-ups of ``trials`` (indices) of seed ``seed`` on the object ``tag``.

    Args:
        tag: names the trials' generators (the object's name).
        demo_starts: ``(M, D)`` the demonstrations' start configurations.
        nominal_position: ``(3,)`` the object's place; nominal_yaw: its yaw (rad).
        seed: the sweep's seed.
        trials: the trial indices to draw.
        options: :class:`TrialOptions` (object noise, the start Gaussian's ridge and distance).
        joint_limits: ``(lower (D,), upper (D,))``: starts outside are drawn again.
    """
    trials = [checks.check_int(f"trials[{k}]", t, 0, 2**62) for k, t in enumerate(trials)]
    demo_starts = np.asarray(
        demo_starts.cpu() if isinstance(demo_starts, torch.Tensor) else demo_starts, dtype=np.float64
    )
    noise = options.perturbation()
    starts, positions, yaws = [], [], []
    for i in trials:
        rng = trial_generator(tag, seed, i)
        starts.append(
            sample_starts(
                demo_starts,
                1,
                rng,
                reg=options.start_reg,
                min_distance=options.start_min_distance,
                joint_limits=joint_limits,
            )[0]
        )
        position, yaw = np.array(nominal_position, dtype=np.float64), float(nominal_yaw)
        if noise is not None:
            position, yaw = noise.perturb(position, yaw, rng)
        positions.append(position)
        yaws.append(yaw)
    D = demo_starts.shape[1]
    return TrialSetups(
        np.array(trials, dtype=np.int64),
        np.stack(starts) if starts else np.zeros((0, D)),
        np.stack(positions) if positions else np.zeros((0, 3)),
        np.array(yaws),
        np.array([trial_seed(seed, i) for i in trials], dtype=np.int64),
    )


def nested_subset(tag: str, seed: int, total: int, n: int) -> list[int]:
    """The indices (sorted) of ``n`` of ``total`` demonstrations: the first ``n`` of one
    permutation seeded by ``seed`` and ``tag`` (e.g. the object's name), so that for one seed
    and tag a smaller set lies within every larger one (the 3 among the 4, the 4 among the 6)."""
    total = checks.check_int("total", total, 1)
    n = checks.check_int("n", n, 1, total, "total")
    order = np.random.default_rng([seed, zlib.crc32(tag.encode()), 7]).permutation(total)
    return sorted(int(i) for i in order[:n])
