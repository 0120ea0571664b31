"""The pipeline from recordings to plans: what Table I, the box opening and the command line
all run, and what a user with their own robot's recordings calls.

    from torchgeom.imitation import MultiModeSkill, SkillOptions, SolverOptions, plan
    skill = MultiModeSkill.fit(recordings, SkillOptions())          # aligned, modes, symmetry
    plans = plan(skill, Panda(), starts, object_position, object_yaw=yaw, options=SolverOptions())
"""

from torchgeom.imitation.multimode import MultiModeSkill
from torchgeom.imitation.options import (
    LID_SKILL,
    CloseAnchor,
    SkillOptions,
    SolverOptions,
    TrialOptions,
    object_defaults,
    paper_protocol,
)
from torchgeom.imitation.planning import Plan, load_plans, plan, save_plans

__all__ = [
    "MultiModeSkill",
    "SkillOptions",
    "SolverOptions",
    "TrialOptions",
    "CloseAnchor",
    "LID_SKILL",
    "object_defaults",
    "paper_protocol",
    "Plan",
    "plan",
    "save_plans",
    "load_plans",
]
