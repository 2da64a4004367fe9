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
"""

from __future__ import annotations

import numpy as np

from fbg_env.sim.scope_config import ScopeConfig

#: Features :func:`actuator_features` makes of one actuator state.
NUM_ACTUATOR_FEATURES = 4

_SCOPE = ScopeConfig()
_INSERTION_LOW_MM, _INSERTION_HIGH_MM = _SCOPE.insertion_range_mm
_MAX_BEND_RAD = _SCOPE.max_bend_rad


def actuator_features(actuators: np.ndarray) -> np.ndarray:
    """The (B, 4) float32 network inputs of actuator states ``actuators`` (B, 3): insertion
    mm, roll rad, tendon bend rad (see the module docstring)."""
    values = np.asarray(actuators, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != 3:
        raise ValueError(
            "actuator_features: actuators must have shape (B, 3) (insertion mm, roll rad, "
            f"tendon bend rad), got {values.shape}"
        )
    span = _INSERTION_HIGH_MM - _INSERTION_LOW_MM
    features = np.empty((values.shape[0], NUM_ACTUATOR_FEATURES), dtype=np.float32)
    features[:, 0] = 2.0 * (values[:, 0] - _INSERTION_LOW_MM) / span - 1.0
    features[:, 1] = np.cos(values[:, 1])
    features[:, 2] = np.sin(values[:, 1])
    features[:, 3] = values[:, 2] / _MAX_BEND_RAD
    return features


__all__ = ["NUM_ACTUATOR_FEATURES", "actuator_features"]
