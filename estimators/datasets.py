"""Strain data sets for training and evaluating the estimators: simulated the way the paper did.

Three kinds, all stored as one :class:`StrainDataset` (one row per strain measurement):

* ``static`` (:func:`generate_static`, paper Sec. IV-B): the data-collection platform. Per sample a
  new device calibration and temperature offset, an in-plane tendon bend drawn uniformly in
  +/-270 deg, and (with ``contact_probability``) a force-controlled probe pressing within the
  distal 90 mm of the tube with 0-500 mN from the inside or the outside of the bend. The chain
  settles to equilibrium, then the ground truth and one noisy strain measurement are recorded.
* ``dynamic`` (:func:`generate_dynamic`, paper Sec. IV-C): from an initial bend of 30, 85, 120 or
  185 deg in contact with the probe, the probe holds its position while the bend sweeps at the rate
  limit to 270 deg and back; every control step is a row. Contacts come and go as in the paper.
* ``kidney`` (:func:`generate_kidney`): trajectories inside procedural kidneys (insert, then sweep
  the bend out and back with some roll; wall contacts occur).

Labels are always the *actual* ground truth at the recorded instant (the force the chain really
carries, where it really is), never the commanded probe values; those are kept beside the labels
(``commanded_force_n``, ``commanded_arc_mm``) only to measure how often a contact slipped.

Randomness: one ``np.random.SeedSequence(seed)`` spawns a child per sample (static) or trajectory
(dynamic, kidney); each is processed by a simulator restored to its initial state, so the result
does not depend on the number of worker processes.

Units: mm, N, rad, 1/m, rad/m, microstrain (µε), s.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import time
import zipfile
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fbg_env.atomic_files import atomic_write
from fbg_env.cli_args import non_negative_int, positive_int

#: Version of the on-disk format; :meth:`StrainDataset.load` refuses any other.
FORMAT_VERSION = 1

#: The kinds of data set the generators produce ("mixed" for concatenations of several kinds).
KINDS = ("static", "dynamic", "kidney")

#: Default contact threshold of the labels, N: a smaller force counts as no contact.
DEFAULT_CONTACT_THRESHOLD_N = 1e-3

#: The paper's dynamic tests: initial bends (deg) in contact with the fixture.
PAPER_INITIAL_BENDS_DEG = (30.0, 85.0, 120.0, 185.0)

# name -> (shape after N, with "M" for the node count; dtype; must be finite)
_ROW_FIELDS: dict[str, tuple[tuple[Any, ...], Any, bool]] = {
    "strains_ue": (("M",), np.float32, False),
    "curvature_per_m": (("M",), np.float64, True),
    "bend_direction_rad": (("M",), np.float64, True),
    "twist_rate_rad_per_m": (("M",), np.float64, True),
    "curvature_vector_per_m": (("M", 2), np.float64, True),
    "node_positions_mm": (("M", 3), np.float64, True),
    "tip_mm": ((3,), np.float64, True),
    "force_n": ((), np.float64, True),
    "force_location_mm": ((), np.float64, True),
    "contact": ((), np.bool_, True),
    "sequence_id": ((), np.int64, True),
    "time_index": ((), np.int64, True),
    "actuators": ((3,), np.float64, True),
    "commanded_force_n": ((), np.float64, True),
    "commanded_arc_mm": ((), np.float64, True),
    "temperature_c": ((), np.float64, True),
}
_METADATA_KEY = "metadata_json"
_NODE_ARC_KEY = "node_arc_mm"


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _json_safe(value: Any) -> Any:
    """``value`` with tuples as lists and numpy scalars as Python numbers (JSON round trip)."""
    return json.loads(json.dumps(value, default=lambda o: o.item() if hasattr(o, "item") else o))


# ---------------------------------------------------------------------- the data set
@dataclass(frozen=True, eq=False)  # arrays: compare field by field, not with ==
class StrainDataset:
    """N strain measurements of an M-grating fiber with their ground truth.

    Attributes:
        strains_ue: (N, M) float32 measured strains (noise, temperature, device errors), µε;
            NaN on dead gratings.
        curvature_per_m: (N, M) true curvature at the nodes (cell means), 1/m.
        bend_direction_rad: (N, M) true bending-plane angle in the material frame, rad.
        twist_rate_rad_per_m: (N, M) true material twist rate, rad/m.
        curvature_vector_per_m: (N, M, 2) true curvature vector (c_x, c_y), material frame, 1/m.
        node_positions_mm: (N, M, 3) true node positions in the tube base frame, mm.
        tip_mm: (N, 3) true tip position in the tube base frame, mm.
        force_n: (N,) largest contact force actually carried by the tube, N.
        force_location_mm: (N,) arc position of that contact, mm from the proximal end; 0 without
            contact (the paper's convention).
        contact: (N,) bool, ``force_n`` above the contact threshold (``metadata``).
        sequence_id: (N,) int, the sample (static) or trajectory (dynamic, kidney) of the row.
        time_index: (N,) int, control step within the sequence (0 for static samples).
        actuators: (N, 3) actuator state reached: insertion (mm), roll (rad), tendon bend (rad).
        commanded_force_n: (N,) probe force commanded for the sequence, N (0: none). Not a label.
        commanded_arc_mm: (N,) arc where the probe was aimed, mm (0: none). Not a label.
        temperature_c: (N,) true sensor temperature deviation behind the common-mode error, °C.
        node_arc_mm: (M,) arc positions of the sensing nodes, mm.
        metadata: JSON-safe provenance: format_version, kind, seed, layout, noise, generator
            settings, package version, statistics and timing.
    """

    strains_ue: np.ndarray
    curvature_per_m: np.ndarray
    bend_direction_rad: np.ndarray
    twist_rate_rad_per_m: np.ndarray
    curvature_vector_per_m: np.ndarray
    node_positions_mm: np.ndarray
    tip_mm: np.ndarray
    force_n: np.ndarray
    force_location_mm: np.ndarray
    contact: np.ndarray
    sequence_id: np.ndarray
    time_index: np.ndarray
    actuators: np.ndarray
    commanded_force_n: np.ndarray
    commanded_arc_mm: np.ndarray
    temperature_c: np.ndarray
    node_arc_mm: np.ndarray
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        arcs = np.array(self.node_arc_mm, dtype=np.float64)
        if arcs.ndim != 1 or arcs.shape[0] < 1 or not np.all(np.isfinite(arcs)):
            raise ValueError(
                f"StrainDataset.node_arc_mm: expected a finite (M,) array, got shape {arcs.shape}"
            )
        object.__setattr__(self, "node_arc_mm", _readonly(arcs))
        m = arcs.shape[0]
        n = np.shape(self.strains_ue)[0] if np.ndim(self.strains_ue) else -1
        for name, (tail, dtype, finite) in _ROW_FIELDS.items():
            raw = np.asarray(getattr(self, name))
            expected = (n, *(m if t == "M" else t for t in tail))
            if raw.shape != expected:
                raise ValueError(
                    f"StrainDataset.{name}: expected shape {expected} (N={n}, M={m}), "
                    f"got {raw.shape}"
                )
            if dtype is np.bool_ and raw.dtype != np.bool_:
                raise ValueError(f"StrainDataset.{name}: expected bool, got {raw.dtype}")
            if dtype is np.int64 and not np.issubdtype(raw.dtype, np.integer):
                raise ValueError(f"StrainDataset.{name}: expected integers, got {raw.dtype}")
            array = np.array(raw, dtype=dtype)
            if finite and not np.all(np.isfinite(array)):
                bad = int(np.sum(~np.isfinite(array)))
                raise ValueError(f"StrainDataset.{name}: {bad} non-finite values in ground truth")
            object.__setattr__(self, name, _readonly(array))
        if np.any(np.isinf(self.strains_ue)):
            raise ValueError("StrainDataset.strains_ue: infinite strains (only NaN may mark dead)")
        if not isinstance(self.metadata, dict):
            raise ValueError(
                f"StrainDataset.metadata must be a dict, got {type(self.metadata).__name__}"
            )

    # ------------------------------------------------------------------ basics
    def __len__(self) -> int:
        return int(self.strains_ue.shape[0])

    @property
    def num_nodes(self) -> int:
        """Number of gratings / sensing nodes M."""
        return int(self.node_arc_mm.shape[0])

    @property
    def kind(self) -> str:
        return str(self.metadata.get("kind", "unknown"))

    @property
    def num_sequences(self) -> int:
        return int(np.unique(self.sequence_id).size)

    def _rows(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in _ROW_FIELDS}

    def subset(self, mask: np.ndarray | Sequence[int]) -> StrainDataset:
        """The rows selected by a boolean (N,) ``mask`` or by an index array (in that order)."""
        index = np.asarray(mask)
        if index.dtype == np.bool_:
            if index.shape != (len(self),):
                raise ValueError(f"subset: boolean mask must have shape ({len(self)},)")
        elif index.size and not np.issubdtype(index.dtype, np.integer):
            raise ValueError(
                f"subset: expected a boolean mask or integer indices, got {index.dtype}"
            )
        else:
            index = index.astype(np.int64).reshape(-1)
        rows = {name: value[index] for name, value in self._rows().items()}
        return StrainDataset(**rows, node_arc_mm=self.node_arc_mm, metadata=dict(self.metadata))

    def split(
        self, fraction: float, rng: np.random.Generator
    ) -> tuple[StrainDataset, StrainDataset]:
        """(train, test) with ``fraction`` of the *sequences* in train (the paper's 80/20).

        Whole sequences go to one side, so no dynamic trajectory leaks across the split. With at
        least two sequences both sides get one.
        """
        if not 0.0 < fraction < 1.0:
            raise ValueError(f"split: fraction must lie in (0, 1), got {fraction}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"split: rng must be a np.random.Generator, got {type(rng).__name__}")
        ids = np.unique(self.sequence_id)
        order = rng.permutation(ids)
        count = round(fraction * ids.size)
        if ids.size >= 2:
            count = min(max(count, 1), ids.size - 1)
        train_ids = order[:count]
        in_train = np.isin(self.sequence_id, train_ids)
        return self.subset(in_train), self.subset(~in_train)

    @classmethod
    def concatenate(cls, datasets: Sequence[StrainDataset]) -> StrainDataset:
        """One data set of all rows; sequence ids are renumbered so they stay unique.

        All parts must share the node arcs (the same fiber layout).
        """
        parts = list(datasets)
        if not parts:
            raise ValueError("concatenate: need at least one StrainDataset")
        arcs = parts[0].node_arc_mm
        for i, part in enumerate(parts):
            if not isinstance(part, StrainDataset):
                raise ValueError(f"concatenate: item {i} is a {type(part).__name__}")
            if part.node_arc_mm.shape != arcs.shape or not np.allclose(part.node_arc_mm, arcs):
                raise ValueError(f"concatenate: item {i} has different node arcs (fiber layout)")
        rows: dict[str, list[np.ndarray]] = {name: [] for name in _ROW_FIELDS}
        offset = 0
        for part in parts:
            values = part._rows()
            _, new_ids = np.unique(values["sequence_id"], return_inverse=True)
            values["sequence_id"] = new_ids.reshape(-1).astype(np.int64) + offset
            offset += part.num_sequences
            for name in rows:
                rows[name].append(values[name])
        kinds = {part.kind for part in parts}
        first = parts[0].metadata
        metadata = {
            "format_version": FORMAT_VERSION,
            "kind": kinds.pop() if len(kinds) == 1 else "mixed",
            "layout": first.get("layout"),
            "noise": first.get("noise")
            if all(p.metadata.get("noise") == first.get("noise") for p in parts)
            else None,
            "contact_threshold_n": first.get("contact_threshold_n"),
            "package_version": first.get("package_version"),
            "parts": [p.metadata for p in parts],
        }
        return cls(
            **{name: np.concatenate(v) for name, v in rows.items()},
            node_arc_mm=arcs,
            metadata=metadata,
        )

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write to ``path`` atomically (a temp file in the same folder, then ``os.replace``).

        The file is a compressed ``.npz``: one entry per array plus the metadata as a JSON string.
        Returns the path written.
        """
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            metadata_json = json.dumps(self.metadata, allow_nan=False)
        except (TypeError, ValueError) as error:
            raise ValueError(f"StrainDataset.save: metadata is not JSON-safe ({error})") from error
        return atomic_write(
            target,
            lambda stream: np.savez_compressed(
                stream,
                **self._rows(),
                **{_NODE_ARC_KEY: self.node_arc_mm, _METADATA_KEY: np.array(metadata_json)},
            ),
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> StrainDataset:
        """Read a file written by :meth:`save`.

        Raises FileNotFoundError for a missing file and ValueError, naming the problem, for a
        corrupt or truncated file, a missing entry, another format version, inconsistent shapes or
        non-finite ground truth.
        """
        source = Path(path)
        if not source.is_file():
            raise FileNotFoundError(f"StrainDataset.load: no such file {source}")
        where = f"StrainDataset.load({source})"
        try:
            with np.load(source, allow_pickle=False) as archive:
                present = set(archive.files)
                if _METADATA_KEY not in present:
                    raise ValueError(
                        f"{where}: missing entry '{_METADATA_KEY}' (not a StrainDataset file?)"
                    )
                metadata = json.loads(str(archive[_METADATA_KEY][()]))
                if not isinstance(metadata, dict):
                    raise ValueError(f"{where}: metadata is not a JSON object")
                version = metadata.get("format_version")
                if version != FORMAT_VERSION:
                    raise ValueError(
                        f"{where}: format_version {version!r}, this package reads "
                        f"{FORMAT_VERSION}; regenerate the data set"
                    )
                missing = sorted({*_ROW_FIELDS, _NODE_ARC_KEY} - present)
                if missing:
                    raise ValueError(f"{where}: missing entries {missing}")
                arrays = {name: archive[name] for name in (*_ROW_FIELDS, _NODE_ARC_KEY)}
        except ValueError as error:
            if str(error).startswith(where):
                raise
            raise ValueError(f"{where}: corrupt or unreadable file ({error})") from error
        except (OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as error:
            raise ValueError(
                f"{where}: corrupt or truncated file ({type(error).__name__}: {error})"
            ) from error
        try:
            dataset = cls(**arrays, metadata=metadata)
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from error
        layout = metadata.get("layout")
        if isinstance(layout, dict):
            from fbg_env.fiber_layout import FiberLayout

            try:
                expected = np.asarray(FiberLayout.from_dict(layout).axial_positions_mm)
            except ValueError as error:
                raise ValueError(f"{where}: invalid layout in metadata ({error})") from error
            if expected.shape != dataset.node_arc_mm.shape or not np.allclose(
                expected, dataset.node_arc_mm, atol=1e-6
            ):
                raise ValueError(f"{where}: node_arc_mm does not match the stored fiber layout")
        return dataset


def summarize(dataset: StrainDataset) -> dict[str, Any]:
    """Statistics of a data set (JSON-safe): contact fraction, force percentiles (N), how many
    commanded probe contacts were lost or moved by more than one node spacing."""
    force = dataset.force_n
    contact = dataset.contact
    commanded = dataset.commanded_force_n > 0
    spacing = float(np.mean(np.diff(dataset.node_arc_mm))) if dataset.num_nodes > 1 else 0.0
    moved = (
        commanded
        & contact
        & (np.abs(dataset.force_location_mm - dataset.commanded_arc_mm) > spacing)
    )
    in_contact = force[contact]
    percentiles = (0, 5, 25, 50, 75, 95, 100)
    return _json_safe(
        {
            "rows": len(dataset),
            "sequences": dataset.num_sequences,
            "contact_fraction": float(np.mean(contact)) if len(dataset) else 0.0,
            "force_percentiles_n": dict(
                zip(
                    [f"p{p}" for p in percentiles],
                    np.percentile(in_contact, percentiles).tolist() if in_contact.size else [],
                    strict=False,
                )
            ),
            "force_above_0p5n": int(np.sum(force > 0.5)),
            "commanded_contacts": int(np.sum(commanded)),
            "commanded_but_lost": int(np.sum(commanded & ~contact)),
            "commanded_but_moved": int(np.sum(moved)),
            "uncommanded_contacts": int(np.sum(~commanded & contact)),
            "dead_gratings": int(np.sum(np.isnan(dataset.strains_ue))),
        }
    )


# ---------------------------------------------------------------------- generation settings
@dataclass(frozen=True)
class _Settings:
    """Everything a worker needs to rebuild the generator (picklable, JSON-able via asdict)."""

    kind: str
    noise: dict
    contact_threshold_n: float
    max_force_n: float
    contact_span_mm: float
    settle_s: float
    max_settle_s: float
    settle_window_s: float
    settle_force_tol_n: float
    settle_tip_tol_mm: float
    control_period_s: float
    # static
    contact_probability: float = 0.0
    # dynamic
    initial_bends_deg: tuple[float, ...] = PAPER_INITIAL_BENDS_DEG
    bend_jitter_deg: float = 0.0
    min_force_n: float = 0.0
    # kidney
    anatomy_seeds: tuple[tuple[int, ...], ...] = ()
    voxel_mm: float = 0.75
    mesh_dir: str | None = None
    insertion_range_mm: tuple[float, float] = (20.0, 40.0)
    max_roll_rad: float = 0.0
    bend_speed_fraction: float = 1.0
    turn_back_force_n: float = 0.0
    # device calibration spread (per-grating transfer error, relative; angle error, rad)
    transfer_std_rel: float | None = None
    angle_std_rad: float | None = None


class _Generator:
    """One simulator and one sensor, producing rows for sample / trajectory seeds."""

    def __init__(self, settings: _Settings) -> None:
        from fbg_env.scenes import KidneyScene, ProbeScene
        from fbg_env.sensor import FBGSensor
        from fbg_env.sensor_noise import SensorNoiseConfig
        from fbg_env.simulator import ScopeSimulator

        self.settings = settings
        spread = {}
        if settings.transfer_std_rel is not None:
            spread["transfer_std_rel"] = settings.transfer_std_rel
        if settings.angle_std_rad is not None:
            spread["angle_std_rad"] = settings.angle_std_rad
        self.sensor = FBGSensor(
            noise=SensorNoiseConfig.from_dict(settings.noise), randomize_calibration=True, **spread
        )
        if settings.kind == "kidney":
            scene = KidneyScene(
                _anatomies(settings.anatomy_seeds),
                voxel_mm=settings.voxel_mm,
                mesh_dir=settings.mesh_dir,
            )
        else:
            scene = ProbeScene()
        self.sim = ScopeSimulator(
            scene=scene, node_arc_mm=np.asarray(self.sensor.layout.axial_positions_mm)
        )

    def close(self) -> None:
        self.sim.close()

    def run(self, index: int, seed: np.random.SeedSequence) -> tuple[list[dict], dict]:
        """Rows of sample / trajectory ``index`` and its diagnostics."""
        rng = np.random.default_rng(seed)
        kind = self.settings.kind
        if kind == "static":
            return self._static(index, rng)
        if kind == "dynamic":
            return self._dynamic(index, rng)
        return self._kidney(index, rng)

    # ------------------------------------------------------------------ helpers
    def _start(self, actuators: Any) -> None:
        """Reset the world to ``actuators`` (relaxed), the same however many runs came before.

        pybullet's restoreState keeps the contact points of the last step (the probe's force
        loop would read the previous sample's contact on its first substep), so one substep of
        the initial world, with the probe parked, refreshes them before the real reset.
        """
        self.sim.reset()
        self.sim.settle(self.sim.config.physics_timestep_s)
        self.sim.reset(actuators, relaxed=True)

    def _settle(self) -> float:
        """Hold the actuators until force and tip stop changing; returns the time used, s."""
        s = self.settings
        sim = self.sim
        sim.settle(s.settle_s)
        elapsed = s.settle_s
        previous = sim.ground_truth()
        while elapsed < s.max_settle_s - 1e-9 and not sim.physics_fault:
            sim.settle(s.settle_window_s)
            elapsed += s.settle_window_s
            current = sim.ground_truth()
            force_change = abs(current.max_contact_force_n - previous.max_contact_force_n)
            tip_change = np.linalg.norm(
                current.tip_position_base_mm - previous.tip_position_base_mm
            )
            if force_change < s.settle_force_tol_n and tip_change < s.settle_tip_tol_mm:
                break
            previous = current
        return elapsed

    def _record(
        self,
        rng: np.random.Generator,
        dt_s: float,
        sequence: int,
        step: int,
        commanded_force_n: float,
        commanded_arc_mm: float,
    ) -> dict | None:
        """The ground truth now and one measurement; None after a physics fault."""
        truth = self.sim.ground_truth()
        if self.sim.physics_fault or not truth.is_finite():
            return None
        strains = self.sensor.measure(truth.profile, dt_s, rng)
        force = truth.max_contact_force_n
        contact = force > self.settings.contact_threshold_n
        return {
            "strains_ue": strains.astype(np.float32),
            "curvature_per_m": truth.curvature_per_m,
            "bend_direction_rad": truth.bend_direction_rad,
            "twist_rate_rad_per_m": truth.twist_rate_rad_per_m,
            "curvature_vector_per_m": truth.curvature_vector_per_m,
            "node_positions_mm": truth.node_positions_base_mm,
            "tip_mm": truth.tip_position_base_mm,
            "force_n": force,
            "force_location_mm": truth.dominant_contact.arc_mm if contact else 0.0,
            "contact": bool(contact),
            "sequence_id": sequence,
            "time_index": step,
            "actuators": self.sim.actuators.as_array(),
            "commanded_force_n": commanded_force_n,
            "commanded_arc_mm": commanded_arc_mm,
            "temperature_c": self.sensor.temperature_c,
        }

    def _probe_draw(
        self, rng: np.random.Generator, min_force_n: float
    ) -> tuple[float, float, float]:
        """Arc (mm) within the distal span, force (N) in (min, max], azimuth 0 or pi (rad)."""
        s = self.settings
        length = self.sim.config.tube_length_mm
        arc = float(rng.uniform(length - s.contact_span_mm, length))
        force = float(min_force_n + (s.max_force_n - min_force_n) * (1.0 - rng.random()))
        azimuth = math.pi * int(rng.integers(2))
        return arc, force, azimuth

    # ------------------------------------------------------------------ kinds
    def _static(self, index: int, rng: np.random.Generator) -> tuple[list[dict], dict]:
        from fbg_env.simulator import ActuatorState

        s = self.settings
        max_bend = self.sim.config.max_bend_rad
        for attempt in range(4):
            bend = float(rng.uniform(-max_bend, max_bend))
            with_contact = bool(rng.random() < s.contact_probability)
            arc, force, azimuth = self._probe_draw(rng, 0.0)
            self._start(ActuatorState(bend_rad=bend))
            self.sensor.reset(rng)
            if with_contact:
                self.sim.engage_probe(arc, force, azimuth)
            settle = self._settle()
            row = self._record(
                rng, 0.0, index, 0, force if with_contact else 0.0, arc if with_contact else 0.0
            )
            if row is not None:
                return [row], {"settle_s": settle, "retries": attempt, "dropped_steps": 0}
        raise RuntimeError(f"static sample {index}: physics fault in 4 attempts")

    def _dynamic(self, index: int, rng: np.random.Generator) -> tuple[list[dict], dict]:
        from fbg_env.simulator import ActuatorState

        s = self.settings
        base = s.initial_bends_deg[index % len(s.initial_bends_deg)]
        jitter = float(rng.uniform(-s.bend_jitter_deg, s.bend_jitter_deg))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        max_bend = self.sim.config.max_bend_rad
        initial = sign * min(math.radians(base + jitter), max_bend)
        arc, force, azimuth = self._probe_draw(rng, s.min_force_n)
        self._start(ActuatorState(bend_rad=initial))
        self.sensor.reset(rng)
        self.sim.engage_probe(arc, force, azimuth)
        settle = self._settle()
        self.sim.scene.hold()
        rows: list[dict] = []
        row = self._record(rng, 0.0, index, 0, force, arc)
        dropped = 0
        if row is not None:
            rows.append(row)
            for goal in (sign * max_bend, initial):
                while row is not None and abs(self.sim.actuators.bend_rad - goal) > 1e-9:
                    self.sim.step(ActuatorState(bend_rad=goal), s.control_period_s)
                    row = self._record(rng, s.control_period_s, index, len(rows), force, arc)
                    if row is not None:
                        rows.append(row)
        if row is None:
            dropped = 1
        return rows, {"settle_s": settle, "retries": 0, "dropped_steps": dropped}

    def _kidney(self, index: int, rng: np.random.Generator) -> tuple[list[dict], dict]:
        from fbg_env.simulator import ActuatorState

        s = self.settings
        scene = self.sim.scene
        scene.select(index % len(scene.anatomies), 0)
        insertion = float(rng.uniform(*s.insertion_range_mm))
        roll = float(rng.uniform(-s.max_roll_rad, s.max_roll_rad))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        config = self.sim.config
        self._start(ActuatorState(insertion_mm=config.insertion_range_mm[0]))
        self.sensor.reset(rng)
        rows: list[dict] = []
        row = self._record(rng, 0.0, index, 0, 0.0, 0.0)
        if row is None:
            return rows, {"settle_s": 0.0, "retries": 0, "dropped_steps": 1}
        rows.append(row)
        dt = s.control_period_s
        slow = np.array(
            [
                config.max_insertion_speed_mm_s,
                config.max_roll_rate_rad_s * s.bend_speed_fraction,
                config.max_bend_rate_rad_s * s.bend_speed_fraction,
            ]
        )
        # Insert (backing off 5 mm if the tip meets a wall), bend out (turning back at a
        # contact above turn_back_force_n), bend back to straight.
        phases = [
            ("insert", np.array([insertion, 0.0, 0.0])),
            ("bend", np.array([insertion, roll, sign * config.max_bend_rad])),
            ("return", np.array([insertion, roll, 0.0])),
        ]
        while phases and row is not None:
            name, goal = phases.pop(0)
            while True:
                current = self.sim.actuators.as_array()
                if np.max(np.abs(current - goal)) <= 1e-9:
                    break
                target = current + np.clip(goal - current, -slow * dt, slow * dt)
                self.sim.step(ActuatorState.from_array(target), dt)
                row = self._record(rng, dt, index, len(rows), 0.0, 0.0)
                if row is None:
                    break
                rows.append(row)
                if row["force_n"] > s.turn_back_force_n and name in ("insert", "bend"):
                    if name == "insert":
                        depth = max(config.insertion_range_mm[0], row["actuators"][0] - 5.0)
                        phases = [
                            ("retract", np.array([depth, 0.0, 0.0])),
                            *((n, np.array([depth, *g[1:]])) for n, g in phases),
                        ]
                    break
        return rows, {"settle_s": 0.0, "retries": 0, "dropped_steps": int(row is None)}


def _anatomies(seeds: Sequence[Sequence[int]]) -> list:
    from fbg_env.clinical_kidney import sample_kidney

    return [sample_kidney(np.random.default_rng(list(seed))) for seed in seeds]


# ---------------------------------------------------------------------- workers
_WORKER: dict[str, _Generator] = {}


def _init_worker(settings: _Settings) -> None:
    _WORKER["generator"] = _Generator(settings)


def _run_tasks(
    tasks: list[tuple[int, np.random.SeedSequence]],
) -> list[tuple[int, list[dict], dict]]:
    generator = _WORKER["generator"]
    return [(index, *generator.run(index, seed)) for index, seed in tasks]


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _generate(
    settings: _Settings,
    count: int,
    seed: int,
    workers: int | None,
    progress: bool,
    chunk_size: int,
    mp_context: str,
    unit: str,
) -> tuple[list[dict], list[dict], dict]:
    """Run ``count`` tasks (seeded from ``seed``) on ``workers`` processes, in task order."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"the number of {unit}s must be an int >= 1, got {count!r}")
    workers = _default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1 (or None for all cores), got {workers}")
    workers = min(workers, count)
    seeds = np.random.SeedSequence(seed).spawn(count)
    tasks = list(enumerate(seeds))
    chunks = [tasks[i : i + chunk_size] for i in range(0, count, chunk_size)]
    results: dict[int, tuple[list[dict], dict]] = {}
    from tqdm.auto import tqdm

    start = time.perf_counter()
    with tqdm(total=count, unit=unit, disable=not progress, desc=f"{settings.kind} data") as bar:
        if workers == 1:
            generator = _Generator(settings)
            try:
                for index, child in tasks:
                    results[index] = generator.run(index, child)
                    bar.update(1)
            finally:
                generator.close()
        else:
            with ProcessPoolExecutor(
                max_workers=workers,
                mp_context=mp.get_context(mp_context),
                initializer=_init_worker,
                initargs=(settings,),
            ) as pool:
                futures = [pool.submit(_run_tasks, chunk) for chunk in chunks]
                for future in as_completed(futures):
                    for index, rows, info in future.result():
                        results[index] = (rows, info)
                    bar.update(len(future.result()))
    wall = time.perf_counter() - start
    rows = [row for index in range(count) for row in results[index][0]]
    infos = [results[index][1] for index in range(count)]
    timing = {
        "wall_s": wall,
        "workers": workers,
        {"sample": "samples", "trajectory": "trajectories"}.get(unit, unit) + "_per_s": (
            count / wall if wall > 0 else float("inf")
        ),
        "rows_per_s": len(rows) / wall if wall > 0 else float("inf"),
    }
    return rows, infos, timing


def _assemble(
    rows: list[dict], infos: list[dict], timing: dict, settings: _Settings, seed: int, extra: dict
) -> StrainDataset:
    from fbg_env import __version__
    from fbg_env.fiber_layout import FiberLayout
    from fbg_env.scope_config import ScopeConfig

    if not rows:
        raise RuntimeError("no rows were generated (every sequence faulted at its start)")
    layout = FiberLayout()
    settle = np.array([info["settle_s"] for info in infos])
    generator = {k: v for k, v in asdict(settings).items() if k not in ("noise", "kind")}
    metadata = {
        "format_version": FORMAT_VERSION,
        "kind": settings.kind,
        "seed": seed,
        "layout": layout.to_dict(),
        "noise": settings.noise,
        "scope": asdict(ScopeConfig()),
        "contact_threshold_n": settings.contact_threshold_n,
        "generator": {**generator, **extra},
        "package_version": __version__,
        "diagnostics": {
            "settle_s_mean": float(settle.mean()),
            "settle_s_p95": float(np.percentile(settle, 95)),
            "settle_s_max": float(settle.max()),
            "settle_hit_max": int(np.sum(settle >= settings.max_settle_s - 1e-9)),
            "fault_retries": int(sum(info["retries"] for info in infos)),
            "sequences_cut_by_fault": int(sum(info["dropped_steps"] for info in infos)),
        },
        "timing": timing,
    }
    arrays = {name: np.stack([row[name] for row in rows]) for name in _ROW_FIELDS}
    dataset = StrainDataset(
        **arrays, node_arc_mm=np.asarray(layout.axial_positions_mm), metadata={}
    )
    metadata["stats"] = summarize(dataset)
    return StrainDataset(
        **dataset._rows(), node_arc_mm=dataset.node_arc_mm, metadata=_json_safe(metadata)
    )


def _noise_dict(noise: Any) -> dict:
    from fbg_env.sensor_noise import SensorNoiseConfig

    config = SensorNoiseConfig() if noise is None else noise
    if not isinstance(config, SensorNoiseConfig):
        raise ValueError(f"noise must be a SensorNoiseConfig or None, got {noise!r}")
    return config.to_dict()


def _check_common(
    max_force_n: float, contact_span_mm: float, settle_s: float, max_settle_s: float
) -> None:
    if not 0.0 < max_force_n <= 5.0:
        raise ValueError(f"max_force_n must lie in (0, 5] N, got {max_force_n}")
    if not 0.0 < contact_span_mm <= 120.0:
        raise ValueError(f"contact_span_mm must lie in (0, 120] mm, got {contact_span_mm}")
    if not 0.0 < settle_s <= max_settle_s:
        raise ValueError(
            f"need 0 < settle_s <= max_settle_s, got settle_s={settle_s}, "
            f"max_settle_s={max_settle_s}"
        )


# ---------------------------------------------------------------------- public generators
def generate_static(
    num_samples: int = 6224,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = True,
    noise: Any = None,
    contact_probability: float = 0.85,
    max_force_n: float = 0.5,
    contact_span_mm: float = 90.0,
    settle_s: float = 0.5,
    max_settle_s: float = 2.5,
    settle_window_s: float = 0.1,
    settle_force_tol_n: float = 1e-3,
    settle_tip_tol_mm: float = 0.02,
    contact_threshold_n: float = DEFAULT_CONTACT_THRESHOLD_N,
    chunk_size: int = 16,
    mp_context: str = "spawn",
    transfer_std_rel: float | None = None,
    angle_std_rad: float | None = None,
) -> StrainDataset:
    """The paper's static set (Sec. IV-B): one settled, noisy measurement per random setup.

    Per sample: a new device calibration and temperature offset; an in-plane bend uniform in
    [-270, 270] deg (roll 0); with ``contact_probability`` a probe at an arc uniform in the distal
    ``contact_span_mm`` (mm) pressing with a force uniform in (0, ``max_force_n``] N from the inside
    or the outside of the bend (azimuth 0 or pi). The chain settles at least ``settle_s`` (s), then
    in windows of ``settle_window_s`` until the largest contact force changes by less than
    ``settle_force_tol_n`` (N) and the tip by less than ``settle_tip_tol_mm`` (mm) per window, at
    most ``max_settle_s``. Contacts that slip off are recorded as they are (no contact).

    Args:
        num_samples: number of samples (the paper: 6224).
        seed: seed of the ``np.random.SeedSequence`` spawning one child per sample.
        workers: worker processes (None: all cores); the result is the same for any count.
        progress: show a tqdm bar.
        noise: a :class:`~fbg_env.sensor_noise.SensorNoiseConfig` (default: its defaults).
        contact_threshold_n: label ``contact`` is ``force_n`` above this, N.
        chunk_size: samples per worker task.
        mp_context: multiprocessing start method of the pool ("spawn", "fork", "forkserver").
        transfer_std_rel: per-device strain-transfer error spread (relative; None: the sensor's
            default 8 %), for robustness sets outside the training range.
        angle_std_rad: per-device grating angle error spread, rad (None: the default 3 deg).
            With "spawn" (the default: safe with torch and a connected pybullet in the parent)
            a calling script needs the ``if __name__ == "__main__":`` guard.

    Returns:
        A :class:`StrainDataset` of kind "static" with ``num_samples`` rows.
    """
    if not 0.0 <= contact_probability <= 1.0:
        raise ValueError(f"contact_probability must lie in [0, 1], got {contact_probability}")
    _check_common(max_force_n, contact_span_mm, settle_s, max_settle_s)
    settings = _Settings(
        kind="static",
        noise=_noise_dict(noise),
        contact_threshold_n=float(contact_threshold_n),
        max_force_n=float(max_force_n),
        contact_span_mm=float(contact_span_mm),
        settle_s=float(settle_s),
        max_settle_s=float(max_settle_s),
        settle_window_s=float(settle_window_s),
        settle_force_tol_n=float(settle_force_tol_n),
        settle_tip_tol_mm=float(settle_tip_tol_mm),
        control_period_s=0.0,
        contact_probability=float(contact_probability),
        transfer_std_rel=transfer_std_rel,
        angle_std_rad=angle_std_rad,
    )
    rows, infos, timing = _generate(
        settings, num_samples, seed, workers, progress, chunk_size, mp_context, "sample"
    )
    return _assemble(rows, infos, timing, settings, seed, {"num_samples": num_samples})


def generate_dynamic(
    num_trajectories: int = 20,
    seed: int = 1,
    workers: int | None = None,
    progress: bool = True,
    noise: Any = None,
    initial_bends_deg: Sequence[float] = PAPER_INITIAL_BENDS_DEG,
    bend_jitter_deg: float = 5.0,
    min_force_n: float = 0.05,
    max_force_n: float = 0.5,
    contact_span_mm: float = 90.0,
    control_period_s: float = 0.05,
    settle_s: float = 0.5,
    max_settle_s: float = 2.5,
    contact_threshold_n: float = DEFAULT_CONTACT_THRESHOLD_N,
    mp_context: str = "spawn",
) -> StrainDataset:
    """The paper's dynamic tests (Sec. IV-C): bend sweeps against a fixture that holds still.

    Trajectory k starts at ``initial_bends_deg[k % len]`` (deg) plus a jitter uniform in
    +/-``bend_jitter_deg``, with a random sign; one device per trajectory. The probe engages at an
    arc uniform in the distal ``contact_span_mm`` with a force uniform in (``min_force_n``,
    ``max_force_n``] N from a random side, the chain settles, then the probe holds its position
    (:meth:`~fbg_env.scenes.ProbeScene.hold`) while the bend sweeps at the rate limit to 270 deg
    and back, one row per ``control_period_s`` (s) step (the temperature drifts between rows).
    Forces beyond ``max_force_n`` or lost contacts are what the held fixture gives.

    Returns:
        A :class:`StrainDataset` of kind "dynamic"; ``sequence_id`` is the trajectory.
    """
    bends = tuple(float(b) for b in initial_bends_deg)
    if not bends or not all(0.0 <= b <= 270.0 for b in bends):
        raise ValueError(f"initial_bends_deg must be non-empty, within [0, 270] deg, got {bends}")
    if not 0.0 <= min_force_n < max_force_n:
        raise ValueError(f"need 0 <= min_force_n < max_force_n, got {min_force_n}, {max_force_n}")
    if not control_period_s > 0:
        raise ValueError(f"control_period_s must be > 0, got {control_period_s}")
    _check_common(max_force_n, contact_span_mm, settle_s, max_settle_s)
    settings = _Settings(
        kind="dynamic",
        noise=_noise_dict(noise),
        contact_threshold_n=float(contact_threshold_n),
        max_force_n=float(max_force_n),
        contact_span_mm=float(contact_span_mm),
        settle_s=float(settle_s),
        max_settle_s=float(max_settle_s),
        settle_window_s=0.1,
        settle_force_tol_n=1e-3,
        settle_tip_tol_mm=0.02,
        control_period_s=float(control_period_s),
        initial_bends_deg=bends,
        bend_jitter_deg=float(bend_jitter_deg),
        min_force_n=float(min_force_n),
    )
    rows, infos, timing = _generate(
        settings, num_trajectories, seed, workers, progress, 1, mp_context, "trajectory"
    )
    return _assemble(rows, infos, timing, settings, seed, {"num_trajectories": num_trajectories})


def generate_kidney(
    num_trajectories: int = 8,
    seed: int = 2,
    workers: int | None = None,
    progress: bool = True,
    noise: Any = None,
    num_anatomies: int = 4,
    insertion_range_mm: tuple[float, float] = (20.0, 40.0),
    max_roll_deg: float = 60.0,
    bend_speed_fraction: float = 0.5,
    turn_back_force_n: float = 0.5,
    control_period_s: float = 0.05,
    voxel_mm: float = 0.75,
    mesh_dir: str | os.PathLike[str] | None = None,
    contact_threshold_n: float = DEFAULT_CONTACT_THRESHOLD_N,
    mp_context: str = "spawn",
) -> StrainDataset:
    """Trajectories in procedural kidneys: insert, sweep the bend out and back with some roll.

    ``num_anatomies`` kidneys are drawn from ``seed`` (anatomy i from ``default_rng([seed, 1,
    i])``); trajectory k runs in anatomy ``k % num_anatomies``. From the ureter it inserts to a
    depth uniform in ``insertion_range_mm`` (mm) at the rate limit, then bends toward +/-270 deg at
    ``bend_speed_fraction`` of the bend rate while rolling to a roll uniform in
    +/-``max_roll_deg`` (deg), turning back early once a wall contact exceeds
    ``turn_back_force_n`` (N, as a careful operator would), and bends back to straight. One row per
    ``control_period_s`` (s) step; a physics fault ends the trajectory (the faulted step is
    dropped).
    """
    if not 1 <= num_anatomies:
        raise ValueError(f"num_anatomies must be >= 1, got {num_anatomies}")
    low, high = (float(v) for v in insertion_range_mm)
    if not 0.0 <= low <= high <= 60.0:
        raise ValueError(
            f"insertion_range_mm must satisfy 0 <= min <= max <= 60, got {(low, high)}"
        )
    if not 0.0 < bend_speed_fraction <= 1.0:
        raise ValueError(f"bend_speed_fraction must lie in (0, 1], got {bend_speed_fraction}")
    if not control_period_s > 0 or not turn_back_force_n > 0:
        raise ValueError("control_period_s and turn_back_force_n must be > 0")
    anatomy_seeds = tuple((int(seed), 1, i) for i in range(num_anatomies))
    settings = _Settings(
        kind="kidney",
        noise=_noise_dict(noise),
        contact_threshold_n=float(contact_threshold_n),
        max_force_n=float(turn_back_force_n),
        contact_span_mm=90.0,
        settle_s=0.1,
        max_settle_s=0.1,
        settle_window_s=0.1,
        settle_force_tol_n=1e-3,
        settle_tip_tol_mm=0.02,
        control_period_s=float(control_period_s),
        anatomy_seeds=anatomy_seeds,
        voxel_mm=float(voxel_mm),
        mesh_dir=None if mesh_dir is None else str(mesh_dir),
        insertion_range_mm=(low, high),
        max_roll_rad=math.radians(max_roll_deg),
        bend_speed_fraction=float(bend_speed_fraction),
        turn_back_force_n=float(turn_back_force_n),
    )
    # Mesh the walls once here, so parallel workers only read the cache (no racing writers).
    from fbg_env.scenes import KidneyScene

    scene = KidneyScene(_anatomies(anatomy_seeds), voxel_mm=voxel_mm, mesh_dir=settings.mesh_dir)
    for anatomy in scene.anatomies:
        scene.mesh_paths(anatomy)
    rows, infos, timing = _generate(
        settings, num_trajectories, seed, workers, progress, 1, mp_context, "trajectory"
    )
    return _assemble(rows, infos, timing, settings, seed, {"num_trajectories": num_trajectories})


# ---------------------------------------------------------------------- CLI
_DEFAULT_COUNTS = {"static": 6224, "dynamic": 20, "kidney": 8}
_DEFAULT_SEEDS = {"static": 0, "dynamic": 1, "kidney": 2}


def build_parser() -> argparse.ArgumentParser:
    """The ``fbg dataset`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="fbg dataset",
        description="Generate a simulated strain data set (static / dynamic / kidney) to a .npz.",
    )
    parser.add_argument("kind", choices=KINDS, help="which data set to generate")
    parser.add_argument("--out", required=True, type=Path, help="output file (.npz)")
    parser.add_argument(
        "--samples",
        type=positive_int,
        default=None,
        help="samples (static) or trajectories (dynamic, kidney); default "
        + ", ".join(f"{k} {v}" for k, v in _DEFAULT_COUNTS.items()),
    )
    parser.add_argument(
        "--seed",
        type=non_negative_int,
        default=None,
        help="root seed; default " + ", ".join(f"{k} {v}" for k, v in _DEFAULT_SEEDS.items()),
    )
    parser.add_argument(
        "--workers", type=positive_int, default=None, help="worker processes (default: all cores)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


_GENERATORS: dict[str, Callable[..., StrainDataset]] = {
    "static": generate_static,
    "dynamic": generate_dynamic,
    "kidney": generate_kidney,
}


def main_dataset(argv: Sequence[str] | None = None) -> int:
    """``fbg dataset static|dynamic|kidney --out PATH [--samples N] [--seed S] [--workers W]``.

    Generates, saves atomically, prints timing and statistics as JSON; returns 0.
    """
    args = build_parser().parse_args(None if argv is None else list(argv))
    count = args.samples if args.samples is not None else _DEFAULT_COUNTS[args.kind]
    seed = args.seed if args.seed is not None else _DEFAULT_SEEDS[args.kind]
    dataset = _GENERATORS[args.kind](
        count, seed=seed, workers=args.workers, progress=not args.no_progress
    )
    path = dataset.save(args.out)
    report = {
        "out": str(path),
        "timing": dataset.metadata["timing"],
        "diagnostics": dataset.metadata["diagnostics"],
        "stats": dataset.metadata["stats"],
    }
    print(json.dumps(report, indent=2))
    return 0


__all__ = [
    "DEFAULT_CONTACT_THRESHOLD_N",
    "FORMAT_VERSION",
    "KINDS",
    "PAPER_INITIAL_BENDS_DEG",
    "StrainDataset",
    "build_parser",
    "generate_dynamic",
    "generate_kidney",
    "generate_static",
    "main_dataset",
    "summarize",
]
