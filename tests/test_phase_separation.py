"""The warning of Skill.fit when the phase GMM groups samples by position rather than by time."""

import math
import warnings

import pytest
import torch

from torchgeom import Skill, systems_2d

F64 = torch.float64
T = 30


def _three_rays():
    """Straight approaches from three directions 2 rad apart: with ``phase_data="demonstrations"``
    a 3-component GMM over ``[t, position]`` fits one thin component per ray, each spanning the
    whole time range, so no phase dominates any step."""
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, T, dtype=F64)
    phi = torch.tensor([0.0, 2.0, 4.0], dtype=F64)[:, None]
    rho = (0.6 - 0.5 * t)[None]
    pos = torch.stack((rho * phi.cos(), rho * phi.sin()), -1) + 0.002 * torch.randn(3, T, 2, dtype=F64, generator=g)
    return pos, (phi + math.pi).expand(3, T)


def _separation_warnings(phase_data: str) -> tuple[Skill, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        skill = Skill.fit(*_three_rays(), systems_2d(), 3, phase_data=phase_data)
    return skill, [str(w.message) for w in caught if "not separated in time" in str(w.message)]


def test_phases_grouped_by_direction_warn_and_suggest_the_mean_trajectory():
    skill, messages = _separation_warnings("demonstrations")
    # Premise: the phases really overlap in time (no phase reaches 0.5 at most steps).
    assert (skill.h.max(0).values < 0.5).double().mean() > 0.25
    assert len(messages) == 1, messages
    assert "phase_data='mean'" in messages[0]
    assert "100%" in messages[0]  # the share of vague steps, here all of them


def test_phases_of_the_mean_trajectory_are_separated_and_do_not_warn():
    skill, messages = _separation_warnings("mean")
    assert (skill.h.max(0).values >= 0.5).all()  # premise: every step has a dominant phase
    assert messages == []


def test_the_warning_points_at_the_caller():
    """``stacklevel``: the warning is attributed to the line calling ``Skill.fit``."""
    with pytest.warns(UserWarning, match="not separated in time") as record:
        Skill.fit(*_three_rays(), systems_2d(), 3, phase_data="demonstrations")
    assert any(w.filename == __file__ for w in record if "not separated" in str(w.message))
