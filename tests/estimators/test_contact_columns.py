"""Every contact of a row (``contact_forces_n``, ``contact_arcs_mm``): the columns, files from
before them, and the force-distribution target built from them (``force_target``)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from estimators.data import StrainDataset
from estimators.data.container import CONTACTS_PER_ROW, contact_columns
from estimators.interface import gaussian_force_distribution
from estimators.training.config import TrainConfig
from estimators.training.targets import force_distribution_target

M = 40
ARCS = np.linspace(3.0, 120.0, M)


def _dataset(forces: np.ndarray | None, places: np.ndarray | None, **rows) -> StrainDataset:
    """Three rows: no contact, one contact at 60 mm, a tip contact at 117 mm with a second."""
    n = 3
    force = np.array([0.0, 0.2, 0.3])
    location = np.array([0.0, 60.0, 117.0])
    fields = {
        "strains_ue": np.zeros((n, M), np.float32),
        "curvature_per_m": np.zeros((n, M)),
        "bend_direction_rad": np.zeros((n, M)),
        "twist_rate_rad_per_m": np.zeros((n, M)),
        "curvature_vector_per_m": np.zeros((n, M, 2)),
        "node_positions_mm": np.zeros((n, M, 3)),
        "tip_mm": np.zeros((n, 3)),
        "force_n": force,
        "force_location_mm": location,
        "contact": force > 1e-3,
        "sequence_id": np.arange(n),
        "time_index": np.zeros(n, np.int64),
        "actuators": np.zeros((n, 3)),
        "commanded_force_n": np.zeros(n),
        "commanded_arc_mm": np.zeros(n),
        "temperature_c": np.zeros(n),
    }
    fields.update(rows)
    return StrainDataset(
        **fields,
        node_arc_mm=ARCS,
        metadata={"format_version": 1, "kind": "kidney"},
        contact_forces_n=forces,
        contact_arcs_mm=places,
    )


def _columns() -> tuple[np.ndarray, np.ndarray]:
    forces = np.zeros((3, CONTACTS_PER_ROW))
    places = np.zeros((3, CONTACTS_PER_ROW))
    forces[1, 0], places[1, 0] = 0.2, 60.0
    forces[2, :2], places[2, :2] = (0.3, 0.27), (117.0, 84.0)
    return forces, places


def test_contact_columns_keep_the_largest_above_the_threshold() -> None:
    contacts = [
        SimpleNamespace(force_n=f, arc_mm=a)
        for f, a in [
            (0.5, 110.0),
            (0.3, 80.0),
            (0.2, 70.0),
            (0.1, 60.0),
            (0.05, 50.0),
            (0.0005, 40.0),
        ]
    ]
    forces, arcs = contact_columns(contacts, 1e-3)
    np.testing.assert_array_equal(forces, [0.5, 0.3, 0.2, 0.1])
    np.testing.assert_array_equal(arcs, [110.0, 80.0, 70.0, 60.0])
    forces, arcs = contact_columns(contacts[4:], 1e-3)  # the 0.5 mN contact is below it
    np.testing.assert_array_equal(forces, [0.05, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(arcs, [50.0, 0.0, 0.0, 0.0])


def test_a_file_from_before_the_columns_gets_the_dominant_contact(tmp_path: Path) -> None:
    old = _dataset(None, None)
    assert not old.contacts_recorded
    np.testing.assert_array_equal(old.contact_forces_n[:, 0], [0.0, 0.2, 0.3])
    np.testing.assert_array_equal(old.contact_arcs_mm[:, 0], [0.0, 60.0, 117.0])
    assert np.all(old.contact_forces_n[:, 1:] == 0.0)
    # saved again, it does not claim to know every contact
    with np.load(old.save(tmp_path / "old.npz")) as archive:
        assert "contact_forces_n" not in archive.files
    assert not StrainDataset.load(tmp_path / "old.npz").contacts_recorded
    # a concatenation knows every contact only if all its parts do
    new = _dataset(*_columns())
    assert new.contacts_recorded
    assert StrainDataset.concatenate([new, new]).contacts_recorded
    assert not StrainDataset.concatenate([new, old]).contacts_recorded


def test_recorded_columns_round_trip_and_follow_subsets(tmp_path: Path) -> None:
    new = _dataset(*_columns())
    loaded = StrainDataset.load(new.save(tmp_path / "new.npz"))
    assert loaded.contacts_recorded
    np.testing.assert_array_equal(loaded.contact_forces_n, new.contact_forces_n)
    np.testing.assert_array_equal(loaded.contact_arcs_mm, new.contact_arcs_mm)
    part = loaded.subset([2])
    assert part.contacts_recorded and part.contact_arcs_mm[0, 1] == 84.0


def test_inconsistent_columns_are_refused() -> None:
    forces, places = _columns()
    with pytest.raises(ValueError, match="both contact_forces_n and contact_arcs_mm"):
        _dataset(forces, None)
    unsorted = forces.copy()
    unsorted[2, :2] = (0.27, 0.3)
    with pytest.raises(ValueError, match="largest first"):
        _dataset(unsorted, places)
    moved = places.copy()
    moved[1, 0] = 63.0
    with pytest.raises(ValueError, match="dominant contact"):
        _dataset(forces, moved)
    with pytest.raises(ValueError, match="contact_forces_n: expected shape"):
        _dataset(forces[:, :2], places[:, :2])


def test_the_contacts_target_is_the_envelope_of_every_contact() -> None:
    data = _dataset(*_columns())
    dominant = force_distribution_target(data, 3.0, "dominant")
    every = force_distribution_target(data, 3.0, "contacts")
    reference = gaussian_force_distribution(data.force_n, data.force_location_mm, ARCS, 3.0)
    np.testing.assert_allclose(dominant, reference, rtol=0, atol=0)
    # one contact (or none): the same target
    np.testing.assert_array_equal(every[:2], dominant[:2])
    # two: the peak is still the dominant contact's place and force; the second has its own
    assert ARCS[np.argmax(every[2])] == ARCS[np.argmax(dominant[2])]
    assert every[2].max() == pytest.approx(dominant[2].max(), rel=1e-12)
    second = int(np.argmin(np.abs(ARCS - 84.0)))
    assert dominant[2, second] < 1e-3
    single = gaussian_force_distribution(np.array([0.27]), np.array([84.0]), ARCS, 3.0)[0]
    assert every[2, second] == pytest.approx(single[second], rel=1e-12)
    assert np.all(every >= dominant)
    with pytest.raises(ValueError, match="force_target must be one of"):
        force_distribution_target(data, 3.0, "all")


def test_the_contacts_target_needs_recorded_contacts() -> None:
    with pytest.raises(ValueError, match="regenerate it"):
        force_distribution_target(_dataset(None, None), 3.0, "contacts")
    with pytest.raises(ValueError, match=r"TrainConfig\.force_target must be one of"):
        TrainConfig(force_target="every")
