"""The strain data set: :class:`StrainDataset` (one row per strain measurement with its ground
truth), its ``.npz`` format (:data:`FORMAT_VERSION`) and :func:`summarize`.

Units: mm, N, rad, 1/m, rad/m, microstrain (µε), s.
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fbg_env.envs.task import TaskConfig
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.utils.atomic_files import atomic_write

#: Version of the on-disk format; :meth:`StrainDataset.load` refuses any other.
FORMAT_VERSION = 1

#: The kinds of data set the generators produce ("mixed" for concatenations of several kinds).
KINDS = ("static", "dynamic", "kidney")

#: Default contact threshold of the labels, N: a smaller force counts as no contact.
DEFAULT_CONTACT_THRESHOLD_N = 1e-3

#: The paper's dynamic tests: initial bends (deg) in contact with the fixture.
PAPER_INITIAL_BENDS_DEG = (30.0, 85.0, 120.0, 185.0)

#: Contacts a row records (``contact_forces_n``, ``contact_arcs_mm``): the largest first. In
#: the kidney data sets 2 % of the rows have more than three contacts above 1 mN, none more than
#: five, and the fourth carries at most a few per cent of the force.
CONTACTS_PER_ROW = 4


def contact_columns(contacts: Sequence[Any], threshold_n: float) -> tuple[np.ndarray, np.ndarray]:
    """A row's ``contact_forces_n`` and ``contact_arcs_mm``, each (K,): the largest
    K = :data:`CONTACTS_PER_ROW` of ``contacts`` (objects with ``force_n`` in N and ``arc_mm``
    in mm, largest first, as ``GroundTruth.contacts``) above ``threshold_n`` (N), zero-padded."""
    forces = np.zeros(CONTACTS_PER_ROW)
    arcs = np.zeros(CONTACTS_PER_ROW)
    kept = [c for c in contacts if c.force_n > threshold_n][:CONTACTS_PER_ROW]
    for k, c in enumerate(kept):
        forces[k], arcs[k] = c.force_n, c.arc_mm
    return forces, arcs


# name -> (shape after N, with "M" for the node count, "K" for CONTACTS_PER_ROW; dtype; finite)
ROW_FIELDS: dict[str, tuple[tuple[Any, ...], Any, bool]] = {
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
    "contact_forces_n": (("K",), np.float64, True),
    "contact_arcs_mm": (("K",), np.float64, True),
    "actuator_change": ((3,), np.float64, True),
}
#: Row fields a file written before they existed may lack: rebuilt from the dominant contact.
_OPTIONAL_FIELDS = ("contact_forces_n", "contact_arcs_mm")
#: A row field a file written before it existed may lack: rebuilt from the rows before each
#: row where the sequences are whole, unknown (None) where rows were dropped.
DERIVED_FIELDS = ("actuator_change",)
_METADATA_KEY = "metadata_json"
_NODE_ARC_KEY = "node_arc_mm"


def readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def json_safe(value: Any) -> Any:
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
        contact_forces_n: (N, K) the row's K = :data:`CONTACTS_PER_ROW` largest contact forces
            above the contact threshold, largest first, 0 where there are fewer, N (column 0 is
            ``force_n`` on a row with contact). None: the dominant contact only (files and
            callers from before the field).
        contact_arcs_mm: (N, K) their arc positions, mm from the proximal end (0 where none).
        actuator_change: (N, 3) the change of ``actuators`` over the control step that reached
            the row (mm, rad, rad): the row's state minus the state of the row before it in its
            sequence (``time_index`` one less), zero on a sequence's first row. None (given or
            left out): derived so where every row's predecessor is present, else unknown (a
            subset of every fourth row of a file from before the field); a subset of a data set
            that knows it keeps it.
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
    contact_forces_n: np.ndarray | None = None
    contact_arcs_mm: np.ndarray | None = None
    actuator_change: np.ndarray | None = None

    def __post_init__(self) -> None:
        arcs = np.array(self.node_arc_mm, dtype=np.float64)
        if arcs.ndim != 1 or arcs.shape[0] < 1 or not np.all(np.isfinite(arcs)):
            raise ValueError(
                f"StrainDataset.node_arc_mm: expected a finite (M,) array, got shape {arcs.shape}"
            )
        object.__setattr__(self, "node_arc_mm", readonly(arcs))
        m = arcs.shape[0]
        n = np.shape(self.strains_ue)[0] if np.ndim(self.strains_ue) else -1
        for name, (tail, dtype, finite) in ROW_FIELDS.items():
            if name in (*_OPTIONAL_FIELDS, *DERIVED_FIELDS) and getattr(self, name) is None:
                continue  # rebuilt below
            raw = np.asarray(getattr(self, name))
            sizes = {"M": m, "K": CONTACTS_PER_ROW}
            expected = (n, *(sizes.get(t, t) for t in tail))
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
            object.__setattr__(self, name, readonly(array))
        self._check_contacts()
        if self.actuator_change is None:
            object.__setattr__(
                self,
                "actuator_change",
                actuator_changes(self.sequence_id, self.time_index, self.actuators),
            )
        if np.any(np.isinf(self.strains_ue)):
            raise ValueError("StrainDataset.strains_ue: infinite strains (only NaN may mark dead)")
        if not isinstance(self.metadata, dict):
            raise ValueError(
                f"StrainDataset.metadata must be a dict, got {type(self.metadata).__name__}"
            )

    def _check_contacts(self) -> None:
        """Fill the contact columns from the dominant contact if absent; check them otherwise:
        forces >= 0 and largest first, column 0 the dominant contact on rows with contact."""
        if (self.contact_forces_n is None) != (self.contact_arcs_mm is None):
            raise ValueError(
                "StrainDataset: give both contact_forces_n and contact_arcs_mm, or neither"
            )
        if self.contact_forces_n is None:
            forces = np.zeros((len(self), CONTACTS_PER_ROW))
            arcs = np.zeros((len(self), CONTACTS_PER_ROW))
            forces[:, 0] = np.where(self.contact, self.force_n, 0.0)
            arcs[:, 0] = np.where(self.contact, self.force_location_mm, 0.0)
            object.__setattr__(self, "contact_forces_n", readonly(forces))
            object.__setattr__(self, "contact_arcs_mm", readonly(arcs))
            object.__setattr__(self, "_contacts_recorded", False)
            return
        object.__setattr__(self, "_contacts_recorded", True)
        forces = self.contact_forces_n
        if np.any(forces < 0.0) or np.any(np.diff(forces, axis=1) > 0.0):
            raise ValueError(
                "StrainDataset.contact_forces_n: expected forces >= 0, largest first in each row"
            )
        rows = self.contact
        if not (
            np.allclose(forces[rows, 0], self.force_n[rows], rtol=1e-9, atol=0.0)
            and np.allclose(
                self.contact_arcs_mm[rows, 0], self.force_location_mm[rows], rtol=0.0, atol=1e-9
            )
        ):
            raise ValueError(
                "StrainDataset: column 0 of contact_forces_n / contact_arcs_mm must be the "
                "dominant contact (force_n, force_location_mm) on every row with contact"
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

    @property
    def in_situ_strains(self) -> bool:
        """Whether the strains were corrected by the in-situ calibration routine (the
        generator's ``in_situ_calibration``; for a concatenation, all its parts' setting).
        ValueError if the parts disagree: a network cannot train on both."""
        parts = self.metadata.get("parts")
        if isinstance(parts, list) and parts:
            flags = {bool(dict(part.get("generator", {})).get("in_situ", False)) for part in parts}
            if len(flags) > 1:
                raise ValueError(
                    "this data set concatenates strains with and without the in-situ "
                    "calibration routine; use one kind"
                )
            return flags.pop()
        return bool(dict(self.metadata.get("generator", {})).get("in_situ", False))

    @property
    def contacts_recorded(self) -> bool:
        """Whether ``contact_forces_n`` holds every contact the generator saw (False: only the
        dominant one, rebuilt for a file or caller from before the field)."""
        return bool(self._contacts_recorded)

    def actuator_rows(self, rows: slice | np.ndarray | None = None) -> np.ndarray:
        """The actuator state of rows ``rows`` (an index or slice; None: all) as an estimator
        reads it: (R, 6), the state and its change over the last control step (``actuators``,
        ``actuator_change``), or (R, 3), the state alone, where the change is unknown. Only
        the rows asked for are copied."""
        index = slice(None) if rows is None else rows
        if self.actuator_change is None:
            return self.actuators[index]
        return np.concatenate([self.actuators[index], self.actuator_change[index]], axis=1)

    def _rows(self) -> dict[str, np.ndarray]:
        """The row arrays; the contact columns only where they were recorded (so a file from
        before them, saved again, does not claim to know every contact), the actuators' change
        where it is known."""
        skip = () if self._contacts_recorded else _OPTIONAL_FIELDS
        if self.actuator_change is None:
            skip = (*skip, *DERIVED_FIELDS)
        return {name: getattr(self, name) for name in ROW_FIELDS if name not in skip}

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
        recorded = all(part.contacts_recorded for part in parts)
        changes = all(part.actuator_change is not None for part in parts)
        rows: dict[str, list[np.ndarray]] = {
            name: []
            for name in ROW_FIELDS
            if (recorded or name not in _OPTIONAL_FIELDS)
            and (changes or name not in DERIVED_FIELDS)
        }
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
                missing = sorted(
                    {*ROW_FIELDS, _NODE_ARC_KEY} - present - {*_OPTIONAL_FIELDS, *DERIVED_FIELDS}
                )
                if missing:
                    raise ValueError(f"{where}: missing entries {missing}")
                names = [name for name in (*ROW_FIELDS, _NODE_ARC_KEY) if name in present]
                arrays = {name: archive[name] for name in names}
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
            try:
                expected = np.asarray(FiberLayout.from_dict(layout).axial_positions_mm)
            except ValueError as error:
                raise ValueError(f"{where}: invalid layout in metadata ({error})") from error
            if expected.shape != dataset.node_arc_mm.shape or not np.allclose(
                expected, dataset.node_arc_mm, atol=1e-6
            ):
                raise ValueError(f"{where}: node_arc_mm does not match the stored fiber layout")
        return dataset


def actuator_changes(
    sequence_id: np.ndarray, time_index: np.ndarray, actuators: np.ndarray
) -> np.ndarray | None:
    """Each row's change of ``actuators`` (N, 3) over the control step that reached it: its
    state minus that of the row of its sequence with ``time_index`` one less (zero where
    ``time_index`` is 0), as a new (N, 3) array; None when a row with ``time_index`` > 0 has
    no such row (rows were dropped) or a (sequence, time) pair repeats."""
    ids = np.asarray(sequence_id, dtype=np.int64)
    times = np.asarray(time_index, dtype=np.int64)
    state = np.asarray(actuators, dtype=np.float64)
    change = np.zeros_like(state)
    if ids.size == 0:
        return change
    order = np.lexsort((times, ids))
    sorted_ids, sorted_times = ids[order], times[order]
    follows = (sorted_ids[1:] == sorted_ids[:-1]) & (sorted_times[1:] == sorted_times[:-1] + 1)
    starts = np.concatenate([[True], sorted_ids[1:] != sorted_ids[:-1]])
    if np.any(sorted_times[starts] != 0) or not np.all(follows | starts[1:]):
        return None
    later = order[1:][follows]
    change[later] = state[later] - state[order[:-1][follows]]
    return change


def load_datasets(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
) -> StrainDataset:
    """One data set from one file, or several files concatenated in the given order
    (:meth:`StrainDataset.concatenate`: the same rows, hence the same split, every time)."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = list(paths)
    if not paths:
        raise ValueError("load_datasets: need at least one path")
    parts = [StrainDataset.load(path) for path in paths]
    return parts[0] if len(parts) == 1 else StrainDataset.concatenate(parts)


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
    return json_safe(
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
            "force_above_0p5n": int(np.sum(force > TaskConfig.force_limit_n)),
            "commanded_contacts": int(np.sum(commanded)),
            "commanded_but_lost": int(np.sum(commanded & ~contact)),
            "commanded_but_moved": int(np.sum(moved)),
            "uncommanded_contacts": int(np.sum(~commanded & contact)),
            "dead_gratings": int(np.sum(np.isnan(dataset.strains_ue))),
        }
    )
