"""PyBullet evaluation: the scene (table, Panda, object), objects as data files, execution scored by physics.

``load_object`` reads an object file (``urdf/objects/NAME.toml`` or any path), ``run_trial``
executes a joint plan and returns a ``Verdict`` (the object placed off its pose by a
``Perturbation``, or moved or the hand pushed during the approach by an ``ObjectMove`` or a
``Push``); ``filmstrip`` draws a trial's frames.
"""

from torchgeom.sim.execute import run_trial, run_trials, scorer_constants
from torchgeom.sim.objects import ObjectSpec, load_object, object_names
from torchgeom.sim.perturbations import ObjectMove, Perturbation, Push
from torchgeom.sim.render import filmstrip
from torchgeom.sim.scene import Scene
from torchgeom.sim.scoring import REASONS, Verdict
from torchgeom.sim.teacher import replay, run_teacher, teach
from torchgeom.sim.world import World

__all__ = [
    "World",
    "Scene",
    "ObjectSpec",
    "load_object",
    "object_names",
    "run_trial",
    "run_trials",
    "scorer_constants",
    "Perturbation",
    "ObjectMove",
    "Push",
    "Verdict",
    "REASONS",
    "filmstrip",
    "teach",
    "run_teacher",
    "replay",
]
