"""Modes of a set of demonstrations: groups that grasp in distinct places.

A teacher may show one task in several distinct ways, e.g. a can grasped from the robot's left
front and from its right front, but never straight from the robot. One Gaussian per phase over
such demonstrations puts its mean between the groups, at a pose no demonstration holds. Fitting
one skill per mode keeps each mode's references where its demonstrations are.

The rule is scale-free and stated on the demonstrations' key-step features alone (e.g. the
hand's position in the object frame when the gripper closes): the demonstrations are cut into
the groups of a single-linkage clustering, and a split is kept only when its groups are further
apart than any of them is wide, i.e. when its Dunn index (the smallest gap between two groups
over the largest group diameter) exceeds ``separation`` (default 1). One band of
demonstrations, however wide, is one mode: the gaps inside it are no wider than the band.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchgeom import checks

__all__ = ["find_modes", "dunn_index"]


def find_modes(points: Tensor, *, min_size: int = 2, separation: float = 1.0) -> Tensor:
    """The mode of each demonstration, from its key-step features ``points``.

    Among the single-linkage partitions (cut the ``k - 1`` longest edges of the points' minimum
    spanning tree, ``k >= 2``) whose groups all hold at least ``min_size`` points, the one of
    the largest Dunn index (:func:`dunn_index`; the fewest groups on a tie) is kept if that
    index exceeds ``separation``; otherwise every point is one mode. Euclidean distances: pass
    features in which a distance means the same everywhere (positions in one frame, not angles,
    which jump at their seam).

    Args:
        points: ``(M, d)`` one feature vector per demonstration (finite).
        min_size: the fewest demonstrations a mode may hold, at least 2 (default), so that every
            mode has a width to weigh its gaps against (an outlying demonstration is no mode). With
            few demonstrations of one band, gaps of chance can cut it into small groups (six
            points evenly spread save for a jitter of a third of their spacing can make three
            pairs): a larger ``min_size`` guards against that.
        separation: how many times the widest group's diameter the narrowest gap between groups
            must exceed (default 1).

    Returns:
        ``(M,)`` long labels ``0 .. n_modes - 1``, numbered in order of each mode's first
        demonstration (so the first demonstration is in mode 0), on ``points``' device.
    """
    points = checks.as_float_tensor("points", points)
    if points.dim() != 2 or points.shape[0] < 1:
        raise ValueError(f"points must have shape (M, d) with M >= 1, got {tuple(points.shape)}")
    checks.check_finite("points", points)
    M = points.shape[0]
    if not checks.is_int(min_size) or min_size < 2:  # a single point has no width to weigh a gap against
        raise ValueError(f"min_size must be an int >= 2, got {min_size!r}")
    separation = checks.check_positive("separation", separation)
    # float64 on the CPU (a few demonstrations), exact differences: rounding must not split
    x = points.detach().double().cpu()
    distances = torch.cdist(x, x, compute_mode="donot_use_mm_for_euclid_dist")
    edges = _spanning_tree(distances)  # (M - 1, 2), longest first
    best, best_index = torch.zeros(M, dtype=torch.long), separation
    for k in range(2, M // min_size + 1):
        candidate = _components(edges[k - 1 :], M)
        if int(torch.bincount(candidate).min()) < min_size:
            continue
        index = dunn_index(distances, candidate, metric="precomputed")
        if index > best_index:
            best, best_index = candidate, index
    return best.to(points.device)


def dunn_index(points: Tensor, labels: Tensor, *, metric: str = "euclidean") -> float:
    """The smallest distance between members of two groups over the largest distance between
    members of one group (``inf`` when every group is a single point or holds identical points,
    ``0`` for one group or groups that touch).

    Args:
        points: ``(M, d)`` features, or with ``metric="precomputed"`` distances ``(M, M)``.
        labels: ``(M,)`` integer group of each point.
        metric: ``"euclidean"`` or ``"precomputed"``.
    """
    points = checks.as_float_tensor("points", points)
    if metric not in ("euclidean", "precomputed"):
        raise ValueError(f"metric must be 'euclidean' or 'precomputed', got {metric!r}")
    if points.dim() != 2 or (metric == "precomputed" and points.shape[0] != points.shape[1]):
        layout = "(M, M)" if metric == "precomputed" else "(M, d)"
        raise ValueError(f"points must have shape {layout}, got {tuple(points.shape)}")
    labels = torch.as_tensor(labels, device=points.device)
    if labels.shape != points.shape[:1] or labels.dtype.is_floating_point or labels.dtype == torch.bool:
        raise ValueError(
            f"labels must be integers of shape ({points.shape[0]},), got {labels.dtype} {tuple(labels.shape)}"
        )
    distances = (
        points if metric == "precomputed" else torch.cdist(points, points, compute_mode="donot_use_mm_for_euclid_dist")
    )
    same = labels[:, None] == labels[None, :]
    if bool(same.all()):
        return 0.0
    gap = distances[~same].min()
    diameter = distances[same].max()
    if diameter == 0:  # every group a point: apart unless the points coincide
        return float("inf") if gap > 0 else 0.0
    return float(gap / diameter)


def _spanning_tree(distances: Tensor) -> Tensor:
    """The edges ``(M - 1, 2)`` of a minimum spanning tree (Prim's), longest first (stable)."""
    M = distances.shape[0]
    inside = torch.zeros(M, dtype=torch.bool)
    inside[0] = True
    nearest = distances[0].clone()  # each point's distance to the tree
    parent = torch.zeros(M, dtype=torch.long)
    edges, lengths = [], []
    for _ in range(M - 1):
        j = int(torch.where(inside, torch.inf, nearest).argmin())
        edges.append((int(parent[j]), j))
        lengths.append(float(nearest[j]))
        inside[j] = True
        closer = distances[j] < nearest
        nearest = torch.where(closer, distances[j], nearest)
        parent = torch.where(closer, torch.tensor(j), parent)
    order = sorted(range(M - 1), key=lambda e: -lengths[e])
    return torch.tensor([edges[e] for e in order], dtype=torch.long).reshape(M - 1, 2)


def _components(edges: Tensor, M: int) -> Tensor:
    """Connected components of ``M`` points joined by ``edges (E, 2)``, numbered in order of
    each component's first point: ``(M,)`` long."""
    root = list(range(M))

    def find(i: int) -> int:
        while root[i] != i:
            root[i] = root[root[i]]
            i = root[i]
        return i

    for a, b in edges.tolist():
        ra, rb = find(a), find(b)
        root[max(ra, rb)] = min(ra, rb)  # the smaller index roots: a component's first point
    first = [find(i) for i in range(M)]
    numbers = {r: n for n, r in enumerate(dict.fromkeys(first))}
    return torch.tensor([numbers[r] for r in first], dtype=torch.long)
