"""The generalisation sweep's bookkeeping: nested demonstration sets, the protocols' options, the
command line's refusals and the summary of logged trials."""

from __future__ import annotations

import pytest

from experiments import generalisation as gen
from torchgeom.sim import load_object
from torchgeom.trials import nested_subset


def test_smaller_sets_nest_in_larger_ones_and_differ_between_seeds():
    sets = {n: nested_subset("chips_can", 100, 10, n) for n in (2, 3, 4, 6, 10)}
    assert sets[10] == list(range(10))
    for small, large in ((2, 3), (3, 4), (4, 6), (6, 10)):
        assert set(sets[small]) < set(sets[large]) and len(sets[small]) == small
    assert nested_subset("chips_can", 100, 10, 4) == sets[4]  # a function of the seed and the object
    assert any(nested_subset("chips_can", s, 10, 4) != sets[4] for s in (101, 102, 103))
    with pytest.raises(ValueError, match="n must be"):
        nested_subset("chips_can", 100, 3, 4)


def test_the_paper_protocol_is_one_gaussian_per_phase_without_the_symmetry():
    can = load_object("chips_can")
    paper, library = gen.protocol_options(can, "paper"), gen.protocol_options(can, "library")
    assert (paper.modes, paper.symmetry, paper.criterion) == (False, False, "logdet")
    assert (library.modes, library.symmetry) == (True, True)
    assert gen.protocol_options(can, "library", "likelihood").criterion == "likelihood"
    # Everything else is the library's: the two protocols differ in these two settings only.
    assert {k for k in paper.to_json() if paper.to_json()[k] != library.to_json()[k]} == {"modes", "symmetry"}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--objects", "lid_box"], "are not grasp objects"),
        (["--spreads", "huge"], "--spreads: unknown"),
        (["--methods", "M4"], "--methods: unknown"),
        (["--demos", "1,3"], "--demos: expected integers >= 2"),
        (["--demos", "two"], "--demos: expected comma-separated integers"),
        (["--protocols", ""], "--protocols: unknown empty list"),
    ],
)
def test_the_command_line_refuses_by_option(argv, message):
    with pytest.raises(SystemExit, match=message):
        gen.parse(gen.arguments().parse_args(argv))


def test_the_summary_counts_per_seed_and_reasons():
    plan = {"specs": [load_object("chips_can")], "seeds": [100, 101], "demos": [2, 6], "methods": ["M1"], "trials": 2}
    base = {"task": "chips_can", "spread": "wide", "protocol": "paper", "method": "M1"}
    records = [
        {**base, "demos": 2, "seed": 100, "trial": 0, "success": True, "reason": "success"},
        {**base, "demos": 2, "seed": 100, "trial": 1, "success": False, "reason": "collision"},
        {**base, "demos": 2, "seed": 101, "trial": 0, "success": False, "reason": "missed"},
        {**base, "demos": 6, "seed": 101, "trial": 0, "success": True, "reason": "success"},
        {**base, "demos": 6, "seed": 7, "trial": 0, "success": False, "reason": "missed"},  # not a reported seed
        {**base, "demos": 6, "seed": 101, "trial": 2, "success": False, "reason": "missed"},  # beyond --trials
    ]
    cells = gen.summarise(records, plan)["chips_can"]["wide"]["paper"]["M1"]
    assert cells["2"]["successes"] == 1 and cells["2"]["trials"] == 3
    assert cells["2"]["per_seed"] == {"100": {"successes": 1, "trials": 2}, "101": {"successes": 0, "trials": 1}}
    assert cells["2"]["reasons"] == {"collision": 1, "missed": 1}
    assert cells["6"]["trials"] == 1 and cells["6"]["reasons"] == {}
    table = gen.markdown(gen.summarise(records, plan), plan)
    assert "| wide | paper | M1 | 1/3 (1 0) | 1/1 (1) |" in table
