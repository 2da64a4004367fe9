"""The force colour map of the scope (N -> RGBA) and the wall colours of the renderer."""

from __future__ import annotations

import numpy as np

from fbg_env.envs.task import TaskConfig
from fbg_env.sim.ground_truth import GroundTruth
from fbg_env.sim.scope import TUBE_RGBA

#: Force (N) at and beyond which a segment is drawn fully red: the task's limit
#: (:class:`~fbg_env.envs.task.TaskConfig`, the paper's 0.5 N sensing range).
DEFAULT_FORCE_LIMIT_N = TaskConfig.force_limit_n

#: Colour stops of the force colour map at 0, 1/2 and 1 of the force limit (RGB in [0, 1]).
#: Red never decreases and blue never increases along the map.
_FORCE_STOPS = np.array(
    [
        TUBE_RGBA[:3],  # unloaded: the tube's own blue
        (1.0, 0.85, 0.0),  # half the limit: yellow
        (1.0, 0.08, 0.0),  # at and beyond the limit: red
    ]
)

#: Wall colours used by the renderer (opaque: TinyRenderer ignores alpha).
KIDNEY_RGBA = (0.93, 0.68, 0.64, 1.0)
SHEATH_RGBA = (0.62, 0.64, 0.70, 1.0)


def force_to_rgba(
    force_n: float | np.ndarray,
    force_limit_n: float = DEFAULT_FORCE_LIMIT_N,
    levels: int | None = None,
) -> np.ndarray:
    """Colour of a tube segment carrying ``force_n`` (N): blue (0) -> yellow -> red (>= limit).

    Args:
        force_n: contact force(s), N; any shape. Negative or NaN values count as no force.
        force_limit_n: force drawn fully red, N (> 0).
        levels: if given, quantise the force fraction to this many steps above zero (so that
            small force fluctuations do not trigger recolouring); None for a continuous map.

    Returns:
        RGBA in [0, 1], shape ``(*force_n.shape, 4)`` (alpha 1).
    """
    if not force_limit_n > 0:
        raise ValueError(f"force_limit_n must be > 0, got {force_limit_n}")
    force = np.nan_to_num(np.asarray(force_n, dtype=np.float64), nan=0.0)
    t = np.clip(force / force_limit_n, 0.0, 1.0)
    if levels is not None:
        if levels < 1:
            raise ValueError(f"levels must be >= 1, got {levels}")
        t = np.ceil(t * levels - 1e-9) / levels  # any contact at all leaves pure blue
        t = np.clip(t, 0.0, 1.0)
    u = t * (len(_FORCE_STOPS) - 1)
    i = np.minimum(np.floor(u).astype(int), len(_FORCE_STOPS) - 2)
    w = (u - i)[..., None]
    rgb = _FORCE_STOPS[i] * (1.0 - w) + _FORCE_STOPS[i + 1] * w
    return np.concatenate([rgb, np.ones((*rgb.shape[:-1], 1))], axis=-1)


def segment_forces_n(truth: GroundTruth, num_segments: int) -> np.ndarray:
    """Per-segment contact force (N): the sum of ``force_n`` of the contacts on each segment.

    Contacts whose ``link_index`` lies outside ``[0, num_segments)`` are ignored.
    """
    forces = np.zeros(num_segments)
    for contact in truth.contacts:
        if 0 <= contact.link_index < num_segments and np.isfinite(contact.force_n):
            forces[contact.link_index] += contact.force_n
    return forces
