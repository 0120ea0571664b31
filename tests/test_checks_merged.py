"""One module of input checks: the scalar, range and choice checks of the grasp families, the
object files and the solver are torchgeom.checks', with one message style."""

from __future__ import annotations

import copy
import importlib
import math

import numpy as np
import pytest
import tomllib
import torch

from torchgeom import checks, ilqr
from torchgeom.sim import families
from torchgeom.sim.objects import objects_dir, parse_object

F64 = torch.float64


@pytest.mark.parametrize(
    "bounds, value, words",
    [
        ({}, math.nan, "must be a finite number"),
        ({"low": 0, "low_open": True}, 0.0, "must be a finite positive number"),
        ({"low": 0}, -1.0, "must be a finite number >= 0"),
        ({"low": 2.5, "low_open": True}, 2.5, "must be a finite number > 2.5"),
        ({"high": 1}, 2.0, "must be a finite number <= 1"),
        ({"low": 0, "high": 1}, 1.5, r"must lie in \[0, 1\]"),
        ({"low": 0, "high": 1, "low_open": True, "high_open": True}, 1.0, r"must lie in \(0, 1\)"),
        ({"low": 0, "high": 1, "high_open": True}, math.inf, r"must lie in \[0, 1\)"),
    ],
)
def test_check_number_names_the_argument_and_the_interval(bounds, value, words):
    with pytest.raises(ValueError, match=rf"^x {words}, got {value}$"):
        checks.check_number("x", value, **bounds)


def test_check_number_returns_a_float_and_refuses_what_is_not_a_number():
    assert checks.check_number("x", np.int64(3), 0, 3) == 3.0 and type(checks.check_number("x", 1)) is float
    assert checks.check_number("x", 0.0, 0, 1) == 0.0 and checks.check_number("x", 1.0, 0, 1) == 1.0
    for bad in (True, "1", None, [1.0]):
        with pytest.raises(TypeError, match="x must be a real number"):
            checks.check_number("x", bad)
    # The wrappers keep their messages.
    with pytest.raises(ValueError, match=r"^dt must be a finite positive number, got -1.0$"):
        checks.check_positive("dt", -1.0)
    with pytest.raises(ValueError, match=r"^reg must be a finite number >= 0, got inf$"):
        checks.check_nonnegative("reg", math.inf)


def test_check_choice_names_the_options_and_compares_no_array_elementwise():
    assert checks.check_choice("solver", "dense", ("riccati", "dense")) == "dense"
    for bad in ("lu", ["dense"], torch.tensor([1.0]), np.array(["dense"]), None):
        with pytest.raises(ValueError, match=r"^solver must be one of 'riccati', 'dense', got "):
            checks.check_choice("solver", bad, ("riccati", "dense"))


def test_the_modules_keep_no_validators_of_their_own():
    solver = importlib.import_module("torchgeom.control.ilqr")  # the package exports the function
    assert not [name for name in ("_number", "_nonneg", "_positive", "_pair2") if hasattr(families, name)]
    assert not hasattr(solver, "_integer")


# -- grasp families: the key's name in checks' message, a wrong type a ValueError of the file --
def _ring(**change):
    table = {
        "family": "ring",
        "pregrasp_distance": 0.12,
        "position_noise": 0.002,
        "angle_noise": 2.0,
        "start_noise": 0.1,
        "duration": [3.0, 4.0],
        "dwell": 1.0,
        "grasp_height": 0.01,
        "azimuth_bands": [[100, 160]],
        "tilt": [0, 10],
        "hand_x": "down",
    }
    return {**table, **change}


@pytest.mark.parametrize(
    "change, message",
    [
        ({"dwell": -1.0}, r"\[teacher\]\.dwell must be a finite number >= 0, got -1.0"),
        ({"dwell": True}, r"\[teacher\]\.dwell must be a real number, got bool True"),
        ({"pregrasp_distance": 0}, r"\[teacher\]\.pregrasp_distance must be a finite positive number, got 0.0"),
        ({"grasp_height": math.inf}, r"\[teacher\]\.grasp_height must be a finite number, got inf"),
        ({"duration": [0.0, 4.0]}, r"\[teacher\]\.duration\[0\] must be a finite positive number, got 0.0"),
        ({"tilt": [0, "x"]}, r"\[teacher\]\.tilt\[1\] must be a real number"),
        ({"azimuth_bands": [[0, 10], [20]]}, r"\[teacher\]\.azimuth_bands\[1\] must be \[min, max\], got \[20\]"),
        ({"hand_x": "left"}, r"\[teacher\]\.hand_x must be one of 'down', 'up', got 'left'"),
        ({"family": ["ring"]}, r"\[teacher\]\.family must be one of 'ring', .*, got \['ring'\]"),
    ],
)
def test_family_keys_are_checked_by_checks(change, message):
    with pytest.raises(ValueError, match=rf"^can\.toml: {message}"):
        families.parse_family(_ring(**change), "can.toml")


def test_the_hinge_share_is_a_fraction():
    table = _ring(
        family="hinge",
        grasp_point=[0.1, 0.0, 0.05],
        approach=[0, 0, -1],
        close=[1, 0, 0],
        edge=[0, 1, 0],
        edge_offset=[-0.01, 0.01],
        open_angle=[60, 70],
        open_time=[2, 3],
        wrist_turn=1.5,
    )
    for key in ("grasp_height", "azimuth_bands", "tilt", "hand_x"):
        del table[key]
    with pytest.raises(ValueError, match=r"^lid\.toml: \[teacher\]\.wrist_turn must lie in \[0, 1\], got 1.5$"):
        families.parse_family(table, "lid.toml")


# -- object files ----------------------------------------------------------------------------
def _spec(name):
    with open(objects_dir() / f"{name}.toml", "rb") as handle:
        return tomllib.load(handle)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(mass=-1.0), r"key 'mass' must be a finite positive number, got -1.0"),
        (lambda d: d.update(mass="heavy"), r"key 'mass' must be a number, got 'heavy'"),
        (lambda d: d.update(task="push"), r"key 'task' must be one of 'grasp', 'lid', got 'push'"),
        (lambda d: d["shapes"][0].update(type="cone"), r"key 'shapes\[0\]\.type' must be one of 'cylinder', "),
        (lambda d: d["shapes"][0].update(link="lid"), r"key 'shapes\[0\]\.link' must be one of 'body', got 'lid'"),
        (lambda d: d["friction"].update(spinning=-0.1), r"key 'friction\.spinning' must be a finite number >= 0"),
        (
            lambda d: d["placement"].update(position=[0.5, math.nan, 0.0]),
            r"key 'placement\.position\[1\]' must be a finite number, got nan",
        ),
    ],
)
def test_object_keys_are_checked_by_checks(edit, message):
    data = copy.deepcopy(_spec("chips_can"))
    edit(data)
    with pytest.raises(ValueError, match=rf"^can\.toml: {message}"):
        parse_object(data, "can.toml")


def test_the_lid_contact_fraction_lies_in_0_1():
    data = copy.deepcopy(_spec("lid_box"))
    data["success"]["min_contact_fraction"] = 1.5
    with pytest.raises(ValueError, match=r"^box: key 'success\.min_contact_fraction' must lie in \(0, 1\], got 1.5$"):
        parse_object(data, "box")


# -- the solver ------------------------------------------------------------------------------
def _solve(**change):
    args = dict(
        residual=lambda q: q[..., :2],
        q0=torch.zeros(2, 3, dtype=F64),
        horizon=5,
        dt=0.1,
        control_weight=0.1,
        precision=torch.eye(2, dtype=F64).expand(5, 2, 2),
    )
    args.update(change)
    return ilqr(**args)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"horizon": 2.5}, r"horizon must be an int >= 1, got 2.5"),
        ({"max_iter": True}, r"max_iter must be an int >= 0, got True"),
        ({"track_from": 6}, r"track_from must be an int in \[0, the horizon T = 5\], got 6"),
        ({"solver": "lu"}, r"solver must be one of 'riccati', 'cyclic', 'dense', got 'lu'"),
        ({"limit_weight": -1.0}, r"limit_weight must be a finite number >= 0, got -1.0"),
        ({"ls_factor": 1.0}, r"ls_factor must lie in \(0, 1\), got 1.0"),
        ({"threads": 0}, r"threads must be an int >= 1, got 0"),
        ({"n_warm_starts": -1}, r"n_warm_starts must be an int >= 0, got -1"),
        ({"ls_max_steps": 0}, r"ls_max_steps must be an int >= 1, got 0"),
    ],
)
def test_solver_options_are_checked_by_checks(change, message):
    with pytest.raises(ValueError, match=rf"^{message}$"):
        _solve(**change)
    assert _solve(horizon=np.int64(5), track_from=np.int64(5), max_iter=np.int64(2)).u.shape == (2, 5, 3)
