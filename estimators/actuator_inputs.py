"""The actuator state as an input of a learned estimator, beside the strains.

The strains say how the tube is bent; the actuator state (what the robot's encoders report:
the insertion, mm, the roll and the tendon bend, rad) says where the tube meets what it is
inserted through. In a kidney most contact rows have two contacts of similar force, the
distal tube on a wall and the shaft on the access sheath's lip, and the lip's place along the
tube moves with the insertion (its arc falls from about 85 mm to 58 mm over the insertion
range on the kidney test set). A network that reads the insertion knows where that second
contact can be.

:func:`actuator_features` scales the state to the network's inputs: the insertion mapped
from :attr:`~fbg_env.sim.scope_config.ScopeConfig.insertion_range_mm` to [-1, 1], the roll as
its cosine and sine (no wrap at +-pi), the bend divided by
:attr:`~fbg_env.sim.scope_config.ScopeConfig.max_bend_rad`. Units: mm, rad.

With ``motion=True`` (level 2 of a network's ``actuator_inputs``) three more features say how
the actuators moved over the last control step: the change of each (mm, rad, rad) divided by
what its rate limit allows in one step of the env's default control period
(:data:`~fbg_env.envs.task.DEFAULT_CONTROL_PERIOD_S`), so in [-1, 1] at that
period. Friction at the sheath and the walls acts against the motion, so the direction of
the last stroke may say how the force is shared between the tip's contact and the shaft's (a
plausible reason for what they buy, not a checked one). A network that reads them was trained
at that period; at another period the change scales with it.

The actuator rows the env and the data sets hand to an estimator are (B, 6): the state and
its change over the last control step
(:data:`~fbg_env.estimation.interface.ACTUATOR_ROW_COLUMNS`); a network that reads the state
only takes the first three columns, and accepts (B, 3) too.
"""

from __future__ import annotations

import numpy as np

from fbg_env.envs.task import DEFAULT_CONTROL_PERIOD_S
from fbg_env.estimation.interface import ACTUATOR_ROW_COLUMNS
from fbg_env.sim.scope_config import ScopeConfig

#: Features :func:`actuator_features` makes of one actuator state.
NUM_ACTUATOR_FEATURES = 4
#: Features ``motion=True`` adds: the change of each actuator over the last control step.
NUM_MOTION_FEATURES = 3
#: The levels of a network's ``actuator_inputs``: 0 none, 1 the state, 2 the state and its
#: change over the last control step.
ACTUATOR_INPUT_LEVELS = (0, 1, 2)

_SCOPE = ScopeConfig()
_INSERTION_LOW_MM, _INSERTION_HIGH_MM = _SCOPE.insertion_range_mm
_MAX_BEND_RAD = _SCOPE.max_bend_rad
# the largest change in one control step of the default period: mm, rad, rad
_MAX_STEP = np.asarray(_SCOPE.max_rates, dtype=np.float64) * DEFAULT_CONTROL_PERIOD_S


def num_features(level: int) -> int:
    """Actuator features a network with ``actuator_inputs`` = ``level`` reads (0, 4 or 7)."""
    if level not in ACTUATOR_INPUT_LEVELS:
        raise ValueError(f"actuator_inputs must be one of {ACTUATOR_INPUT_LEVELS}, got {level!r}")
    return (0, NUM_ACTUATOR_FEATURES, NUM_ACTUATOR_FEATURES + NUM_MOTION_FEATURES)[level]


def actuator_features(actuators: np.ndarray, motion: bool = False) -> np.ndarray:
    """The (B, 4) float32 network inputs of actuator rows ``actuators`` (B, 3) or (B, 6):
    insertion mm, roll rad, tendon bend rad (and their changes over the last control step);
    with ``motion`` (B, 7), which needs the (B, 6) rows (see the module docstring)."""
    values = np.asarray(actuators, dtype=np.float64)
    allowed = (ACTUATOR_ROW_COLUMNS,) if motion else (3, ACTUATOR_ROW_COLUMNS)
    if values.ndim != 2 or values.shape[1] not in allowed:
        wanted = (
            "(B, 6) (insertion mm, roll rad, tendon bend rad and their changes over the last "
            "control step)"
            if motion
            else "(B, 3) or (B, 6) (insertion mm, roll rad, tendon bend rad[, their changes])"
        )
        raise ValueError(
            f"actuator_features: actuators must have shape {wanted}, got {values.shape}"
        )
    span = _INSERTION_HIGH_MM - _INSERTION_LOW_MM
    count = num_features(2 if motion else 1)
    features = np.empty((values.shape[0], count), dtype=np.float32)
    features[:, 0] = 2.0 * (values[:, 0] - _INSERTION_LOW_MM) / span - 1.0
    features[:, 1] = np.cos(values[:, 1])
    features[:, 2] = np.sin(values[:, 1])
    features[:, 3] = values[:, 2] / _MAX_BEND_RAD
    if motion:
        features[:, NUM_ACTUATOR_FEATURES:] = values[:, 3:] / _MAX_STEP
    return features


__all__ = [
    "ACTUATOR_INPUT_LEVELS",
    "ACTUATOR_ROW_COLUMNS",
    "NUM_ACTUATOR_FEATURES",
    "NUM_MOTION_FEATURES",
    "actuator_features",
    "num_features",
]
