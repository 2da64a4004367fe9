"""Strain data sets: generation (static, dynamic, kidney), determinism, files, splits, CLI."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from estimators.data import (
    FORMAT_VERSION,
    StrainDataset,
    build_parser,
    generate_dynamic,
    generate_kidney,
    generate_static,
    main_dataset,
    summarize,
)

FAST = {"settle_s": 0.3, "max_settle_s": 0.8, "progress": False}
TUBE_MM = 120.0


@pytest.fixture(scope="module")
def static_set() -> StrainDataset:
    return generate_static(16, seed=5, workers=1, contact_probability=0.6, **FAST)


@pytest.fixture(scope="module")
def dynamic_set() -> StrainDataset:
    # The shortest of the paper's setups (185 deg -> 270 deg -> back): two trajectories.
    return generate_dynamic(2, seed=2, workers=1, initial_bends_deg=(185.0,), **FAST)


def _assert_same(a: StrainDataset, b: StrainDataset) -> None:
    assert len(a) == len(b)
    for name, value in a._rows().items():
        np.testing.assert_array_equal(value, getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.node_arc_mm, b.node_arc_mm)


# ---------------------------------------------------------------------- static set
def test_static_shapes_dtypes_and_finite_truth(static_set: StrainDataset) -> None:
    n, m = 16, 40
    ds = static_set
    assert len(ds) == n and ds.num_nodes == m
    assert ds.strains_ue.shape == (n, m) and ds.strains_ue.dtype == np.float32
    for name in ("curvature_per_m", "bend_direction_rad", "twist_rate_rad_per_m"):
        assert getattr(ds, name).shape == (n, m)
    assert ds.curvature_vector_per_m.shape == (n, m, 2)
    assert ds.node_positions_mm.shape == (n, m, 3)
    assert ds.tip_mm.shape == (n, 3)
    assert ds.force_n.shape == ds.force_location_mm.shape == (n,)
    assert ds.contact.dtype == np.bool_
    assert np.issubdtype(ds.sequence_id.dtype, np.integer)
    np.testing.assert_array_equal(ds.sequence_id, np.arange(n))
    np.testing.assert_array_equal(ds.time_index, 0)
    for name, value in ds._rows().items():
        if name != "strains_ue":
            assert np.all(np.isfinite(value)), name
    assert np.all(np.isfinite(ds.strains_ue))  # no dropout by default
    # Metadata is JSON-safe and complete.
    meta = json.loads(json.dumps(ds.metadata))
    assert meta["format_version"] == FORMAT_VERSION and meta["kind"] == "static"
    assert meta["seed"] == 5 and meta["layout"]["num_samples"] == m
    assert {"noise", "generator", "package_version", "stats", "timing"} <= set(meta)
    # In-plane bends within +/-270 deg, roll 0, no insertion.
    assert np.all(np.abs(ds.actuators[:, 2]) <= 1.5 * math.pi)
    np.testing.assert_array_equal(ds.actuators[:, :2], 0.0)


def test_static_contacts_are_actual_ground_truth(static_set: StrainDataset) -> None:
    ds = static_set
    assert ds.contact.any() and (~ds.contact).any()
    # Without contact the paper marks location 0; with contact it lies on the tube.
    np.testing.assert_array_equal(ds.force_location_mm[~ds.contact], 0.0)
    assert np.all(ds.force_n[~ds.contact] <= ds.metadata["contact_threshold_n"])
    assert np.all(ds.force_n <= 0.5 * 1.1)
    spacing = float(np.mean(np.diff(ds.node_arc_mm)))
    located = ds.force_location_mm[ds.contact]
    assert np.all(located >= TUBE_MM - 90.0 - spacing) and np.all(located <= TUBE_MM)
    # Commanded values sit beside the labels and are not copied into them: the probe's force
    # loop is ideal, so the measured force is the commanded one, but the measured location is
    # where the deflected tube meets the probe: near, but not at, the commanded arc (the tube
    # slides under the probe as it deflects).
    commanded = (ds.commanded_force_n > 0) & ds.contact
    assert np.all(ds.commanded_arc_mm[commanded] >= TUBE_MM - 90.0)
    np.testing.assert_allclose(ds.force_n[commanded], ds.commanded_force_n[commanded], rtol=1e-6)
    offsets = np.abs(ds.force_location_mm[commanded] - ds.commanded_arc_mm[commanded])
    assert np.all(offsets > 0.0) and np.median(offsets) < spacing
    assert np.all(offsets < 3 * spacing)
    stats = summarize(ds)
    assert stats["rows"] == 16 and 0.0 < stats["contact_fraction"] < 1.0


def test_static_is_identical_for_any_worker_count() -> None:
    one = generate_static(6, seed=9, workers=1, **FAST)
    two = generate_static(6, seed=9, workers=2, chunk_size=2, **FAST)
    _assert_same(one, two)
    assert two.metadata["timing"]["workers"] == 2


def test_generator_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="number of samples"):
        generate_static(0, progress=False)
    with pytest.raises(ValueError, match="contact_probability"):
        generate_static(2, contact_probability=1.5, progress=False)
    with pytest.raises(ValueError, match="workers"):
        generate_static(2, workers=0, progress=False)
    with pytest.raises(ValueError, match="max_force_n"):
        generate_static(2, max_force_n=-1.0, progress=False)


# ---------------------------------------------------------------------- dynamic / kidney
def test_dynamic_sweeps_to_270_and_back(dynamic_set: StrainDataset) -> None:
    ds = dynamic_set
    assert set(np.unique(ds.sequence_id)) == {0, 1}
    for k in (0, 1):
        rows = ds.sequence_id == k
        bend = ds.actuators[rows, 2]
        np.testing.assert_array_equal(ds.time_index[rows], np.arange(rows.sum()))
        assert abs(bend[0]) == pytest.approx(math.radians(185.0), abs=math.radians(5.01))
        assert np.max(np.abs(bend)) == pytest.approx(1.5 * math.pi)
        assert bend[-1] == pytest.approx(bend[0])
        # Rate-limited steps of 0.05 s at 90 deg/s.
        assert np.max(np.abs(np.diff(bend))) <= math.radians(4.5) + 1e-9
        # The trajectory starts in contact with the fixture; one device, drifting temperature.
        assert ds.contact[rows][0]
        assert len(np.unique(ds.commanded_force_n[rows])) == 1
    for name, value in ds._rows().items():
        if name != "strains_ue":
            assert np.all(np.isfinite(value)), name


@pytest.fixture(scope="module")
def kidney_cache(tmp_path_factory) -> Path:
    """One cache of distance grids for the kidney tests (they share anatomy (4, 1, 0))."""
    return tmp_path_factory.mktemp("meshes")


def test_kidney_trajectory_records_every_step(kidney_cache: Path) -> None:
    ds = generate_kidney(
        1, seed=4, workers=1, progress=False, num_anatomies=1, mesh_dir=kidney_cache
    )
    assert ds.kind == "kidney" and len(ds) > 20
    np.testing.assert_array_equal(ds.time_index, np.arange(len(ds)))
    insertion = ds.actuators[:, 0]
    assert 20.0 <= insertion.max() <= 40.0
    assert np.max(np.abs(ds.actuators[:, 2])) > math.radians(20.0)
    # the scripted trajectory ends with the bend released, and this seed has no physics fault
    assert ds.metadata["diagnostics"]["sequences_cut_by_fault"] == 0
    assert abs(ds.actuators[-1, 2]) < 1e-9
    # any worker count: trajectory 0 of two drawn on two workers is this one
    two = generate_kidney(
        2, seed=4, workers=2, progress=False, num_anatomies=1, mesh_dir=kidney_cache
    )
    assert set(np.unique(two.sequence_id)) == {0, 1} and two.metadata["timing"]["workers"] == 2
    first = two.sequence_id == 0
    for name, value in ds._rows().items():
        np.testing.assert_array_equal(value, getattr(two, name)[first], err_msg=name)


def test_dynamic_sweep_turns_back_where_the_force_passes_the_range() -> None:
    # A low range so that the sweeps toward the held probe pass it (seed 4: two of three).
    limit, bends = 0.2, (120.0,)
    kwargs = {"seed": 4, "workers": 1, "initial_bends_deg": bends, "max_force_n": limit, **FAST}
    turn = generate_dynamic(3, sweep="turn-back", **kwargs)
    full = generate_dynamic(3, sweep="full", **kwargs)
    assert turn.metadata["generator"]["sweep"] == "turn-back"
    passed = 0
    for k in range(3):
        t, f = turn.sequence_id == k, full.sequence_id == k
        bend, force = turn.actuators[t, 2], turn.force_n[t]
        above = np.flatnonzero(force > limit)
        # At most one row past the range per leg, and each is where its leg ends: the next row
        # bends back toward the initial bend, or the trajectory stops there.
        assert len(above) <= 2
        for i in above:
            if i + 1 < len(bend):
                assert abs(bend[i + 1]) < abs(bend[i])
        # Turning back only cuts the full sweep short: the same rows up to the turn.
        n = int(above[0]) + 1 if len(above) else int(t.sum())
        for name, value in turn.subset(t)._rows().items():
            np.testing.assert_array_equal(value[:n], getattr(full.subset(f), name)[:n])
        # The full sweep always reaches 270 deg, however hard it presses.
        assert np.max(np.abs(full.actuators[f, 2])) == pytest.approx(1.5 * math.pi)
        passed += int(np.sum(full.force_n[f] > limit) > len(above))
    assert passed == 2
    with pytest.raises(ValueError, match="sweep must be one of"):
        generate_dynamic(1, sweep="half", **kwargs)


def test_dynamic_is_identical_for_any_worker_count(dynamic_set: StrainDataset) -> None:
    two = generate_dynamic(2, seed=2, workers=2, initial_bends_deg=(185.0,), **FAST)
    _assert_same(dynamic_set, two)
    assert two.metadata["timing"]["workers"] == 2


# ---------------------------------------------------------------------- files
def test_save_load_round_trip_is_identical(static_set: StrainDataset, tmp_path: Path) -> None:
    path = static_set.save(tmp_path / "sub" / "static.npz")
    assert path.exists() and not list(path.parent.glob("*.tmp"))
    loaded = StrainDataset.load(path)
    _assert_same(static_set, loaded)
    assert loaded.metadata == static_set.metadata
    assert loaded.strains_ue.dtype == np.float32 and loaded.contact.dtype == np.bool_


def _rewrite(source: Path, target: Path, edit) -> Path:
    with np.load(source, allow_pickle=False) as archive:
        entries = {name: archive[name] for name in archive.files}
    edit(entries)
    with open(target, "wb") as stream:
        np.savez_compressed(stream, **entries)
    return target


def test_load_rejects_corrupt_files(static_set: StrainDataset, tmp_path: Path) -> None:
    good = static_set.save(tmp_path / "good.npz")
    data = good.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="corrupt"):
        StrainDataset.load(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a data set at all")
    with pytest.raises(ValueError, match=r"corrupt|unreadable"):
        StrainDataset.load(garbage)

    def old_version(entries: dict) -> None:
        meta = json.loads(str(entries["metadata_json"][()]))
        meta["format_version"] = FORMAT_VERSION + 1
        entries["metadata_json"] = np.array(json.dumps(meta))

    with pytest.raises(ValueError, match="format_version"):
        StrainDataset.load(_rewrite(good, tmp_path / "version.npz", old_version))
    with pytest.raises(ValueError, match="force_n"):
        StrainDataset.load(_rewrite(good, tmp_path / "missing.npz", lambda e: e.pop("force_n")))
    with pytest.raises(ValueError, match="metadata_json"):
        StrainDataset.load(
            _rewrite(good, tmp_path / "nometa.npz", lambda e: e.pop("metadata_json"))
        )

    def bad_shape(entries: dict) -> None:
        entries["tip_mm"] = entries["tip_mm"][:-1]

    with pytest.raises(ValueError, match="tip_mm"):
        StrainDataset.load(_rewrite(good, tmp_path / "shape.npz", bad_shape))

    def non_finite(entries: dict) -> None:
        entries["curvature_per_m"] = entries["curvature_per_m"].copy()
        entries["curvature_per_m"][0, 0] = np.nan

    with pytest.raises(ValueError, match=r"curvature_per_m.*non-finite"):
        StrainDataset.load(_rewrite(good, tmp_path / "nan.npz", non_finite))

    def other_layout(entries: dict) -> None:
        entries["node_arc_mm"] = entries["node_arc_mm"] + 1.0

    with pytest.raises(ValueError, match="layout"):
        StrainDataset.load(_rewrite(good, tmp_path / "layout.npz", other_layout))
    with pytest.raises(FileNotFoundError):
        StrainDataset.load(tmp_path / "nowhere.npz")
    assert zipfile.is_zipfile(good)  # the good file was never touched


# ---------------------------------------------------------------------- split / subset / concat
def test_split_keeps_sequences_whole(dynamic_set: StrainDataset, static_set: StrainDataset) -> None:
    train, test = dynamic_set.split(0.5, np.random.default_rng(0))
    assert len(train) + len(test) == len(dynamic_set)
    assert not set(train.sequence_id) & set(test.sequence_id)
    assert len(train) > 0 and len(test) > 0
    train, test = static_set.split(0.75, np.random.default_rng(1))
    assert (len(train), len(test)) == (12, 4)
    assert not set(train.sequence_id) & set(test.sequence_id)
    again, _ = static_set.split(0.75, np.random.default_rng(1))
    np.testing.assert_array_equal(train.sequence_id, again.sequence_id)
    with pytest.raises(ValueError, match="fraction"):
        static_set.split(1.0, np.random.default_rng(0))


def test_subset_and_concatenate(static_set: StrainDataset, dynamic_set: StrainDataset) -> None:
    part = static_set.subset(static_set.contact)
    assert len(part) == int(static_set.contact.sum()) and part.contact.all()
    picked = static_set.subset([3, 1])
    np.testing.assert_array_equal(picked.force_n, static_set.force_n[[3, 1]])
    both = StrainDataset.concatenate([static_set, dynamic_set])
    assert len(both) == len(static_set) + len(dynamic_set)
    assert both.num_sequences == static_set.num_sequences + dynamic_set.num_sequences
    assert both.kind == "mixed" and len(both.metadata["parts"]) == 2
    with pytest.raises(ValueError, match="at least one"):
        StrainDataset.concatenate([])


def test_constructor_names_the_bad_field(static_set: StrainDataset) -> None:
    rows = static_set._rows()
    rows["force_n"] = rows["force_n"][:-1]
    with pytest.raises(ValueError, match="force_n"):
        StrainDataset(**rows, node_arc_mm=static_set.node_arc_mm)


# ---------------------------------------------------------------------- CLI
def test_cli_rejects_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main_dataset(["static", "--out", "x.npz", "--samples", "-3"])
    assert "positive integer" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_dataset(["bogus", "--out", "x.npz"])
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_dataset(["static"])
    assert "--out" in capsys.readouterr().err
    args = build_parser().parse_args(["dynamic", "--out", "d.npz", "--workers", "2"])
    assert args.kind == "dynamic" and args.workers == 2


def test_cli_generates_and_saves(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.npz"
    code = main_dataset(
        ["static", "--out", str(out), "--samples", "2", "--workers", "1", "--no-progress"]
    )
    assert code == 0 and len(StrainDataset.load(out)) == 2
    assert json.loads(capsys.readouterr().out)["stats"]["rows"] == 2
    assert not StrainDataset.load(out).in_situ_strains
    flagged = tmp_path / "in_situ.npz"
    argv = ["static", "--out", str(flagged), "--samples", "2", "--workers", "1", "--no-progress"]
    assert main_dataset([*argv, "--in-situ-calibration"]) == 0
    assert StrainDataset.load(flagged).in_situ_strains


# ---------------------------------------------------------------------- one device, waypoints
def test_device_seed_gives_one_device_for_every_sample() -> None:
    from estimators.data.generation import _settings
    from estimators.data.protocols import SimulationProtocol
    from fbg_env.sensing.calibration import Calibration
    from fbg_env.sensing.fiber_layout import FiberLayout

    one = generate_static(3, seed=5, workers=1, device_seed=7, **FAST)
    many = generate_static(3, seed=5, workers=1, **FAST)
    assert one.metadata["generator"]["device_seed"] == 7
    # the same setups (bend, probe, temperature) measured by another device: other strains
    np.testing.assert_array_equal(one.tip_mm, many.tip_mm)
    assert not np.allclose(one.strains_ue, many.strains_ue)
    # the protocol's sensor keeps the seeded device through resets
    protocol = SimulationProtocol(
        _settings("static", None, 1e-3, 0.5, 90.0, 0.3, 0.8, device_seed=7)
    )
    try:
        expected = Calibration.from_device_seed(FiberLayout(), 7)
        for seed in (0, 1):
            protocol.sensor.reset(np.random.default_rng(seed))
            np.testing.assert_array_equal(protocol.sensor.calibration.transfer, expected.transfer)
    finally:
        protocol.close()
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="device_seed must be an int >= 0 or None"):
            generate_static(1, seed=0, workers=1, device_seed=bad, **FAST)


def test_in_situ_calibration_measures_the_same_setups_corrected() -> None:
    """``in_situ_calibration=True``: the same setups and labels (the routine draws from a child
    generator), strains corrected toward the nominal device's, and the flag in the metadata and
    on the data set; concatenating it with raw strains is refused for training."""
    raw = generate_static(3, seed=5, workers=1, **FAST)
    fixed = generate_static(3, seed=5, workers=1, in_situ_calibration=True, **FAST)
    assert fixed.metadata["generator"]["in_situ"] is True and fixed.in_situ_strains
    assert not raw.in_situ_strains
    for name in ("tip_mm", "force_n", "curvature_vector_per_m", "temperature_c"):
        np.testing.assert_array_equal(getattr(fixed, name), getattr(raw, name), err_msg=name)
    assert not np.allclose(fixed.strains_ue, raw.strains_ue)
    assert StrainDataset.concatenate([fixed, fixed]).in_situ_strains
    with pytest.raises(ValueError, match="with and without the in-situ"):
        _ = StrainDataset.concatenate([fixed, raw]).in_situ_strains
    with pytest.raises(ValueError, match="in_situ_calibration must be a bool"):
        generate_static(1, seed=0, workers=1, in_situ_calibration="yes", **FAST)


def test_kidney_waypoints_roam_the_actuator_range_and_back_off_at_the_limit(
    kidney_cache: Path,
) -> None:
    ds = generate_kidney(
        2,
        seed=4,
        workers=1,
        progress=False,
        num_anatomies=1,
        mesh_dir=kidney_cache,
        motion="waypoints",
        num_waypoints=4,
        turn_back_force_n=0.2,
    )
    assert ds.metadata["generator"]["motion"] == "waypoints"
    insertion, roll, bend = ds.actuators.T
    # beyond the sweeps' 20-40 mm and +-60 deg: the whole insertion range and any roll
    assert insertion.min() < 20.0 and insertion.max() > 20.0
    assert np.max(np.abs(roll)) > math.radians(60.0)
    assert np.max(np.abs(bend)) > math.radians(90.0)
    # every step over the turn-back force is followed by a retreat of the insertion drive
    over = np.flatnonzero(ds.force_n > 0.2)
    assert over.size > 0
    for row in over:
        later = np.flatnonzero(
            (ds.sequence_id == ds.sequence_id[row]) & (ds.time_index > ds.time_index[row])
        )[:20]
        if later.size and insertion[row] > 3.0:
            assert insertion[later].min() < insertion[row] - 1.0
    # every contact is recorded, not just the dominant one: the tip on a wall with the shaft
    # on the sheath's lip, or on a second wall
    assert ds.contacts_recorded
    several = ds.contact_forces_n[:, 1] > 0.0
    assert several.sum() > len(ds) // 10
    apart = np.abs(ds.contact_arcs_mm[several, 1] - ds.contact_arcs_mm[several, 0])
    assert np.median(apart) > 10.0
    assert np.all(ds.contact_forces_n[~ds.contact] == 0.0)
    # no wall meshes are built for data generation (SDF contact only)
    assert not list(kidney_cache.glob("*.obj"))
    with pytest.raises(ValueError, match="motion must be one of"):
        generate_kidney(1, seed=4, workers=1, progress=False, motion="spiral")
    with pytest.raises(ValueError, match="num_waypoints must be an int >= 1"):
        generate_kidney(1, seed=4, workers=1, progress=False, motion="waypoints", num_waypoints=0)


def test_dataset_cli_rejects_kidney_flags_for_other_kinds(tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        main_dataset(["static", "--out", str(tmp_path / "s.npz"), "--waypoints", "3"])


def test_dataset_cli_max_force_reaches_the_generator(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "strong.npz"
    argv = ["static", "--out", str(out), "--samples", "1", "--workers", "1", "--no-progress"]
    assert main_dataset([*argv, "--max-force", "1.2"]) == 0
    assert StrainDataset.load(out).metadata["generator"]["max_force_n"] == 1.2
    capsys.readouterr()
    with pytest.raises(SystemExit):  # the generator's range check, as a usage error
        main_dataset([*argv, "--max-force", "0"])
    assert "max_force_n must lie in (0, 5] N" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # kidney sets turn back at a force instead
        main_dataset(["kidney", "--out", str(tmp_path / "k.npz"), "--max-force", "1"])
    assert "--max-force applies to static and dynamic sets" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_dataset([*argv, "--sweep", "full"])
    assert "--sweep applies to dynamic sets only" in capsys.readouterr().err
    dynamic = ["dynamic", "--out", str(out), "--samples", "1", "--workers", "1", "--no-progress"]
    assert main_dataset([*dynamic, "--sweep", "full"]) == 0
    assert StrainDataset.load(out).metadata["generator"]["sweep"] == "full"


def test_load_datasets_concatenates_files_in_order(
    static_set: StrainDataset, dynamic_set: StrainDataset, tmp_path: Path
) -> None:
    from estimators.data import load_datasets

    a = static_set.save(tmp_path / "a.npz")
    b = dynamic_set.save(tmp_path / "b.npz")
    _assert_same(load_datasets(str(a)), static_set)
    both = load_datasets([a, b])
    _assert_same(both, StrainDataset.concatenate([static_set, dynamic_set]))
    assert both.kind == "mixed" and both.num_sequences == 16 + 2
    with pytest.raises(ValueError, match="need at least one path"):
        load_datasets([])
