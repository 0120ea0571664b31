"""Skill behaviour that no other test pinned down (found by mutation testing of skill.py): the
numbers that ``report()`` prints, ``stability()``'s margins and flip factors against an
independent scan, the regularisation each decision column carries, and the per-step helpers."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

from torchgeom import PlanarArm, Skill, systems_2d
from torchgeom.control.residuals import SelectedResidual
from torchgeom.control.warm_start import demonstration_commands
from torchgeom.phases import suggest_n_phases
from torchgeom.regularisation import physical_floor
from torchgeom.skill import DEFAULT_FLOOR, FUSION_FADE, LIKELIHOOD_TIE_MARGIN, _warn_if_not_temporal

F64 = torch.float64
M, T, KEY, END = 6, 40, 20, 3  # demonstrations, steps, the anchored step, terminal steps
ARM = PlanarArm([0.5, 0.4, 0.3])


def _arcs(seed=0, spread=1.2):
    """Planar approaches along arcs about the object, pointing at it, the radius shrinking."""
    g = torch.Generator().manual_seed(seed)
    phi = spread * torch.rand(M, 1, dtype=F64, generator=g) + torch.linspace(0, 0.3, T, dtype=F64)
    rho = torch.linspace(0.45, 0.15, T, dtype=F64) + 0.003 * torch.randn(M, T, dtype=F64, generator=g)
    pos = rho[..., None] * torch.stack((phi.cos(), phi.sin()), -1)
    return pos, phi + math.pi + 0.02 * torch.randn(M, T, dtype=F64, generator=g)


def _every_column(criterion="likelihood", **kw):
    """A skill with every kind of decision column: 3 phases, a key-state anchor, a final terminal."""
    pos, ang = _arcs()
    kw.setdefault("joint_states", torch.stack((pos[..., 0], ang, pos[..., 1]), -1))  # any (M, T, D)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # P3 and a20 flip inside the sane range
        skill = Skill.fit(
            pos,
            ang,
            systems_2d(),
            3,
            criterion=criterion,
            anchors=[(KEY, 3)],
            anchor_cov="key",
            terminal_steps=END,
            terminal_cov="final",
            **kw,
        )
    return skill, pos


def _columns(skill, pos, criterion, floor=DEFAULT_FLOOR):
    """Independently: per system ``(covs (C, d, d), regularisation (C, d, d), volume terms (C,))``
    of the columns P1..PK, the anchor, the end; the floor built at each column's mean."""
    length = floor[0] * float(pos.square().sum(-1).mean().sqrt())  # relative to the RMS distance
    rho = pos.norm(dim=-1)  # the polar chart's volume factor
    w = skill.h / skill.h.sum(-1, keepdim=True)  # (K, T), every demonstration alike
    out = []
    for n, system in enumerate(skill.systems):
        parts = [skill.gaussians[n], skill.anchor_gaussians[n], skill.terminal[n]]
        covs = torch.cat([g.cov for g in parts])
        floors = torch.cat([physical_floor(system, g.mean, length, floor[1]) for g in parts])
        volume = torch.cat(
            (2 * w @ rho.log().mean(0), 2 * rho[:, KEY].log().mean()[None], 2 * rho[:, -1].log().mean()[None])
        )
        out.append((covs, floors, volume if (criterion == "likelihood" and n == 1) else torch.zeros_like(volume)))
    return out


def _winner(scores, margin):
    """The first system within ``margin`` of the best, per column of ``scores (N, C)``."""
    best = scores.min(0).values
    return torch.tensor(
        [next(n for n in range(len(col)) if col[n] <= best[c] + margin) for c, col in enumerate(scores.T)]
    )


def _flip(columns, c, margin):
    """The factor nearest 1 on the floor's standard deviations at which column ``c``'s winner
    changes, by a scan of [1e-3, 1e3] and a bisection of its own; inf where it does not."""

    def winners(factors):
        s2 = torch.tensor(factors, dtype=F64)[:, None, None] ** 2
        scores = torch.stack([torch.logdet(covs[c] - P[c] + s2 * P[c]) + v[c] for covs, P, v in columns])
        return _winner(scores, margin).tolist()

    grid = torch.logspace(-3, 3, 241, dtype=F64).tolist()
    at_one, scan = winners([1.0])[0], winners(grid)
    changed = [i for i, w in enumerate(scan) if w != at_one]
    if not changed:
        return math.inf
    i = min(changed, key=lambda i: abs(math.log(grid[i])))
    lo, f = grid[i + (-1 if grid[i] > 1 else 1)], grid[i]  # lo: the same winner as at 1
    for _ in range(50):
        mid = (lo * f) ** 0.5
        lo, f = (mid, f) if winners([mid])[0] == at_one else (lo, mid)
    return f


# The floor scaled by k moves every flip factor to 1/k of its value (the data's own covariances
# do not change): flips at 3.6 and 4.1 (k = 1), below 1 (k = 10), past the searched [1e-3, 1e3]
# above (k = 2e-3: 1.8e3) and below (k = 2e4: 1.8e-4), where they must read inf.
@pytest.mark.parametrize(
    "criterion, k",
    [("likelihood", 1.0), ("logdet", 1.0), ("likelihood", 10.0), ("likelihood", 2e-3), ("likelihood", 2e4)],
)
def test_regularisation_and_stability_against_an_independent_scan(criterion, k):
    floor = (2 * k * DEFAULT_FLOOR[0], k * DEFAULT_FLOOR[1])  # unequal: neither can stand for the other
    skill, pos = _every_column(criterion, floor=floor)
    columns = _columns(skill, pos, criterion, floor)
    margin = LIKELIHOOD_TIE_MARGIN if criterion == "likelihood" else 0.0
    for (_, floors, volume), P, v in zip(columns, skill.regularisation, skill._volumes):
        torch.testing.assert_close(P, floors, rtol=1e-10, atol=0)
        torch.testing.assert_close(v, volume, rtol=0, atol=1e-12)
    scores = torch.stack([torch.linalg.slogdet(covs).logabsdet + v for covs, _, v in columns])
    winner = _winner(scores, margin)
    stability = skill.stability()
    assert stability.labels == ["P1", "P2", "P3", f"a{KEY}", "end"]
    assert torch.equal(stability.selected, winner)
    runner_up = torch.stack([scores[1 - w, c] for c, w in enumerate(winner.tolist())])
    torch.testing.assert_close(stability.margin, runner_up - scores[winner, range(5)], rtol=0, atol=1e-9)
    # Per step: the phase column of the step's largest weight, the anchor's in its window, the end's.
    column = skill.h.argmax(0)
    column[KEY - 2 : KEY + 1], column[-END:] = 3, 4
    torch.testing.assert_close(skill.scores, scores[:, column], rtol=0, atol=1e-9)
    flips = [_flip(columns, c, margin) for c in range(5)]
    torch.testing.assert_close(stability.flip_factor, torch.tensor(flips, dtype=F64), rtol=1e-6, atol=0)
    if criterion == "likelihood" and k == 1:  # premises: flips and no flips; a simpler system won within the margin
        assert any(math.isinf(f) for f in flips) and any(not math.isinf(f) for f in flips)
        assert (stability.margin < 0).any()
    if k == 10:
        assert any(f < 1 for f in flips)
    if k != 1 and k != 10:  # the flips at 6.4 / k and 8.2 / k lie outside the searched range
        assert all(math.isinf(f) for f in flips)


def test_report_prints_the_determinants_scores_margins_and_flips():
    """Each number of the table, read back from the text, is the independent value (within the
    printed digits); the selected system carries the star."""
    skill, pos = _every_column()
    columns = _columns(skill, pos, "likelihood")
    stability = skill.stability()
    lines = skill.report().splitlines()
    rows = {line.split()[0]: line.split() for line in lines if line.startswith(("margin", "flips"))}
    assert lines[0].startswith("|Sigma| per phase (likelihood criterion")
    assert lines[1].split() == ["system", "P1", "P2", "P3", f"a{KEY}", "end"]
    for n, (covs, _, volume) in enumerate(columns):
        name = f"M{n + 1} {skill.systems[n].name}"
        cells = lines[2 + n].split()
        assert " ".join(cells[:2]) == name
        for c, (cell, det) in enumerate(zip(cells[2:], torch.linalg.det(covs).tolist(), strict=True)):
            assert cell.startswith("*") == (stability.selected[c] == n)
            assert abs(float(cell.lstrip("*")) - det) <= 0.051 * det
        scores = lines[lines.index("criterion log|Sigma| + 2 E[log|det J|] per phase:") + 1 + n].split()
        assert " ".join(scores[:2]) == name
        expected = torch.linalg.slogdet(covs).logabsdet + volume
        assert [float(s) for s in scores[2:]] == pytest.approx(expected.tolist(), abs=0.0051)
    assert [float(m) for m in rows["margin"][1:]] == pytest.approx(stability.margin.tolist(), abs=0.0051)
    flips = rows["flips"][2:]
    assert len(flips) == 5
    for printed, f in zip(flips, stability.flip_factor.tolist()):
        assert printed == "none" if math.isinf(f) else float(printed.removeprefix("x")) == pytest.approx(f, rel=0.051)


def test_residual_defaults_select_and_fade_only_the_fusion():
    """``residual(robot)`` is the selected strategy; only the fusion fades by default (by
    FUSION_FADE times the demonstrations' scale); an explicit fade applies to any strategy."""
    skill, pos = _every_column()
    scale = float(pos.square().sum(-1).mean().sqrt())
    q = (torch.tensor([0.3, 0.9, 1.2], dtype=F64) + 0.5 * torch.linspace(0, 1, T, dtype=F64)[:, None])[
        None
    ]  # (1, T, 3)
    default, precision = skill.residual(ARM)
    selected, selected_precision = skill.residual(ARM, "selected")
    assert isinstance(default, SelectedResidual) and torch.equal(precision, selected_precision)
    torch.testing.assert_close(default(q), selected(q), rtol=0, atol=0)
    assert [r.fade_length for r in default.residuals] == [0.0, 0.0]
    assert skill.residual(ARM, "system:1")[0].fade_length == 0.0
    fused = skill.residual(ARM, "fusion")[0]
    assert [r.fade_length for r in fused.residuals] == pytest.approx([FUSION_FADE * scale] * 2, rel=1e-12)
    assert [r.fade_length for r in skill.residual(ARM, "selected", fade=0.1)[0].residuals] == pytest.approx(
        [0.1 * scale] * 2
    )
    with pytest.raises(ValueError, match="fade must be None or a finite number >= 0, got inf"):
        skill.residual(ARM, fade=float("inf"))


@pytest.mark.parametrize("shift", ["fade", "offset"])
def test_warm_start_passes_its_shift_on(shift):
    skill, _ = _every_column()
    q0 = torch.tensor([[0.1, 2.0, 0.2]], dtype=F64)
    expected = demonstration_commands(skill.joint_states, q0, 0.1, shift=shift)
    other = demonstration_commands(skill.joint_states, q0, 0.1, shift={"fade": "offset", "offset": "fade"}[shift])
    assert not torch.allclose(expected, other)  # premise: the shift matters
    torch.testing.assert_close(skill.warm_start(q0, 0.1, shift=shift), expected, rtol=0, atol=0)


def test_fusion_of_a_single_system_is_that_system():
    """One system: the fused residual and its block-diagonal precision are the system's own."""
    pos, ang = _arcs()
    skill = Skill.fit(pos, ang, systems_2d()[1:], 3)
    q = (torch.tensor([0.3, 0.9, 1.2], dtype=F64) + 0.5 * torch.linspace(0, 1, T, dtype=F64)[:, None])[None]
    fused, precision = skill.residual(ARM, "fusion", fade=0.0)
    alone, own = skill.residual(ARM, "system:0")
    torch.testing.assert_close(precision, own, rtol=0, atol=0)
    torch.testing.assert_close(fused(q), alone(q), rtol=0, atol=0)


def test_the_constructors_terminal_cov_defaults_to_phase():
    skill, _ = _every_column()
    names = (
        "systems",
        "phases",
        "h",
        "gaussians",
        "terminal",
        "references",
        "regularisation",
        "scores",
        "criterion",
        "tie_margin",
        "demonstrations",
        "joint_states",
    )
    state = {k: getattr(skill, k) for k in names}
    assert Skill(volumes=skill._volumes, **state).terminal_cov == "phase"


def test_a_ridge_without_floor_is_reg_times_the_identity_per_column():
    """``floor=None, reg=r``: each column's regularisation is ``r I`` in the data's dtype, shaped
    ``(C, d, d)`` like the floor's, and the Gaussians' covariances are the data's plus exactly it."""
    pos, ang = _arcs()
    with pytest.warns(UserWarning, match="regularisation alone"):  # a ridge this large decides
        skill = Skill.fit(pos, ang, systems_2d(), 3, floor=None, reg=0.1, anchors=[(KEY, 3)], anchor_cov="key")
    eye = torch.eye(3, dtype=F64)
    for P in skill.regularisation:
        assert P.dtype == F64 and torch.equal(P, 0.1 * eye.expand(4, 3, 3))
    plain = Skill.fit(pos, ang, systems_2d(), 3, floor=None, reg=1e-9)
    for g, h in zip(skill.gaussians, plain.gaussians):
        torch.testing.assert_close(g.cov - 0.1 * eye, h.cov - 1e-9 * eye, rtol=0, atol=1e-15)


def test_terminal_steps_range_is_checked_both_ends():
    pos, ang = _arcs()
    assert Skill.fit(pos, ang, systems_2d(), 3, terminal_steps=T).terminal is not None  # every step: allowed
    for bad in (-1, T + 1, True):
        with pytest.raises(ValueError, match=rf"terminal_steps must be an int in \[0, T = {T}\]"):
            Skill.fit(pos, ang, systems_2d(), 3, terminal_steps=bad)


def test_joint_states_are_resampled_to_n_steps():
    pos, ang = _arcs()
    joints = torch.stack((pos[..., 0], ang, pos[..., 1]), -1)
    skill = Skill.fit(pos, ang, systems_2d(), 3, n_steps=25, joint_states=joints)
    assert skill.joint_states.shape == (M, 25, 3) and skill.n_steps == 25
    # The ends are kept by the resampling.
    torch.testing.assert_close(skill.joint_states[:, [0, -1]], joints[:, [0, -1]], rtol=0, atol=1e-12)


def test_bic_searches_one_to_six_phases_with_the_phase_ridge():
    """``n_phases="bic"``: the number in 1..6 whose BIC is lowest, the GMM fitted with
    ``phase_reg``; seven dwells, where BIC would take 7 if it could."""
    g = torch.Generator().manual_seed(0)
    centres = torch.stack((0.3 + 0.05 * torch.arange(7, dtype=F64), 0.1 * (-1.0) ** torch.arange(7, dtype=F64)), -1)
    pos = centres.repeat_interleave(5, 0)[None] + 0.002 * torch.randn(2, 35, 2, dtype=F64, generator=g)
    ang = 0.02 * torch.randn(2, 35, dtype=F64, generator=g)
    bics = suggest_n_phases(pos.mean(0, keepdim=True), range(1, 8))[1]
    assert min(bics, key=bics.get) == 7  # premise
    skill = Skill.fit(pos, ang, systems_2d(), "bic")
    assert skill.phases.n_phases == min(range(1, 7), key=bics.get)
    assert skill.phases.n_phases > 1 and Skill.fit(pos, ang, systems_2d(), "bic", phase_reg=1e-2).phases.n_phases == 1


def test_the_regularisation_warning_names_each_unstable_column_and_its_winners():
    """Its cells: each column whose winner changes over the sane range's 9 factors, with the
    winners in order (``M1`` the first system), from an independent evaluation."""
    pos, ang = _arcs()
    floor = (2 * DEFAULT_FLOOR[0], DEFAULT_FLOOR[1])
    with pytest.warns(UserWarning, match="regularisation alone") as caught:
        skill = Skill.fit(
            pos,
            ang,
            systems_2d(),
            3,
            criterion="likelihood",
            anchors=[(KEY, 3)],
            anchor_cov="key",
            terminal_steps=END,
            terminal_cov="final",
            floor=floor,
        )
    columns = _columns(skill, pos, "likelihood", floor)
    cells = []
    for c, label in enumerate(["P1", "P2", "P3", f"a{KEY}", "end"]):
        winners = []
        for f in torch.logspace(-1, 1, 9, dtype=F64).tolist():
            scores = torch.stack([torch.logdet(covs[c] - P[c] + f**2 * P[c]) + v[c] for covs, P, v in columns])
            w = int(_winner(scores[:, None], LIKELIHOOD_TIE_MARGIN)[0])
            winners += [w] if not winners or winners[-1] != w else []
        if len(winners) > 1:
            cells.append(f"{label}: " + " -> ".join(f"M{w + 1}" for w in winners))
    assert len(cells) == 2  # premise: P3 and a20 flip inside the range
    messages = [str(w.message) for w in caught if "regularisation alone" in str(w.message)]
    assert messages == [
        f"the selected system changes with the regularisation alone ({', '.join(cells)}, as its "
        "standard deviations go from x0.1 to x10): the demonstrations do not decide it there; "
        "see Skill.stability()"
    ]


@pytest.mark.parametrize("vague_steps, warns", [(0, False), (1, False), (2, False), (3, True), (8, True)])
def test_the_separation_warning_fires_past_a_quarter_of_vague_steps(vague_steps, warns):
    """Weights ``h (3, 8)``: steps without a phase of weight >= 0.5 ("vague"), the others
    dominated by phase 0. It warns when more than 2 of the 8 steps (a quarter) are vague."""
    h = torch.tensor([0.9, 0.05, 0.05], dtype=F64)[:, None].repeat(1, 8)
    h[:, :vague_steps] = torch.tensor([0.4, 0.3, 0.3], dtype=F64)[:, None]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _warn_if_not_temporal(h, "mean")
    assert [str(w.message) for w in caught] == (
        [
            f"the phases are not separated in time: at {vague_steps / 8:.0%} of the steps no phase has weight >= 0.5, "
            "so the GMM grouped the samples by position rather than by time"
        ]
        if warns
        else []
    )


def test_a_step_split_evenly_between_two_phases_has_a_dominant_phase():
    """Weight 0.5 is ``>= 0.5``: two phases sharing every step evenly do not warn."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        _warn_if_not_temporal(torch.full((2, 8), 0.5, dtype=F64), "demonstrations")


def test_anchor_windows_at_the_edges_and_side_by_side_are_accepted():
    """The first step, a window reaching back to step 0, windows that touch, and an anchor just
    before the terminal steps are valid; one on the single terminal step is not."""
    pos, ang = _arcs()
    anchors = [(0, 1), (5, 5), (7, 2), (10, 3), (T - 2, 1)]  # steps 0, 1..5, 6..7, 8..10, T - 2
    skill = Skill.fit(pos, ang, systems_2d(), 3, anchors=anchors, terminal_steps=1)
    assert skill.anchors == anchors
    with pytest.raises(
        ValueError, match=r"anchors: the window of \(39, 1\) overlaps another anchor's or the terminal steps"
    ):
        Skill.fit(pos, ang, systems_2d(), 3, anchors=[(T - 1, 1)], terminal_steps=1)


def test_a_selection_of_one_system_throughout_is_that_systems_own_problem():
    """Where one system wins every step, ``"selected"`` hands the solver that system's residual
    and precisions (the problem of ``"system:<i>"``, so the plans are the same bit for bit),
    not a selection that would evaluate every system's residual and Jacobian to keep one."""
    pos, ang = _arcs()
    skill = Skill.fit(pos, ang, systems_2d(), 3, tie_margin=1e9)  # every tie to the first system
    assert bool((skill.selected == 0).all())
    residual, precision = skill.residual(ARM, "selected")
    own, own_precision = skill.residual(ARM, "system:0")
    assert not isinstance(residual, SelectedResidual) and type(residual) is type(own)
    assert torch.equal(precision, own_precision)
    q = (torch.tensor([0.3, 0.9, 1.2], dtype=F64) + 0.5 * torch.linspace(0, 1, skill.n_steps, dtype=F64)[:, None])[None]
    torch.testing.assert_close(residual(q), own(q), rtol=0, atol=0)
