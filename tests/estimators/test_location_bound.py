"""The Cramér-Rao bound of the contact location (estimators/evaluation/location_bound.py) and
its example script."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from estimators.data import StrainDataset, generate_dynamic, generate_static
from estimators.data.protocols import GeneratorSettings, SimulationProtocol
from estimators.evaluation.location_bound import (
    BEND_STEP_RAD,
    _bounds,
    _ideal,
    _jacobian,
    _replay_draws,
    static_location_bound,
)

FAST = {"settle_s": 0.3, "max_settle_s": 0.8, "progress": False}


@pytest.fixture(scope="module")
def static_set() -> StrainDataset:
    return generate_static(8, seed=11, workers=1, device_seed=0, contact_probability=1.0, **FAST)


def test_every_contact_row_is_replayed_from_its_seed(static_set: StrainDataset) -> None:
    """The replayed draws give the sample's bend and probe arc, and its noise-free strains plus
    its temperature strain leave residuals of the sensor's own noise (a chi-square per grating
    near 1; a wrong draw order or device would leave hundreds of µε)."""
    ds = static_set
    protocol = SimulationProtocol(GeneratorSettings.from_metadata(ds.metadata))
    seeds = np.random.SeedSequence(ds.metadata["seed"]).spawn(len(ds))
    u = protocol.sensor.noise.apparent_strain_ue_per_c
    try:
        for row in range(len(ds)):
            draw = _replay_draws(protocol, seeds[int(ds.sequence_id[row])])
            assert draw["bend"] == pytest.approx(float(ds.actuators[row, -1]), abs=1e-12)
            assert draw["arc"] == pytest.approx(float(ds.commanded_arc_mm[row]), abs=1e-12)
            strains, std = _ideal(protocol, draw["bend"], draw["arc"], draw["force"], draw["az"])
            residual = (ds.strains_ue[row] - strains - u * ds.temperature_c[row]) / std
            assert np.mean(residual**2) < 3.0
    finally:
        protocol.close()
    bound = static_location_bound(ds, progress=False)
    np.testing.assert_array_equal(bound.rows, np.flatnonzero(ds.contact))
    np.testing.assert_array_equal(bound.true_force_n, ds.force_n[ds.contact])


def test_bound_falls_as_one_over_force_and_nuisance_only_raises_it(
    static_set: StrainDataset,
) -> None:
    """For light contacts the strains are linear in the force, so the bound halves when the force
    doubles; not knowing bend, force and temperature can only raise it; a contact on the stiff
    shaft is placed worse than one on the soft bending section."""
    protocol = SimulationProtocol(GeneratorSettings.from_metadata(static_set.metadata))
    try:
        protocol.sensor.reset(np.random.default_rng(0))
        draw = {"bend": math.radians(60.0), "arc": 100.0, "force": 0.02, "az": math.pi}
        known, unknown = _bounds(protocol, draw)
        known_2, unknown_2 = _bounds(protocol, {**draw, "force": 0.04})
        assert known / known_2 == pytest.approx(2.0, rel=0.15)
        assert unknown / unknown_2 == pytest.approx(2.0, rel=0.15)
        assert unknown >= known and unknown_2 >= known_2
        shaft_known, _ = _bounds(protocol, {**draw, "arc": 40.0})
        assert shaft_known > 3.0 * known
        # the genie bound is sigma over the strains' slope along the arc: a forward difference of
        # 0.5 mm, taken here, gives the same (within one chain segment: no joint between)
        args = (draw["bend"], draw["arc"], draw["force"], draw["az"])
        here, std = _ideal(protocol, *args)
        ahead, _ = _ideal(protocol, draw["bend"], draw["arc"] + 0.5, draw["force"], draw["az"])
        slope = (ahead - here) / 0.5 / std
        assert known == pytest.approx(1.0 / np.sqrt(np.sum(slope**2)), rel=0.05)
    finally:
        protocol.close()


def test_a_sample_at_the_bend_limit_gets_a_one_sided_difference(
    static_set: StrainDataset,
) -> None:
    """The simulator clips the bend to the tendon's limit, so at the limit the bend derivative is
    the backward difference (a central one would be half of it)."""
    protocol = SimulationProtocol(GeneratorSettings.from_metadata(static_set.metadata))
    try:
        protocol.sensor.reset(np.random.default_rng(0))
        limit = protocol.sim.config.max_bend_rad
        draw = {"bend": limit, "arc": 100.0, "force": 0.1, "az": math.pi}
        derivatives, _ = _jacobian(protocol, draw)
        here, _ = _ideal(protocol, limit, 100.0, 0.1, math.pi)
        behind, _ = _ideal(protocol, limit - BEND_STEP_RAD, 100.0, 0.1, math.pi)
        np.testing.assert_allclose(derivatives[:, 2], (here - behind) / BEND_STEP_RAD, rtol=1e-9)
        assert np.all(np.isfinite(_bounds(protocol, draw)))
    finally:
        protocol.close()


def test_bound_checks_its_input(static_set: StrainDataset) -> None:
    dynamic = generate_dynamic(1, seed=2, workers=1, initial_bends_deg=(185.0,), **FAST)
    with pytest.raises(ValueError, match="static data set"):
        static_location_bound(dynamic, progress=False)
    with pytest.raises(ValueError, match="rows must index"):
        static_location_bound(static_set, rows=np.array([len(static_set)]), progress=False)


def test_location_bound_example_prints_its_table(static_set: StrainDataset, tmp_path, capsys):
    path = tmp_path / "static.npz"
    static_set.save(path)
    script = Path(__file__).resolve().parents[2] / "examples" / "location_bound.py"
    spec = importlib.util.spec_from_file_location("location_bound_example", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    figure = tmp_path / "bound.png"
    args = ["--data", str(path), "--all-rows", "--samples", "3", "--plot", str(figure)]
    shipped = Path(__file__).resolve().parents[2] / "estimators" / "pretrained" / "conv1d.pt"
    module.main([*args, "--estimators", "conv1d", "fc", "--checkpoint", f"mine={shipped}"])
    out = capsys.readouterr().out
    assert "conv1d on" in out and "fc on" in out and "(3 contacts)" in out
    blocks = {}  # one table per estimator, each opened by "<name> on <data> (...)"
    for line in out.splitlines():
        if " on " in line and line.endswith("contacts)"):
            current = blocks.setdefault(line.split(" on ")[0], [])
        elif not line.startswith("wrote"):
            current.append(line)
    assert set(blocks) == {"conv1d", "fc", "mine"}
    assert blocks["mine"] == blocks["conv1d"]  # the shipped file as a checkpoint: same scores
    assert blocks["fc"] != blocks["conv1d"]
    assert figure.stat().st_size > 10_000
    every = next(line for line in out.splitlines() if line.startswith("all"))
    assert every.split()[1] == "3"
    assert "node grid alone costs" in blocks["fc"][-1]
    with pytest.raises(SystemExit):
        module.main(["--data", str(path), "--estimators", "model"])
    assert "must be learned networks" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        module.main(["--data", str(path), "--checkpoint", f"mine={tmp_path / 'none.pt'}"])
    assert "NAME=PATH of an existing .pt file" in capsys.readouterr().err


def test_held_out_rows_index_the_held_out_split(static_set: StrainDataset) -> None:
    """``held_out_rows`` (what the example scores by default) are the indices of ``held_out``'s
    rows: the same rows, in the data set's order, and none of the training split's."""
    from estimators.pretrained_files import SPLIT_SEED, VALIDATION_FRACTION, held_out, held_out_rows

    rows = held_out_rows(static_set)
    held = held_out(static_set)
    assert rows.size == len(held) > 0 and np.all(np.diff(rows) > 0)
    np.testing.assert_array_equal(static_set.strains_ue[rows], held.strains_ue)
    train, _ = static_set.split(1.0 - VALIDATION_FRACTION, np.random.default_rng(SPLIT_SEED))
    assert not np.isin(static_set.sequence_id[rows], train.sequence_id).any()
