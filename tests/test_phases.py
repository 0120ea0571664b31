"""Phase model: EM recovers known segments, monotone likelihood, BIC, bad input."""

import pytest
import torch

from torchgeom.phases import PhaseModel, suggest_n_phases

F64 = torch.float64


def _segments(M=5, T=60, seed=0):
    """Demonstrations dwelling at three positions in turn, one third of the time each."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.tensor([[0.0, 0.0], [0.3, 0.0], [0.3, 0.3]], dtype=F64)
    truth = torch.arange(T) * 3 // T
    x = centres[truth].expand(M, T, 2) + 0.01 * torch.randn(M, T, 2, dtype=F64, generator=g)
    return x, truth


def test_em_recovers_known_segments():
    x, truth = _segments()
    model = PhaseModel.fit(x, 3)
    assert (model.phase_of_step(60) == truth).float().mean() > 0.95
    assert torch.allclose(model.means[:, 1:], torch.tensor([[0.0, 0.0], [0.3, 0.0], [0.3, 0.3]], dtype=F64), atol=0.01)
    assert torch.allclose(model.priors, torch.full((3,), 1 / 3, dtype=F64), atol=0.02)


def test_em_likelihood_never_decreases_and_weights_normalise():
    x, _ = _segments(seed=1)
    x = x + 0.05 * torch.randn(x.shape, dtype=F64, generator=torch.Generator().manual_seed(2))
    model = PhaseModel.fit(x, 4)
    ll = torch.tensor(model.log_likelihood)
    assert len(ll) >= 2
    assert (ll.diff() > -1e-9).all()
    h = model.temporal_weights(60)
    assert h.shape == (4, 60)
    assert torch.allclose(h.sum(0), torch.ones(60, dtype=F64))


def test_bic_suggests_the_true_number_of_segments():
    x, _ = _segments(seed=3)
    best, bics = suggest_n_phases(x, range(1, 6))
    assert best == 3, bics


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"positions": torch.zeros(5, 2), "n_phases": 2}, r"positions must have shape \(M, T, p\)"),
        ({"positions": torch.zeros(2, 4, 2, dtype=F64), "n_phases": 5}, r"n_phases must be an int in \[1, T = 4\]"),
        ({"positions": torch.full((2, 4, 2), float("nan"), dtype=F64), "n_phases": 2}, "positions must be finite"),
    ],
)
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PhaseModel.fit(**kwargs)
