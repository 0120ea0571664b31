"""Observed object poses: the source samples at its rate and holds the last sample between, its
noise has the stated standard deviations (the height exact), it is seeded; an estimate that is
stale, from the future or non-finite is refused with an error that says which and why."""

from __future__ import annotations

import math

import pytest
import torch

from torchgeom.control import PoseEstimate, PoseSource
from torchgeom.control.closed_loop import MAX_TILT, upright_yaw


def _truth(B: int = 1):
    return torch.tensor([[0.5, 0.1, 0.02]], dtype=torch.float64).expand(B, 3), torch.full(
        (B,), 0.3, dtype=torch.float64
    )


def test_the_source_samples_at_its_rate_and_holds_the_last_sample_between():
    source = PoseSource(0.01, math.radians(2), rate=10.0, seed=1)
    position, yaw = _truth()
    first = source(0.0, position, yaw)
    assert source(0.05, position, yaw) is first  # half a period: the same sample, older
    second = source(0.1, position, yaw)
    assert second is not first and second.time == 0.1
    assert not torch.equal(second.position, first.position)
    assert source(0.19, position, yaw) is second and source(0.2, position, yaw).time == 0.2


def test_the_noise_has_the_stated_deviations_and_the_height_is_exact():
    source = PoseSource(0.01, 0.05, rate=1.0, seed=3)
    position, yaw = _truth(20000)
    estimate = source(0.0, position, yaw)
    error = estimate.position - position
    assert torch.allclose(error[:, :2].std(0), torch.tensor(0.01, dtype=torch.float64), rtol=0.03)
    assert float(error[:, 2].abs().max()) == 0.0
    assert abs(float((estimate.yaw - yaw).std()) - 0.05) < 0.03 * 0.05
    assert abs(float(error[:, :2].mean())) < 1e-3 * 0.01 * 20  # unbiased, within ~4 standard errors
    again = PoseSource(0.01, 0.05, rate=1.0, seed=3)(0.0, position, yaw)
    assert torch.equal(again.position, estimate.position) and torch.equal(again.yaw, estimate.yaw)


def test_without_noise_the_estimate_is_the_truth():
    position, yaw = _truth(3)
    estimate = PoseSource(0.0, 0.0, rate=20.0)(1.0, position, yaw)
    assert torch.equal(estimate.position, position) and torch.equal(estimate.yaw, yaw) and estimate.time == 1.0


def test_stale_future_and_non_finite_estimates_are_refused():
    position, yaw = _truth(2)
    estimate = PoseEstimate(position, yaw, 1.0)
    assert estimate.check(1.1, 0.1) is estimate  # exactly max_age old: accepted
    with pytest.raises(ValueError, match=r"stale, measured at 1 s, 0\.25 s before now \(1\.25 s\).*max_age = 0\.1 s"):
        estimate.check(1.25, 0.1)
    with pytest.raises(ValueError, match=r"measured at 1\.0 s, after now \(0\.9 s\)"):
        estimate.check(0.9, 0.1)
    nan = position.clone()
    nan[1, 2] = float("nan")
    with pytest.raises(ValueError, match=r"position is not finite for problem\(s\) \[1\]; refusing to plan from it"):
        PoseEstimate(nan, yaw, 1.0).check(1.0, 0.1)
    with pytest.raises(ValueError, match=r"yaw is not finite for problem\(s\) \[0, 1\]"):
        PoseEstimate(position, torch.full((2,), float("inf"), dtype=torch.float64), 1.0).check(1.0, 0.1)


def test_the_source_refuses_bad_settings_and_poses():
    with pytest.raises(ValueError, match="rate"):
        PoseSource(0.01, 0.01, rate=0.0)
    with pytest.raises(ValueError, match="position_std"):
        PoseSource(-0.01, 0.01, rate=10.0)
    with pytest.raises(ValueError, match=r"position must be \(B, 3\) and yaw \(B,\), got \(3,\) and \(\)"):
        PoseSource(0.01, 0.01, rate=10.0)(0.0, torch.zeros(3, dtype=torch.float64), torch.tensor(0.0))


def test_the_simulators_object_yaw_is_its_heading_and_nan_once_it_falls():
    half = 0.35
    assert abs(upright_yaw([math.cos(half), 0.0, 0.0, math.sin(half)]) - 0.7) < 1e-12
    assert abs(upright_yaw([1.0, -6.6e-5, 3.4e-5, 5.2e-5]) - 1.04e-4) < 1e-6  # settled on the table: tilted 1e-4
    tilted = MAX_TILT + 0.01
    assert math.isnan(upright_yaw([math.cos(tilted / 2), math.sin(tilted / 2), 0.0, 0.0]))
