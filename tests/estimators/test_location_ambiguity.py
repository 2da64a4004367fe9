"""The location-error breakdown by the second contact's share of the first's force."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from estimators import make_estimator
from estimators.evaluation.location_ambiguity import (
    estimated_locations,
    format_report,
    location_ambiguity,
    main,
)
from estimators.evaluation.metrics import located_mm
from fbg_env.sensing.fiber_layout import FiberLayout


def _contacts(rows: list[tuple[float, float, float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """(force 1, arc 1, force 2, arc 2) per row as the data sets' four-column arrays."""
    forces = np.zeros((len(rows), 4))
    arcs = np.zeros((len(rows), 4))
    for i, (f1, a1, f2, a2) in enumerate(rows):
        forces[i, :2], arcs[i, :2] = (f1, f2), (a1, a2)
    return forces, arcs


class _Rows(SimpleNamespace):
    """A data set's columns (what the functions read), with its length."""

    def __len__(self) -> int:
        return len(self.contact)


def _data() -> _Rows:
    forces, arcs = _contacts(
        [
            (0.30, 50.0, 0.0, 0.0),  # one contact
            (0.40, 100.0, 0.38, 60.0),  # a near tie (0.95)
            (0.50, 30.0, 0.40, 90.0),  # 0.8
            (0.00, 0.0, 0.0, 0.0),  # no contact: not scored
            (0.50, 20.0, 0.15, 100.0),  # 0.3
            (0.40, 70.0, 0.39, 75.0),  # a tie, but one place (5 mm apart)
        ]
    )
    return _Rows(
        contacts_recorded=True,
        contact=forces[:, 0] > 0,
        force_location_mm=arcs[:, 0].copy(),
        contact_forces_n=forces,
        contact_arcs_mm=arcs,
    )


LOCATED = np.array([51.0, 60.5, 31.0, 0.0, 99.0, 74.0])


def test_bands_attribute_each_error_to_its_pair() -> None:
    report = location_ambiguity(LOCATED, _data())
    errors = np.array([1.0, 39.5, 1.0, 79.0, 4.0])
    assert report.contact_rows == 5 and report.two_contact_rows == 3
    assert report.mean_error_mm == pytest.approx(errors.mean())
    assert report.median_error_mm == pytest.approx(4.0)
    assert report.rows_over_20mm == pytest.approx(2 / 5)
    assert report.share_over_20mm == pytest.approx(118.5 / errors.sum())
    bands = {(b.low, b.high): b for b in report.bands}
    assert [b.rows for b in report.bands] == [0, 1, 0, 1, 1]
    tie = bands[(0.9, 1.0)]
    assert (tie.at_dominant, tie.at_second, tie.mean_error_mm) == (0.0, 1.0, 39.5)
    assert tie.share_of_mean == pytest.approx(39.5 / errors.sum())
    assert bands[(0.75, 0.9)].at_dominant == 1.0 and bands[(0.25, 0.5)].at_second == 1.0
    assert np.isnan(bands[(0.0, 0.25)].at_dominant)
    # Resolving the pairs of at least 0.75: the near tie's estimate, 0.5 mm off the second
    # contact, would have been 0.5 mm off the first; the 0.3 pair stays as it is.
    assert report.resolved_mean_error_mm == pytest.approx((1.0 + 0.5 + 1.0 + 79.0 + 4.0) / 5)
    everything = location_ambiguity(LOCATED, _data(), resolved_from=0.0)
    assert everything.resolved_mean_error_mm == pytest.approx((1.0 + 0.5 + 1.0 + 1.0 + 4.0) / 5)
    text = format_report(report, "test")
    assert "| 0.90-1.00 | 1 | 0 % | 100 % | 39.5 |" in text
    assert "the mean would be 17.10 mm" in text


def test_bad_inputs_are_named() -> None:
    data = _data()
    with pytest.raises(ValueError, match=r"located must have shape \(6,\)"):
        location_ambiguity(LOCATED[:3], data)
    with pytest.raises(ValueError, match="resolved_from must lie in"):
        location_ambiguity(LOCATED, data, resolved_from=1.5)
    data.contacts_recorded = False
    with pytest.raises(ValueError, match="recorded every contact"):
        location_ambiguity(LOCATED, data)
    none = _data()
    none.contact = np.zeros(6, dtype=bool)
    with pytest.raises(ValueError, match="no row with a contact"):
        location_ambiguity(LOCATED, none)


def test_estimated_locations_are_the_metrics_located_positions_in_batches() -> None:
    layout = FiberLayout()
    rng = np.random.default_rng(0)
    strains = rng.normal(0.0, 300.0, (7, layout.num_samples))
    data = _Rows(strains_ue=strains, node_arc_mm=layout.axial_positions_mm, contact=np.ones(7))
    estimator = make_estimator("conv1d", num_nodes=layout.num_samples)
    got = estimated_locations(estimator, data, batch_size=3)
    want = located_mm(estimator.estimate(strains), layout.axial_positions_mm)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_main_prints_the_table(tmp_path, capsys) -> None:
    from estimators.data import generate_kidney

    path = tmp_path / "kidney.npz"
    generate_kidney(
        2, seed=3, workers=1, num_anatomies=1, motion="waypoints", num_waypoints=2
    ).save(path)
    assert main(["--data", str(path), "--estimator", "conv1d_kidney_location"]) == 0
    out = capsys.readouterr().out
    assert "rows in contact" in out and "| second / first force |" in out
