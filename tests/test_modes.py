"""torchgeom.modes: demonstrations grouped by where they grasp, checked against hand-computed
cases and against scipy's single linkage with a brute-force Dunn index."""

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import pdist, squareform

from torchgeom.modes import dunn_index, find_modes


def ring(degrees, radius=0.1):
    """Points on a circle about the z axis at the given azimuths (degrees), ``(M, 3)``."""
    a = torch.deg2rad(torch.tensor(degrees, dtype=torch.float64))
    return torch.stack((radius * a.cos(), radius * a.sin(), torch.zeros_like(a)), -1)


def same_partition(a, b):
    """Whether two labellings group the points alike (whatever the numbers)."""
    a, b = list(map(int, a)), list(map(int, b))
    return all((a[i] == a[j]) == (b[i] == b[j]) for i, j in itertools.combinations(range(len(a)), 2))


def brute_dunn(x, labels):
    d = squareform(pdist(x))
    same = labels[:, None] == labels[None, :]
    return d[~same].min() / d[same].max()


def test_two_bands_across_the_seam_are_two_modes_and_a_band_across_it_is_one():
    # 150..165 and 195..210 degrees: as angles in (-180, 180] the second band is -165..-150
    two = ring([150, 158, 165, -165, -158, -150])
    assert find_modes(two).tolist() == [0, 0, 0, 1, 1, 1]
    one = ring([165, 172, 179, -179, -172, -165])  # one band straddling +-180
    assert find_modes(one).tolist() == [0] * 6


def test_one_wide_band_is_one_mode_whatever_its_width():
    for width in (40.0, 120.0, 300.0):  # evenly spread: every gap the same, no split
        assert find_modes(ring(list(np.linspace(0, width, 6) - width / 2))).tolist() == [0] * 6
    # Gaps of chance: 21, 23, 14, 25, 17 degrees cut three pairs 14-21 degrees wide, 23 apart;
    # with three a mode, no cut leaves groups narrower than their gap.
    jittered = ring([0, 21, 44, 58, 83, 100])
    assert find_modes(jittered).tolist() == [0, 0, 1, 1, 2, 2]
    one = find_modes(jittered, min_size=3)
    assert one.tolist() == [0] * 6
    # Labels are long integers with and without a split (they index lists of skills).
    assert one.dtype == torch.long and find_modes(jittered).dtype == torch.long


def test_the_can_split_and_its_margin_by_hand():
    # gap 60 degrees between the bands, each 20 degrees wide: chords 2 r sin(30), 2 r sin(10)
    x = ring([110, 120, 130, 190, 200, 210])
    assert find_modes(x).tolist() == [0, 0, 0, 1, 1, 1]
    labels = torch.tensor([0, 0, 0, 1, 1, 1])
    assert dunn_index(x, labels) == pytest.approx(math.sin(math.radians(30)) / math.sin(math.radians(10)), rel=1e-12)
    # the same index demanded above it: no split
    assert find_modes(x, separation=2.9).tolist() == [0] * 6


def test_three_demonstrations_make_one_mode():
    x = ring([0, 5, 120])
    assert find_modes(x).tolist() == [0, 0, 0]  # 2 + 1: a mode needs two
    assert find_modes(ring([0, 5, 120]), min_size=4).tolist() == [0, 0, 0]  # more than M: one mode
    assert find_modes(ring([30])).tolist() == [0]


def test_three_bands_are_three_modes_numbered_by_their_first_member():
    x = ring([240, 0, 120, 245, 5, 125, 250, 10, 130])
    assert find_modes(x).tolist() == [0, 1, 2, 0, 1, 2, 0, 1, 2]
    # two of the three in one side of the first cut: a two-way split alone is not well separated,
    # the three-way one is
    assert dunn_index(x, torch.tensor([0, 1, 1, 0, 1, 1, 0, 1, 1])) < 1 < dunn_index(x, find_modes(x))


def test_identical_points_are_one_mode_and_two_distinct_places_two():
    assert find_modes(torch.zeros(4, 3)).tolist() == [0] * 4
    x = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    assert find_modes(x).tolist() == [0, 1, 0, 1]
    assert dunn_index(x, torch.tensor([0, 1, 0, 1])) == math.inf
    assert dunn_index(x, torch.zeros(4, dtype=torch.long)) == 0.0


@pytest.mark.parametrize("seed", range(12))
def test_against_scipy_single_linkage_and_a_brute_force_dunn_index(seed):
    rng = np.random.default_rng(seed)
    M = int(rng.integers(4, 11))
    centres = rng.normal(size=(int(rng.integers(1, 4)), 3)) * rng.choice([0.3, 3.0])
    x = centres[rng.integers(len(centres), size=M)] + rng.normal(scale=0.2, size=(M, 3))
    tree = linkage(x, "single")
    best, best_labels = 1.0, np.zeros(M, dtype=int)
    for k in range(2, M // 2 + 1):
        labels = fcluster(tree, k, "maxclust")
        if len(set(labels)) != k or np.bincount(labels)[1:].min() < 2:
            continue
        index = brute_dunn(x, labels)
        assert dunn_index(torch.from_numpy(x), torch.from_numpy(labels)) == pytest.approx(index, rel=1e-12)
        if index > best:
            best, best_labels = index, labels
    found = find_modes(torch.from_numpy(x))
    assert same_partition(found, best_labels)
    assert found[0] == 0 and found.unique().tolist() == list(range(int(found.max()) + 1))


def test_invariant_to_scale_translation_and_order_float32_follows():
    x = ring([110, 120, 130, 190, 200, 210, 300, 305, 310])
    labels = find_modes(x)
    assert find_modes(1e3 * x + 5.0).tolist() == labels.tolist()
    order = torch.tensor([4, 8, 0, 2, 7, 1, 5, 3, 6])
    assert same_partition(find_modes(x[order]), labels[order])
    small = find_modes(x.float())
    assert small.dtype == torch.long and small.device == x.device and small.tolist() == labels.tolist()


def test_inputs_are_checked():
    with pytest.raises(ValueError, match="points must have shape"):
        find_modes(torch.zeros(6))
    with pytest.raises(ValueError, match="points must have shape"):
        find_modes(torch.zeros(0, 3))
    with pytest.raises(ValueError, match="points must be finite"):
        find_modes(torch.tensor([[0.0], [math.nan]]))
    with pytest.raises(TypeError, match="points must be a floating-point tensor"):
        find_modes(torch.zeros(3, 2, dtype=torch.long))
    with pytest.raises(ValueError, match="min_size must be an int >= 2, got 1"):
        find_modes(torch.zeros(3, 2), min_size=1)
    with pytest.raises(ValueError, match="separation must be a finite positive number"):
        find_modes(torch.zeros(3, 2), separation=0.0)
    with pytest.raises(ValueError, match=r"labels must be integers of shape \(3,\)"):
        dunn_index(torch.zeros(3, 2), torch.zeros(2, dtype=torch.long))
    with pytest.raises(ValueError, match="labels must be integers"):
        dunn_index(torch.zeros(3, 2), torch.zeros(3))
    with pytest.raises(ValueError, match="metric must be"):
        dunn_index(torch.zeros(3, 2), torch.zeros(3, dtype=torch.long), metric="cosine")
    with pytest.raises(ValueError, match=r"points must have shape \(M, M\)"):
        dunn_index(torch.zeros(3, 2), torch.zeros(3, dtype=torch.long), metric="precomputed")
    with pytest.raises(ValueError, match=r"^points must have shape \(M, d\)"):
        dunn_index(torch.zeros(3), torch.zeros(3, dtype=torch.long))
    with pytest.raises(TypeError, match="^points must be a floating-point tensor"):
        dunn_index(torch.zeros(3, 2, dtype=torch.long), torch.zeros(3, dtype=torch.long))


def test_many_identical_points_in_two_places_are_two_modes_exactly():
    # 40 points, more than cdist computes by its matrix-product shortcut by default
    x = torch.tensor([[0.1, 0.2, 0.3]] * 20 + [[5.1, 0.2, 0.3]] * 20, dtype=torch.float64)
    assert find_modes(x).tolist() == [0] * 20 + [1] * 20
    assert dunn_index(x, find_modes(x)) == math.inf
