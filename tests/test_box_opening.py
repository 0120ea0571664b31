"""The box opening's sweep on one trial: the box's pose varies by default, the files agree."""

import json

import numpy as np
import pytest

from experiments import box_opening
from torchgeom.imitation import MultiModeSkill, load_plans
from torchgeom.sim import load_object

pytestmark = [pytest.mark.pybullet, pytest.mark.slow]


def test_box_opening_smoke_varies_the_box_and_writes_its_table(tmp_path):
    result = box_opening.main(["--methods", "M1", "--trials", "2", "--no-figures", "--out", str(tmp_path)])
    records = [json.loads(line) for line in (tmp_path / "trials.jsonl").read_text().splitlines()]
    assert [(r["task"], r["method"], r["trial"]) for r in records] == [("lid_box", "M1", 0), ("lid_box", "M1", 1)]
    assert all(r["object_noise"] for r in records)
    spec = load_object("lid_box")
    plans, _, _ = load_plans(tmp_path / "plans" / "lid_box__M1.npz")
    offsets = np.linalg.norm(plans.object_position.numpy() - np.array(spec.position), axis=-1)
    assert (offsets > 0).all() and (offsets <= box_opening.BOX_POSE[0]).all()
    assert (np.abs(np.degrees(plans.object_yaw.numpy() - spec.yaw)) <= box_opening.BOX_POSE[1]).all()
    assert 0 < plans.close_step < plans.states.shape[1] - 1  # the lid closes mid-plan, then opens
    # the skill on disk is the one planned: in the hinge's frame, holding the closing state
    skill = MultiModeSkill.load(tmp_path / "skills" / "lid_box.skill")
    assert skill.close_step == plans.close_step and skill.options.close_anchor == box_opening.CLOSE_ANCHOR
    assert np.allclose(skill.frame[0].numpy(), spec.hinge.position) and skill.modes[0].anchors == [
        (skill.close_step, 10)
    ]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary == {"lid_box": {"M1": {"successes": sum(r["success"] for r in records), "trials": 2}}}
    assert result["summary"] == summary
    assert "| lid_box |" in (tmp_path / "box_opening.md").read_text()
