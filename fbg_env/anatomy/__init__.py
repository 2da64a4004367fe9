"""The kidney: its records and signed distance (:mod:`~fbg_env.anatomy.kidney`), the clinical
generator (:mod:`~fbg_env.anatomy.clinical_kidney`), meshes, distance grids and kinematic
reachability.

The public names of the first two are re-exported here, so ``from fbg_env.anatomy import
sample_kidney`` works.
"""

from fbg_env.anatomy.clinical_kidney import KidneyConfig, TruncatedNormal, sample_kidney
from fbg_env.anatomy.kidney import ENTRY_AXIS, GROUPS, Calyx, KidneyAnatomy

__all__ = [
    "ENTRY_AXIS",
    "GROUPS",
    "Calyx",
    "KidneyAnatomy",
    "KidneyConfig",
    "TruncatedNormal",
    "sample_kidney",
]
