"""The paper's metrics: zero for a perfect estimator, exactly a known offset, NA without force."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import pytest
from synthetic_strains import make_dataset

from estimators.evaluation.metrics import evaluate, format_table
from estimators.interface import Estimate, Estimator


class LookupEstimator(Estimator):
    """Finds each strain row in the data set and returns its truth plus fixed offsets."""

    name = "lookup"

    def __init__(
        self,
        data,
        position_offset=(0, 0, 0),
        force_offset=0.0,
        location_offset=0.0,
        with_force=True,
    ):
        super().__init__(data.num_nodes)
        self.data = data
        self.rows = {row.tobytes(): i for i, row in enumerate(data.strains_ue)}
        self.offset = np.asarray(position_offset, dtype=float)
        self.force_offset = force_offset
        self.location_offset = location_offset
        self.with_force = with_force
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def row_indices(self, strains_ue) -> list[int]:
        """The data set's row of each strain row."""
        return [self.rows[np.asarray(r, np.float32).tobytes()] for r in np.atleast_2d(strains_ue)]

    def estimate(self, strains_ue, truth: Sequence | None = None) -> Estimate:
        rows = self.row_indices(strains_ue)
        d = self.data
        force = d.force_n[rows] + self.force_offset
        if not self.with_force:
            force = np.full(len(rows), np.nan)
        return Estimate(
            curvature_per_m=d.curvature_per_m[rows],
            bend_direction_rad=d.bend_direction_rad[rows],
            twist_rate_rad_per_m=d.twist_rate_rad_per_m[rows],
            node_positions_mm=d.node_positions_mm[rows] + self.offset,
            tip_mm=d.tip_mm[rows] + self.offset,
            force_distribution_n=np.zeros((len(rows), d.num_nodes)),
            force_n=force,
            force_location_mm=d.force_location_mm[rows] + self.location_offset,
            contact=d.contact[rows],
            dead_gratings=np.zeros((len(rows), d.num_nodes), dtype=bool),
        )


@pytest.fixture(scope="module")
def data():
    return make_dataset(50, seed=11)


def test_perfect_estimator_scores_zero(data) -> None:
    metrics = evaluate(LookupEstimator(data), data, batch_size=16)
    for key in (
        "tip_position_error_mm",
        "shape_error_mm",
        "force_magnitude_error_mN",
        "force_location_error_mm",
    ):
        assert metrics[key]["mean"] == 0.0 and metrics[key]["std"] == 0.0, key
    assert metrics["num_samples"] == 50
    assert (
        metrics["force_location_error_mm"]["count"] == metrics["num_contact"] == data.contact.sum()
    )
    assert metrics["contact_accuracy"] == 1.0


def test_known_offsets_are_reported_exactly(data) -> None:
    estimator = LookupEstimator(data, (3.0, -4.0, 0.0), force_offset=0.012, location_offset=-2.5)
    metrics = evaluate(estimator, data, batch_size=7)
    np.testing.assert_allclose(metrics["tip_position_error_mm"]["mean"], 5.0)
    np.testing.assert_allclose(metrics["shape_error_mm"]["mean"], 5.0)
    np.testing.assert_allclose(metrics["force_magnitude_error_mN"]["mean"], 12.0)
    np.testing.assert_allclose(metrics["force_location_error_mm"]["mean"], 2.5)
    for key in ("tip_position_error_mm", "shape_error_mm", "force_location_error_mm"):
        assert metrics[key]["std"] == pytest.approx(0.0, abs=1e-9)


def test_a_reported_miss_is_scored_at_its_distribution_peak(data) -> None:
    """Where the estimate reports no contact, the paper's argmax of its force distribution is
    its location (not the 0 it reports); where it reports one, the location it reports."""
    from estimators.evaluation.metrics import located_mm, sample_errors

    rows = np.flatnonzero(data.contact)[:6]
    estimate = LookupEstimator(data, location_offset=4.0).estimate(data.strains_ue[rows])
    arcs = np.asarray(data.node_arc_mm)
    peaks = np.array([3, 10, 17, 25, 31, 38])
    distribution = np.zeros((6, data.num_nodes))
    distribution[np.arange(6), peaks] = 0.01
    missed = np.array([True, False, True, False, True, False])
    estimate = dataclasses.replace(
        estimate,
        force_distribution_n=distribution,
        contact=~missed,
        force_location_mm=np.where(missed, 0.0, estimate.force_location_mm),
    )
    located = located_mm(estimate, arcs)
    np.testing.assert_array_equal(located[missed], arcs[peaks[missed]])
    np.testing.assert_array_equal(located[~missed], data.force_location_mm[rows[~missed]] + 4.0)
    errors = sample_errors(estimate, data, rows)["force_location_error_mm"]
    np.testing.assert_allclose(
        errors, np.abs(located - data.force_location_mm[rows]), rtol=0, atol=1e-12
    )
    # Without a force estimate (NaN distribution) the location stays NaN.
    no_force = dataclasses.replace(
        estimate,
        force_distribution_n=np.full_like(distribution, np.nan),
        force_location_mm=np.full(6, np.nan),
    )
    assert np.isnan(located_mm(no_force, arcs)).all()
    # Without a distribution but with a location, the reported location is scored.
    no_distribution = dataclasses.replace(
        no_force, force_location_mm=np.full(6, 12.0), contact=np.zeros(6, dtype=bool)
    )
    np.testing.assert_array_equal(located_mm(no_distribution, arcs), 12.0)


def test_temporal_mode_resets_per_sequence(data) -> None:
    estimator = LookupEstimator(data)
    metrics = evaluate(estimator, data, temporal=True)
    assert estimator.resets == 1 + data.num_sequences
    assert metrics["tip_position_error_mm"]["mean"] == 0.0


def test_table_has_the_paper_columns_and_na_without_force(data) -> None:
    rows = {
        "Model": evaluate(LookupEstimator(data, (1, 0, 0), with_force=False), data),
        "Conv1D": evaluate(LookupEstimator(data, (0, 2, 0), force_offset=0.001), data),
    }
    table = format_table(rows)
    lines = table.splitlines()
    assert lines[0] == (
        "| | Tip position error (mm) | Shape error (mm) | Force magnitude error (mN) | "
        "Force location error (mm) |"
    )
    assert lines[2] == "| Model | 1.00 ± 0.00 | 1.00 ± 0.00 | NA | NA |"
    assert lines[3] == "| Conv1D | 2.00 ± 0.00 | 2.00 ± 0.00 | 1.00 ± 0.00 | 0.00 ± 0.00 |"
    assert np.isnan(rows["Model"]["contact_accuracy"])


def test_empty_data_set_is_an_error(data) -> None:
    with pytest.raises(ValueError, match="empty"):
        evaluate(LookupEstimator(data), data.subset(np.zeros(len(data), dtype=bool)))


def test_paper_comparison_puts_the_papers_numbers_beside_ours(data) -> None:
    from estimators.evaluation.paper_tables import PAPER_TABLES, format_comparison
    from estimators.evaluation.report import paper_row

    ours = {
        "Conv1D (one device)": evaluate(LookupEstimator(data, (0, 2, 0)), data),
        "Conv1D kidney": evaluate(LookupEstimator(data, (1, 0, 0)), data),
    }
    names = {"Conv1D (one device)": paper_row("paper_conv1d+kalman"), "Conv1D kidney": ""}
    lines = format_comparison("dynamic", ours, names).splitlines()
    assert lines[0].startswith("| | Tip position error (mm) ours | paper | Shape error (mm) ours")
    # ours first, then the paper's Table II row for Conv1D (1.05 ± 0.59 mm tip, ...)
    assert lines[2].startswith("| Conv1D (one device) | 2.00 ± 0.00 | 1.05 ± 0.59 | 2.00 ± 0.00 |")
    assert lines[2].endswith("| 27.81 ± 19.54 | 0.00 ± 0.00 | 3.79 ± 3.25 |")
    # a row the paper does not have shows a dash in the paper's columns
    assert lines[3].split(" | ")[2] == "–"
    assert PAPER_TABLES["static"]["Conv1D"]["tip_position_error_mm"] == {"mean": 0.93, "std": 1.03}
    assert paper_row("model") == "Model" and paper_row("fc") == "FC" and paper_row("oracle") == ""
    # the curvature-vector variant is compared with the paper's Conv1D; the kidney one is not
    assert paper_row("paper_conv1d_components+kalman") == "Conv1D"
    assert paper_row("conv1d_kidney") == ""
    with pytest.raises(ValueError, match="the paper has tables for"):
        format_comparison("kidney", ours, names)


def test_evaluate_cli_writes_extra_sets_and_the_paper_comparison(data, tmp_path) -> None:
    from estimators.evaluation.report import main_evaluate

    path = data.save(tmp_path / "set.npz")
    out = tmp_path / "out"
    args = ["--static", str(path), "--estimators", "model", "--out", str(out)]
    assert main_evaluate([*args, "--set", f"kidney={path}", "--compare-paper"]) == 0
    kidney = (out / "estimators_kidney.md").read_text(encoding="utf-8")
    assert kidney.startswith("## kidney (50 samples,") and "| Model |" in kidney
    paper = (out / "paper_static.md").read_text(encoding="utf-8")
    assert "beside the paper's Table I" in paper and "| Model |" in paper
    assert not (out / "paper_kidney.md").exists()  # the paper has no kidney table
    for bad in ("kidney", "=x.npz", "static=" + str(path), "2x=" + str(path), "k=missing.npz"):
        with pytest.raises(SystemExit):
            main_evaluate([*args, "--set", bad])


def test_cli_evaluates_a_checkpoint_file_as_the_registered_network(data, tmp_path) -> None:
    import shutil

    from estimators.evaluation.report import main_evaluate
    from estimators.pretrained_files import checkpoint_path

    path = data.save(tmp_path / "set.npz")
    mine = shutil.copy(checkpoint_path("paper_fc"), tmp_path / "mine.pt")
    out = tmp_path / "out"
    args = ["--static", str(path), "--set", f"whole={path}", "--estimators", "paper_fc"]
    assert main_evaluate([*args, "--checkpoint", f"mine={mine}", "--out", str(out)]) == 0
    rows = [r for r in (out / "estimators.csv").read_text(encoding="utf-8").splitlines()[1:]]
    by_name: dict[str, list[str]] = {}
    for row in rows:
        set_name, name, *values = row.split(",")
        by_name.setdefault(name, []).append(",".join([set_name, *values]))
    assert by_name["mine"] == by_name["paper_fc"] and len(by_name["mine"]) == 2
    for bad in ("mine", "paper_fc=" + str(mine), "2x=" + str(mine), "k=missing.pt"):
        with pytest.raises(SystemExit):
            main_evaluate([*args, "--checkpoint", bad])
    with pytest.raises(SystemExit):  # not a checkpoint: a usage error, not a traceback
        main_evaluate([*args, "--checkpoint", f"bad={path}"])


def test_location_error_over_strong_contacts_leaves_out_the_light_ones(data) -> None:
    from estimators.evaluation.metrics import STRONG_CONTACT_N

    result = evaluate(LookupEstimator(data, location_offset=3.0), data)
    strong = data.contact & (data.force_n >= STRONG_CONTACT_N)
    assert 0 < strong.sum() < data.contact.sum()  # the synthetic set has light contacts too
    assert result["force_location_error_strong_mm"]["count"] == strong.sum()
    assert result["force_location_error_strong_mm"]["mean"] == pytest.approx(3.0)
    header = format_table({"x": result}, strong_contacts=True).splitlines()[0]
    assert header.endswith("| Force location error, contacts >= 0.1 N (mm) |")
    assert "contacts >=" not in format_table({"x": result}).splitlines()[0]


def _errors_by_force_example():
    """``examples/errors_by_force.py`` loaded as a module, and its path."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "examples" / "errors_by_force.py"
    spec = importlib.util.spec_from_file_location("errors_by_force", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    return example, path


def test_errors_by_force_example_scores_misses_as_the_tables_do(tmp_path) -> None:
    """``examples/errors_by_force.py``: a contact the network reports is scored at its reported
    location both ways; one it misses costs its whole arc position as reported and only the
    argmax's error by the paper's rule (the accuracy tables'); rows without contact have no
    location error; the force error is in mN. The script rejects a missing data file with exit
    status 2."""
    import subprocess
    import sys

    example, path = _errors_by_force_example()
    root = path.parents[1]
    data = make_dataset(60, seed=4, contact_probability=0.8)
    arcs = np.asarray(data.node_arc_mm)
    rng = np.random.default_rng(0)

    class Scripted:
        """Predicts a distribution peaked at a known node; a contact for every other row."""

        node_arc_mm = arcs

        def predict(self, strains: np.ndarray) -> dict[str, np.ndarray]:
            n = strains.shape[0]
            self.peak = rng.integers(0, arcs.size, n)
            distribution = np.zeros((n, arcs.size))
            distribution[np.arange(n), self.peak] = 1.0
            self.contact = np.arange(n) % 2 == 0
            self.force = np.where(self.contact, 0.3, 0.0)
            location = np.where(self.contact, arcs[self.peak], 0.0)
            return {
                "force_distribution_n": distribution,
                "force_location_mm": location,
                "force_n": self.force,
                "contact": self.contact,
            }

    scripted = Scripted()
    errors = example.sample_errors(scripted, data, batch_size=1000)
    contact = np.asarray(data.contact, dtype=bool)
    np.testing.assert_array_equal(errors["contact"], contact)
    np.testing.assert_array_equal(errors["reported_contact"], scripted.contact)
    np.testing.assert_allclose(
        errors["force_error_mn"], 1000 * np.abs(scripted.force - data.force_n)
    )
    assert np.isnan(errors["location_error_mm"][~contact]).all()
    true = data.force_location_mm[contact]
    reported = errors["location_error_mm"][contact]
    argmax = errors["argmax_location_error_mm"][contact]
    hit, peak = scripted.contact[contact], arcs[scripted.peak][contact]
    np.testing.assert_array_equal(argmax, np.abs(peak - true))
    np.testing.assert_array_equal(reported[hit], argmax[hit])
    np.testing.assert_array_equal(reported[~hit], true[~hit])  # a miss costs its whole arc
    assert hit.any() and (~hit).any()
    for by in ("force", "location"):  # the bins partition the contact rows
        masks = [rows for _, rows in example.groups(errors, data.force_location_mm, by)]
        np.testing.assert_array_equal(np.sum(masks, axis=0), contact.astype(int))
    by_place = dict(example.groups(errors, data.force_location_mm, "location"))
    for label, rows in by_place.items():
        low = float(label.split("-")[0].removeprefix(">= "))
        assert np.all(data.force_location_mm[rows] >= low)
    with pytest.raises(ValueError, match="by must be"):
        example.groups(errors, data.force_location_mm, "bend")
    result = subprocess.run(
        [sys.executable, str(path), "--data", str(tmp_path / "none.npz"), "--estimator", "conv1d"],
        capture_output=True, text=True, timeout=120, cwd=root,
    )  # fmt: skip
    assert result.returncode == 2 and "no such file" in result.stderr
    for flags, message in (
        (["--checkpoint", str(tmp_path / "none.pt")], "--checkpoint: no such file"),
        (["--checkpoint", str(path)], "not a checkpoint"),  # a file that is not one
    ):
        result = subprocess.run(
            [sys.executable, str(path), "--data", str(path), *flags],
            capture_output=True, text=True, timeout=120, cwd=root,
        )  # fmt: skip
        assert result.returncode == 2 and message in result.stderr, result.stderr


def test_errors_by_force_example_scores_the_nearest_contact_and_bins_by_the_second() -> None:
    """On a data set with every contact recorded, ``nearest_contact_mm`` is the argmax's
    distance to the closest of the row's contacts (never more than to the dominant one), and
    the ``second`` bins (the second contact's share of the largest's force) partition the
    contact rows, single contacts in their own bin."""
    from estimators.data import StrainDataset

    example, _ = _errors_by_force_example()
    base = make_dataset(60, seed=4, contact_probability=0.8)
    arcs = np.asarray(base.node_arc_mm)
    rng = np.random.default_rng(1)
    forces, places = base.contact_forces_n.copy(), base.contact_arcs_mm.copy()
    second = base.contact & (rng.random(len(base)) < 0.6)
    forces[second, 1] = base.force_n[second] * rng.uniform(0.1, 1.0, second.sum())
    places[second, 1] = rng.uniform(10.0, 110.0, second.sum())
    data = StrainDataset(
        **base._rows(), node_arc_mm=arcs, metadata=base.metadata,
        contact_forces_n=forces, contact_arcs_mm=places,
    )  # fmt: skip
    peak = rng.integers(0, arcs.size, len(data))

    class Peaked:
        node_arc_mm = arcs

        def predict(self, strains: np.ndarray) -> dict[str, np.ndarray]:
            n = strains.shape[0]
            distribution = np.zeros((n, arcs.size))
            distribution[np.arange(n), peak[:n]] = 1.0
            return {
                "force_distribution_n": distribution,
                "force_location_mm": np.zeros(n),
                "force_n": np.zeros(n),
                "contact": np.zeros(n, bool),
            }

    errors = example.sample_errors(Peaked(), data, batch_size=1000)
    contact = np.asarray(data.contact, dtype=bool)
    at = arcs[peak]
    expected = np.where(
        second, np.minimum(np.abs(at - places[:, 0]), np.abs(at - places[:, 1])),
        np.abs(at - places[:, 0]),
    )  # fmt: skip
    np.testing.assert_allclose(errors["nearest_contact_mm"][contact], expected[contact])
    assert np.isnan(errors["nearest_contact_mm"][~contact]).all()
    assert np.all(
        errors["nearest_contact_mm"][contact] <= errors["argmax_location_error_mm"][contact]
    )
    assert np.any(
        errors["nearest_contact_mm"][contact] < errors["argmax_location_error_mm"][contact]
    )
    bins = example.groups(errors, data.force_location_mm, "second")
    np.testing.assert_array_equal(np.sum([rows for _, rows in bins], axis=0), contact.astype(int))
    single = dict(bins)["one contact"]
    np.testing.assert_array_equal(single, contact & ~second)


# ---------------------------------------------------------------------- what mutants showed
class RecordingEstimator(LookupEstimator):
    """A :class:`LookupEstimator` that records the rows of every call and its resets."""

    def __init__(self, data, **kwargs) -> None:
        super().__init__(data, **kwargs)
        self.calls: list[list[int]] = []

    def estimate(self, strains_ue, truth: Sequence | None = None) -> Estimate:
        self.calls.append(self.row_indices(strains_ue))
        return super().estimate(strains_ue, truth)


def _nan_summary(count: int) -> dict:
    return {"mean": "nan", "std": "nan", "count": count}


def _readable(summary: dict) -> dict:
    """A summary with NaN spelled "nan", so that dicts compare with ``==``."""
    return {k: "nan" if isinstance(v, float) and np.isnan(v) else v for k, v in summary.items()}


def test_defaults_batch_1024_rows_in_order_and_temporal_mode_is_opt_in() -> None:
    """``evaluate`` and ``estimates_over`` call the estimator on batches of 1024 rows in row
    order by default; batches of one are allowed, and a batch size below one names its caller
    and what it expected."""
    from estimators.evaluation.metrics import estimates_over

    data = make_dataset(1100, seed=3)
    estimator = RecordingEstimator(data)
    evaluate(estimator, data)
    assert [len(rows) for rows in estimator.calls] == [1024, 76]
    assert [row for rows in estimator.calls for row in rows] == list(range(1100))
    estimator.calls.clear()
    assert [rows for rows, _ in estimates_over(estimator, data)] == [
        slice(0, 1024),
        slice(1024, 1100),
    ]
    small = data.subset(np.arange(1100) < 3)
    one = RecordingEstimator(small)
    assert evaluate(one, small, batch_size=1)["num_samples"] == 3
    assert one.calls == [[0], [1], [2]]
    with pytest.raises(ValueError, match=r"^estimates_over: batch_size must be >= 1, got 0$"):
        list(estimates_over(one, small, batch_size=0))
    with pytest.raises(ValueError, match=r"^evaluate: batch_size must be >= 1, got 0$"):
        evaluate(one, small, batch_size=0)
    empty = small.subset(np.zeros(3, dtype=bool))
    with pytest.raises(ValueError, match=r"^evaluate: the data set is empty$"):
        evaluate(one, empty)
    with pytest.raises(ValueError, match=r"^estimates_over: the data set is empty$"):
        list(estimates_over(one, empty))


def test_temporal_mode_feeds_each_sequence_in_time_order_after_one_reset(data) -> None:
    """Sequences of several rows, stored out of time order: each is fed row by row in time
    order, and the estimator is reset once per sequence (not per row), plus once at the
    start."""
    sequence = np.arange(len(data)) // 5  # 10 sequences of 5 rows
    time_index = np.tile([3, 0, 4, 1, 2], 10)
    sequences = dataclasses.replace(data, sequence_id=sequence, time_index=time_index)
    estimator = RecordingEstimator(sequences)
    evaluate(estimator, sequences, temporal=True)
    assert estimator.resets == 1 + 10
    fed = [rows[0] for rows in estimator.calls]
    assert all(len(rows) == 1 for rows in estimator.calls)
    order = [int(np.flatnonzero(time_index[:5] == t)[0]) for t in range(5)]  # time 0, 1, ...
    expected = [5 * s + k for s in range(10) for k in order]
    assert fed == expected


def test_force_error_over_contacts_and_the_strong_contact_boundary(data) -> None:
    """``force_magnitude_error_contact_mN`` averages the true-contact rows only, and a contact
    of exactly ``STRONG_CONTACT_N`` counts as strong."""
    from estimators.evaluation.metrics import STRONG_CONTACT_N

    class Offsets(LookupEstimator):
        def estimate(self, strains_ue, truth=None) -> Estimate:
            e = super().estimate(strains_ue, truth)
            rows = self.row_indices(strains_ue)
            force = e.force_n + np.where(self.data.contact[rows], 0.010, 0.030)
            return dataclasses.replace(e, force_n=force)

    result = evaluate(Offsets(data), data)
    contact = data.contact
    assert result["force_magnitude_error_contact_mN"]["mean"] == pytest.approx(10.0)
    assert result["force_magnitude_error_contact_mN"]["count"] == contact.sum()
    everywhere = (10.0 * contact.sum() + 30.0 * (~contact).sum()) / len(data)
    assert result["force_magnitude_error_mN"]["mean"] == pytest.approx(everywhere)
    force = np.array(data.force_n)
    first = int(np.flatnonzero(contact & (force < STRONG_CONTACT_N))[0])
    force[first] = STRONG_CONTACT_N
    boundary = dataclasses.replace(data, force_n=force, contact_forces_n=None, contact_arcs_mm=None)
    strong = contact & (force >= STRONG_CONTACT_N)
    counted = evaluate(LookupEstimator(boundary), boundary)["force_location_error_strong_mm"]
    assert counted["count"] == strong.sum() == (contact & (data.force_n >= 0.1)).sum() + 1


def test_summaries_without_values_are_nan_with_their_count_and_no_warning(data) -> None:
    """No true contact: the location summaries are NaN with count 0, computed without numpy's
    empty-slice warnings; without force every force summary is NaN with its count; a single
    row has its value as mean and 0 as std."""
    import warnings

    no_contact = data.subset(~data.contact)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = evaluate(LookupEstimator(no_contact, force_offset=0.002), no_contact)
    assert _readable(result["force_location_error_mm"]) == _nan_summary(0)
    assert _readable(result["force_location_error_strong_mm"]) == _nan_summary(0)
    assert _readable(result["force_magnitude_error_contact_mN"]) == _nan_summary(0)
    assert result["force_magnitude_error_mN"]["mean"] == pytest.approx(2.0)
    blind = evaluate(LookupEstimator(data, with_force=False), data)
    n, c = len(data), int(data.contact.sum())
    assert _readable(blind["force_magnitude_error_mN"]) == _nan_summary(n)
    assert _readable(blind["force_magnitude_error_contact_mN"]) == _nan_summary(c)
    assert _readable(blind["force_location_error_mm"]) == _nan_summary(c)
    single = data.subset(np.arange(len(data)) == 0)
    tip = evaluate(LookupEstimator(single, (0.0, 3.0, 4.0)), single)["tip_position_error_mm"]
    assert tip == {"mean": pytest.approx(5.0), "std": 0.0, "count": 1}


def test_errors_are_per_sample_and_located_per_row(data) -> None:
    """Each sample's shape and tip errors are its own (a different offset per row), and a row
    whose force distribution is not finite keeps its reported location while the others in the
    same batch are scored at their distribution's peak."""
    from estimators.evaluation.metrics import located_mm, sample_errors

    rows = np.arange(6)
    estimate = LookupEstimator(data).estimate(data.strains_ue[rows])
    offsets = np.arange(1.0, 7.0)[:, None] * np.array([0.6, 0.8, 0.0])
    estimate = dataclasses.replace(
        estimate,
        tip_mm=estimate.tip_mm + offsets,
        node_positions_mm=estimate.node_positions_mm + offsets[:, None, :],
    )
    errors = sample_errors(estimate, data, rows)
    np.testing.assert_allclose(errors["shape_error_mm"], np.arange(1.0, 7.0))
    np.testing.assert_allclose(errors["tip_position_error_mm"], np.arange(1.0, 7.0))
    arcs = np.asarray(data.node_arc_mm)
    distribution = np.zeros((6, data.num_nodes))
    distribution[:, 12] = 0.05
    distribution[0, 3] = np.nan
    missed = dataclasses.replace(
        estimate,
        force_distribution_n=distribution,
        contact=np.zeros(6, dtype=bool),
        force_location_mm=np.full(6, 7.0),
    )
    np.testing.assert_array_equal(located_mm(missed, arcs), [7.0, *[arcs[12]] * 5])


def test_cells_and_tables_format_two_digits_and_na() -> None:
    from estimators.evaluation.metrics import format_cell

    assert format_cell({"mean": 1.234, "std": 0.5}) == "1.23 ± 0.50"
    assert format_cell({"mean": 1.234, "std": 0.5}, digits=3) == "1.234 ± 0.500"
    for missing in (None, 3.0, {"mean": 1.0}, {"std": 1.0}, {"mean": 1.0, "std": np.nan}):
        assert format_cell(missing) == "NA", missing
    assert format_cell({"mean": np.inf, "std": 1.0}) == "NA"
    summary = {"mean": 2.0, "std": 0.25}
    row = {key: summary for key in ("tip_position_error_mm", "force_location_error_strong_mm")}
    lines = format_table({"x": row}, digits=1, strong_contacts=True).splitlines()
    assert lines[1] == "|---|---|---|---|---|---|"
    assert lines[2] == "| x | 2.0 ± 0.2 | NA | NA | NA | 2.0 ± 0.2 |"
    assert format_table({"x": row}).splitlines()[1] == "|---|---|---|---|---|"
