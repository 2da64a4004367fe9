"""Which calyx targets can the scope reach at all? A kinematic workspace check.

The scope is modelled as in the scripted controller (:mod:`agents.scripted`): a straight shaft
along the entry axis and a bending section of length ``L`` bent into one constant-curvature arc
(the free-space shape under a uniform tendon bend; checked against the chain's forward
kinematics in ``tests/fbg_env/test_reachability.py``). A configuration is (insertion ``d``, bend
``t``) with the bending plane rolled onto the target. For every configuration on a grid the tube
centreline is sampled and its *intrusion* is taken: the largest ``signed_distance + tube radius``
over the samples, i.e. how far (mm) the walls would have to give way for the free-space shape to
fit (<= 0: it fits without touching).

Two numbers describe a target:

* ``static_intrusion_mm``: the smallest intrusion of any configuration that puts the tip within
  ``success_radius_mm`` of the target;
* ``path_intrusion_mm``: the smallest, over all paths through the (d, t) grid from the start
  (d = 0, straight) to such a configuration, of the largest intrusion met on the way (a
  bottleneck shortest path). A lumen the tube could reach only by pushing through walls has a
  large path intrusion even where a final pose would fit.

The clinical anatomies (:mod:`fbg_env.anatomy.clinical_kidney`) place every calyx where the bending
section's arc faces it, so this check mostly finds a free-space path; what it flags are
infundibula narrower than the tube and bends the grid cannot follow. Whether the scope gets there
under the force limit, walls giving way by the tissue law, is measured in the simulator by
:mod:`agents.reachability_study` (``python examples/reachability_table.py``); this check is its
fast free-space prefilter. :func:`reachable_targets`
(``FBGUreteroscope-v0(target_group="reachable")``) keeps the targets whose path intrusion is at
most a tolerance (default 2 mm).
"""

from __future__ import annotations

import contextlib
import hashlib
import heapq
import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from fbg_env.anatomy import kidney as kidney_module
from fbg_env.anatomy.kidney import KidneyAnatomy
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.utils.atomic_files import atomic_write
from fbg_env.utils.paths import PathArg, as_path
from fbg_env.utils.rotations import frame_with_z

#: Default path-intrusion tolerance of :func:`reachable_targets`, mm.
DEFAULT_TOLERANCE_MM = 2.0


@dataclass(frozen=True)
class ReachGrid:
    """The configuration grid and tube sampling of the check.

    Attributes:
        insertion_step_mm: grid step of the insertion, mm.
        bend_step_rad: grid step of the bend, rad.
        bending_samples: centreline samples along the bending section.
        shaft_samples: samples along the last ``shaft_check_mm`` of the shaft.
        shaft_check_mm: length of shaft behind the bending section that is checked, mm.
        tip_start_mm: distance of the tip behind the ureteropelvic junction at zero insertion, mm
            (:class:`~fbg_env.scenes.KidneyScene`'s ``tip_start_mm``).
    """

    insertion_step_mm: float = 1.0
    bend_step_rad: float = math.radians(2.0)
    bending_samples: int = 21
    shaft_samples: int = 8
    shaft_check_mm: float = 30.0
    tip_start_mm: float = 5.0

    def __post_init__(self) -> None:
        for name in ("insertion_step_mm", "bend_step_rad", "shaft_check_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ReachGrid.{name} must be finite and > 0, got {value!r}")
        if self.bending_samples < 2 or self.shaft_samples < 1:
            raise ValueError("ReachGrid needs bending_samples >= 2 and shaft_samples >= 1")
        if not math.isfinite(self.tip_start_mm):
            raise ValueError(f"ReachGrid.tip_start_mm must be finite, got {self.tip_start_mm!r}")


@dataclass(frozen=True)
class Reachability:
    """How reachable one target is (see the module docstring); infinite when no configuration of
    the grid puts the tip within the success radius. ``insertion_mm``/``bend_rad``/``roll_rad``
    are the configuration of least intrusion among those reaching the target (NaN if none)."""

    static_intrusion_mm: float
    path_intrusion_mm: float
    insertion_mm: float
    bend_rad: float
    roll_rad: float


def arc_centreline(
    scope: ScopeConfig,
    insertion_mm: np.ndarray,
    bend_rad: np.ndarray,
    arc_mm: np.ndarray,
    tip_start_mm: float = 5.0,
) -> np.ndarray:
    """Centreline points of the shaft-plus-arc model in the entry frame, mm.

    The entry frame has the ureteropelvic junction at the origin and the entry axis along +z; the
    bend is in the x-z plane toward +x. At zero insertion the tip is ``tip_start_mm`` behind the
    junction.

    Args:
        scope: the tube (length and bending section).
        insertion_mm: insertion ``d`` beyond the start, any shape ``S``, mm.
        bend_rad: bend ``t`` >= 0 of the whole bending section, broadcastable with ``d``, rad.
        arc_mm: (K,) arc positions from the tube's proximal end, mm.
        tip_start_mm: see above, mm.

    Returns:
        (*S, K, 3) points, mm.
    """
    d, t = np.broadcast_arrays(
        np.asarray(insertion_mm, dtype=np.float64), np.asarray(bend_rad, dtype=np.float64)
    )
    s = np.asarray(arc_mm, dtype=np.float64).reshape(-1)
    length, start = scope.tube_length_mm, scope.bending_start_mm
    base = (d - length - tip_start_mm)[..., None]  # z of the proximal end
    along = np.clip(s - start, 0.0, None)  # arc length into the bending section
    kappa = (np.maximum(t, 1e-9) / scope.bending_length_mm)[..., None]
    angle = kappa * along
    lateral = (1.0 - np.cos(angle)) / kappa
    axial = np.sin(angle) / kappa
    z = base + np.minimum(s, start) + axial
    return np.stack([lateral, np.zeros_like(lateral), z], axis=-1)


def target_reachability(
    anatomy: KidneyAnatomy,
    target_mm: np.ndarray,
    scope: ScopeConfig | None = None,
    success_radius_mm: float = 3.0,
    grid: ReachGrid | None = None,
) -> Reachability:
    """The static and path intrusion of one target (anatomy frame, mm); see the module doc."""
    scope = scope if scope is not None else ScopeConfig()
    grid = grid if grid is not None else ReachGrid()
    if not (math.isfinite(success_radius_mm) and success_radius_mm > 0):
        raise ValueError(f"success_radius_mm must be finite and > 0, got {success_radius_mm!r}")
    target = np.asarray(target_mm, dtype=np.float64)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise ValueError(f"target_mm must be a finite (3,) point, got {target_mm!r}")
    frame = frame_with_z(np.asarray(anatomy.entry_axis, dtype=np.float64))
    local = frame.T @ (target - np.asarray(anatomy.entry_point_mm, dtype=np.float64))
    roll = math.atan2(local[1], local[0])
    low, high = scope.insertion_range_mm
    insertions = np.arange(low, high + 1e-9, grid.insertion_step_mm)
    bends = np.arange(0.0, scope.max_bend_rad + 1e-9, grid.bend_step_rad)
    start = scope.bending_start_mm
    arcs = np.concatenate(
        [
            np.linspace(max(0.0, start - grid.shaft_check_mm), start, grid.shaft_samples + 1)[:-1],
            np.linspace(start, scope.tube_length_mm, grid.bending_samples),
        ]
    )
    d, t = np.meshgrid(insertions, bends, indexing="ij")
    points = arc_centreline(scope, d, t, arcs, grid.tip_start_mm)  # (D, T, K, 3), bend along x
    c, s = math.cos(roll), math.sin(roll)
    rolled = np.stack(
        [points[..., 0] * c - points[..., 1] * s, points[..., 0] * s + points[..., 1] * c],
        axis=-1,
    )
    entry_frame = np.concatenate([rolled, points[..., 2:]], axis=-1)
    world = entry_frame @ frame.T + np.asarray(anatomy.entry_point_mm, dtype=np.float64)
    radius = scope.tube_radius_mm
    intrusion = (
        anatomy.signed_distance(world.reshape(-1, 3)).reshape(world.shape[:3]).max(axis=-1) + radius
    )
    tip_distance = np.linalg.norm(world[:, :, -1] - target, axis=-1)
    goal = tip_distance <= success_radius_mm
    if not goal.any():
        return Reachability(math.inf, math.inf, math.nan, math.nan, roll)
    masked = np.where(goal, intrusion, np.inf)
    i, j = np.unravel_index(int(np.argmin(masked)), masked.shape)
    return Reachability(
        static_intrusion_mm=float(masked[i, j]),
        path_intrusion_mm=_bottleneck(intrusion, goal),
        insertion_mm=float(insertions[i]),
        bend_rad=float(bends[j]),
        roll_rad=roll,
    )


def _bottleneck(cost: np.ndarray, goal: np.ndarray) -> float:
    """Smallest over 4-connected grid paths from cell (0, 0) to a ``goal`` cell of the largest
    ``cost`` on the path (Dijkstra with max instead of sum)."""
    rows, cols = cost.shape
    best = np.full(cost.shape, np.inf)
    best[0, 0] = cost[0, 0]
    heap = [(float(cost[0, 0]), 0, 0)]
    while heap:
        value, i, j = heapq.heappop(heap)
        if value > best[i, j]:
            continue
        if goal[i, j]:
            return value
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < rows and 0 <= b < cols:
                candidate = max(value, float(cost[a, b]))
                if candidate < best[a, b]:
                    best[a, b] = candidate
                    heapq.heappush(heap, (candidate, a, b))
    return math.inf


def reachable_targets(
    anatomy: KidneyAnatomy,
    scope: ScopeConfig | None = None,
    success_radius_mm: float = 3.0,
    tolerance_mm: float = DEFAULT_TOLERANCE_MM,
    grid: ReachGrid | None = None,
    cache_dir: PathArg | None = None,
) -> np.ndarray:
    """Indices into ``anatomy.targets_mm`` whose path intrusion is at most ``tolerance_mm``.

    The path intrusions are memoised per process (an environment rebuilt for every episode, as
    in the ablation, checks each anatomy once), and with ``cache_dir`` also stored there (one
    small JSON record per anatomy, scope, radius and grid, keyed also on this module's and the
    anatomy module's source), so that other processes read them: a sharded env's workers, the
    next run. The default anatomy's 9 targets take about 8 s to check here. A damaged record is
    checked again and rewritten; a folder that cannot be written is not an error."""
    if not (math.isfinite(tolerance_mm) and tolerance_mm >= 0):
        raise ValueError(f"tolerance_mm must be finite and >= 0, got {tolerance_mm!r}")
    paths = _path_intrusions(
        json.dumps(anatomy.to_dict(), sort_keys=True),
        scope if scope is not None else ScopeConfig(),
        float(success_radius_mm),
        grid if grid is not None else ReachGrid(),
        None if cache_dir is None else as_path(cache_dir, "cache_dir"),
        len(anatomy.targets_mm),
    )
    return np.asarray([k for k, p in enumerate(paths) if p <= tolerance_mm], dtype=np.int64)


def _path_intrusions(
    anatomy_json: str,
    scope: ScopeConfig,
    success_radius_mm: float,
    grid: ReachGrid,
    cache_dir: Path | None,
    count: int,
) -> tuple[float, ...]:
    """The path intrusions of the anatomy's ``count`` targets: the record in ``cache_dir`` if
    there is a sound one, else :func:`_checked_path_intrusions` (memoised per process), then
    stored there."""
    if cache_dir is None:
        return _checked_path_intrusions(anatomy_json, scope, success_radius_mm, grid)
    key = json.dumps(
        [anatomy_json, repr(scope), repr(success_radius_mm), repr(grid), _source_digest()]
    )
    record = cache_dir / f"reach_{hashlib.sha256(key.encode()).hexdigest()[:20]}.json"
    stored = _read_intrusions(record, count)
    if stored is not None:
        return stored
    paths = _checked_path_intrusions(anatomy_json, scope, success_radius_mm, grid)
    with contextlib.suppress(OSError):  # a read-only cache folder: checked again next time
        atomic_write(record, lambda stream: json.dump(list(paths), stream), binary=False)
    return paths


@lru_cache(maxsize=64)
def _checked_path_intrusions(
    anatomy_json: str, scope: ScopeConfig, success_radius_mm: float, grid: ReachGrid
) -> tuple[float, ...]:
    anatomy = KidneyAnatomy.from_dict(json.loads(anatomy_json))
    return tuple(
        target_reachability(anatomy, target, scope, success_radius_mm, grid).path_intrusion_mm
        for target in anatomy.targets_mm
    )


@lru_cache(maxsize=1)
def _source_digest() -> str:
    """SHA-256 of the code the path intrusions come from (this module and the anatomy's
    signed distance): an edit to either makes the stored records stale."""
    digest = hashlib.sha256()
    for module in (__file__, kidney_module.__file__):
        digest.update(Path(module).read_bytes())
    return digest.hexdigest()


def _read_intrusions(path: Path, count: int) -> tuple[float, ...] | None:
    """The ``count`` path intrusions (mm) stored at ``path``, or None if there is no such
    record or it is damaged (not JSON, another length, not numbers, NaN)."""
    try:
        values = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(values, list) or len(values) != count:
        return None
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return None
    paths = tuple(float(v) for v in values)
    return None if any(math.isnan(p) for p in paths) else paths
