"""Procedural kidney anatomy, its meshes and signed-distance grids, and kinematic reachability.

The procedural generator lives in :mod:`fbg_env.anatomy.kidney`; its public names are
re-exported here so ``from fbg_env.anatomy import sample_kidney`` keeps working.
"""

from fbg_env.anatomy.kidney import GROUPS, Calyx, KidneyAnatomy, KidneyConfig, sample_kidney

__all__ = ["GROUPS", "Calyx", "KidneyAnatomy", "KidneyConfig", "sample_kidney"]
