"""The observation types (make_observation) on hand-built estimates: every block's value and
sign, clipping, layout, and decode as the inverse of encode.

The expected vectors are written out by hand from the table in ``fbg_env.envs.observation``; the
estimate is a plain namespace, so nothing of the estimators package is involved.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from fbg_env.envs.observation import (
    EstimatedObservation,
    ObservationBuilder,
    ObservationScales,
    RawStrainObservation,
    make_observation,
)
from fbg_env.sim.scope_config import ScopeConfig

SCOPE = ScopeConfig()  # tube 120 mm, insertion 0..60 mm, bend limit 1.5 pi
M = 16  # with the default 8 bins: two nodes per bin


def estimate(**overrides) -> SimpleNamespace:
    """A batch of two rows; row 1 carries the values under test, row 0 decoys."""
    nodes = np.zeros((2, M, 3))
    nodes[1, -1] = [12.0 - 3.0, -24.0 - 4.0, 60.0]  # tip - (3, 4, 0): direction (0.6, 0.8, 0)
    kappa = np.zeros((2, M))
    phi = np.zeros((2, M))
    # bin 0: (30, 0) twice; bin 1: 60 toward +y; bin 2: 30 and 90 toward -x;
    # bin 3: 150 toward -y and 0; bins 4..7: a 45 deg bend of 15*sqrt(2) (components 15, 15).
    kappa[1, :8] = [30, 30, 60, 60, 30, 90, 150, 0]
    phi[1, :8] = [0, 0, math.pi / 2, math.pi / 2, math.pi, math.pi, -math.pi / 2, 0.0]
    kappa[1, 8:] = 15.0 * math.sqrt(2.0)
    phi[1, 8:] = math.pi / 4
    values = {
        "node_positions_mm": nodes,
        "tip_mm": np.array([[1.0, 1.0, 1.0], [12.0, -24.0, 60.0]]),
        "curvature_per_m": kappa,
        "bend_direction_rad": phi,
        "force_n": np.array([9.0, 0.5]),
        "force_location_mm": np.array([9.0, 90.0]),
        "contact": np.array([False, True]),
    }
    values.update(overrides)
    return SimpleNamespace(**values)


TARGET_BASE = np.array([42.0, -24.0, 90.0])  # target - tip = (30, 0, 30)
ACTUATORS = np.array([0.1, -0.5, 0.3])


def test_every_estimate_block_has_its_value_and_sign() -> None:
    builder = make_observation("estimate", M, SCOPE)
    obs = builder.from_estimate(estimate(), 1, TARGET_BASE, ACTUATORS)
    profile = [0.2, 0.0, 0.0, 0.4, -0.4, 0.0, 0.0, -0.5] + [0.1, 0.1] * 4
    expected = np.array(
        [
            *[0.1, -0.2, 0.5],  # tip / 120 mm
            *[0.6, 0.8, 0.0],  # unit tip direction
            *profile,  # mean (kappa cos phi, kappa sin phi) per bin / 150 1/m
            *[0.25, 0.75, 1.0],  # 0.5 N / 2 N, 90 mm / 120 mm, contact
            *[0.2, 0.0, 0.2],  # (target - tip) / 150 mm
            *[0.1, -0.5, 0.3],  # actuators as given
        ]
    )
    assert obs.dtype == np.float32 and obs.shape == (builder.size,) == (31,)
    np.testing.assert_allclose(obs, expected, atol=1e-6)
    parts = builder.slices()
    np.testing.assert_allclose(obs[parts["target_relative"]], [0.2, 0.0, 0.2], atol=1e-7)
    np.testing.assert_allclose(obs[parts["force"]], [0.25])


def test_custom_scales_divide_each_block() -> None:
    scales = ObservationScales(
        curvature_scale_per_m=300.0, force_scale_n=1.0, target_scale_mm=60.0, curvature_bins=4
    )
    builder = make_observation("estimate", M, SCOPE, scales)
    obs = builder.from_estimate(estimate(), 1, TARGET_BASE, ACTUATORS)
    # four nodes per bin: bin 0 = mean of (30,0),(30,0),(0,60),(0,60); bin 1 = (-30,0),(-90,0),
    # (0,-150),(0,0); bins 2, 3 = (15, 15); all / 300.
    profile = [0.05, 0.1, -0.1, -0.125, 0.05, 0.05, 0.05, 0.05]
    expected = [0.1, -0.2, 0.5, 0.6, 0.8, 0.0, *profile, 0.5, 0.75, 1.0, 0.5, 0.0, 0.5]
    np.testing.assert_allclose(obs[:-3], expected, atol=1e-6)
    assert builder.size == 3 + 3 + 8 + 3 + 3 + 3


def test_values_are_clipped_to_the_space_and_nan_force_reads_zero() -> None:
    builder = make_observation("estimate", M, SCOPE)
    est = estimate(
        tip_mm=np.array([[0.0, 0.0, 0.0], [500.0, -500.0, 60.0]]),
        force_n=np.array([0.0, 7.0]),
        force_location_mm=np.array([0.0, -5.0]),
    )
    est.node_positions_mm[1, -1] = [500.0, -500.0, 50.0]
    obs = builder.from_estimate(est, 1, np.array([-1000.0, 1000.0, 0.0]), np.array([2, -2, 0]))
    parts = builder.slices()
    np.testing.assert_array_equal(obs[parts["tip_position"]], [1.0, -1.0, 0.5])
    np.testing.assert_array_equal(obs[parts["force"]], [1.0])
    np.testing.assert_array_equal(obs[parts["force_location"]], [0.0])
    np.testing.assert_allclose(obs[parts["target_relative"]], [-1.0, 1.0, -0.4], atol=1e-7)
    np.testing.assert_array_equal(obs[parts["actuators"]], [1.0, -1.0, 0.0])
    nan_force = estimate(force_n=np.array([np.nan, np.nan]), force_location_mm=np.full(2, np.nan))
    obs = builder.from_estimate(nan_force, 1, TARGET_BASE, ACTUATORS)
    np.testing.assert_array_equal(obs[parts["force"]], [0.0])
    np.testing.assert_array_equal(obs[parts["force_location"]], [0.0])
    assert builder.space.contains(obs)


def test_a_tip_on_the_last_node_points_along_z() -> None:
    builder = make_observation("estimate", M, SCOPE)
    est = estimate()
    est.node_positions_mm[1, -1] = est.tip_mm[1]
    obs = builder.from_estimate(est, 1, TARGET_BASE, ACTUATORS)
    np.testing.assert_array_equal(obs[builder.slices()["tip_direction"]], [0.0, 0.0, 1.0])


def test_raw_observation_scales_strains_and_measures_the_target_from_the_base() -> None:
    builder = make_observation("raw", 4, SCOPE)
    strains = np.array([3000.0, -6000.0, np.nan, 9000.0])
    obs = builder.from_strains(strains, np.array([75.0, -15.0, 300.0]), ACTUATORS)
    expected = [0.5, -1.0, 0.0, 1.0, 0.5, -0.1, 1.0, 0.1, -0.5, 0.3]
    np.testing.assert_allclose(obs, expected, atol=1e-7)
    assert list(builder.blocks) == ["strains", "target_relative", "actuators"]
    assert builder.size == 10
    custom = make_observation("raw", 4, SCOPE, ObservationScales(strain_scale_ue=1000.0))
    obs = custom.from_strains(np.array([500.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    assert obs[0] == pytest.approx(0.5)


def test_actuator_block_maps_the_ranges_to_plus_minus_one() -> None:
    builder = make_observation("estimate", M, SCOPE)
    low, high = SCOPE.insertion_range_mm
    np.testing.assert_allclose(builder.actuator_block(low, 0.0, 0.0), [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(builder.actuator_block(high, math.pi, 1.5 * math.pi), [1, 1, 1])
    np.testing.assert_allclose(
        builder.actuator_block(0.75 * high + 0.25 * low, -math.pi / 2, -0.75 * math.pi),
        [0.5, -0.5, -0.5],
    )
    other = make_observation(
        "estimate", M, ScopeConfig(insertion_range_mm=(10.0, 30.0), max_bend_rad=math.pi)
    )
    np.testing.assert_allclose(other.actuator_block(25.0, 0.0, math.pi / 4), [0.5, 0.0, 0.25])


def test_space_bounds_and_block_layout() -> None:
    builder = make_observation("estimate", 40, SCOPE)
    assert builder.size == 31
    names = [
        "tip_position",
        "tip_direction",
        "curvature_profile",
        "force",
        "force_location",
        "contact",
        "target_relative",
        "actuators",
    ]
    assert list(builder.slices()) == names
    starts = [s.start for s in builder.slices().values()]
    assert starts == [0, 3, 6, 22, 23, 24, 25, 28]
    low = np.full(31, -1.0, dtype=np.float32)
    low[22:25] = 0.0
    np.testing.assert_array_equal(builder.space.low, low)
    np.testing.assert_array_equal(builder.space.high, np.ones(31, dtype=np.float32))
    assert builder.space.dtype == np.float32
    raw = make_observation("raw", 40, SCOPE)
    assert raw.size == 46
    np.testing.assert_array_equal(raw.space.low, np.full(46, -1.0, dtype=np.float32))
    with pytest.raises(ValueError, match=r"^observation kind must be 'estimate' or 'raw', got "):
        make_observation("strains", 40, SCOPE)


def test_default_scales_are_the_documented_ones() -> None:
    s = ObservationScales()
    assert (s.curvature_scale_per_m, s.force_scale_n, s.target_scale_mm) == (150.0, 2.0, 150.0)
    assert (s.strain_scale_ue, s.curvature_bins) == (6000.0, 8)
    assert make_observation("estimate", M, SCOPE).scales == s


def test_non_finite_values_map_to_zero_or_the_bound_of_their_sign() -> None:
    builder = make_observation("estimate", M, SCOPE)
    est = estimate(tip_mm=np.array([[0.0, 0.0, 0.0], [np.nan, np.inf, -np.inf]]))
    est.node_positions_mm[1, -1] = [0.0, 0.0, 0.0]
    obs = builder.from_estimate(est, 1, np.zeros(3), ACTUATORS)
    parts = builder.slices()
    np.testing.assert_array_equal(obs[parts["tip_position"]], [0.0, 1.0, -1.0])
    np.testing.assert_array_equal(obs[parts["target_relative"]], [0.0, -1.0, 1.0])
    assert np.all(np.isfinite(obs)) and builder.kind == "estimate"
    raw = make_observation("raw", 3, SCOPE)
    obs = raw.from_strains(np.array([np.nan, np.inf, -np.inf]), np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(obs[:3], [0.0, 1.0, -1.0])
    assert raw.kind == "raw"


@pytest.mark.parametrize(
    ("offset", "direction"),
    [
        ((0.5, 0.0, 0.0), (1.0, 0.0, 0.0)),  # a short last interval is still normalised
        ((0.0, -2e-9, 0.0), (0.0, -1.0, 0.0)),  # just above the 1e-9 mm threshold
        ((1e-9, 0.0, 0.0), (0.0, 0.0, 1.0)),  # at the threshold: the default +z
    ],
)
def test_tip_direction_threshold(offset, direction) -> None:
    builder = make_observation("estimate", M, SCOPE)
    est = estimate(tip_mm=np.array([[0.0, 0.0, 0.0], offset]))
    est.node_positions_mm[1, -1] = 0.0  # tip - last node is exactly ``offset``
    obs = builder.from_estimate(est, 1, TARGET_BASE, ACTUATORS)
    np.testing.assert_allclose(obs[builder.slices()["tip_direction"]], direction, atol=1e-7)


def test_decode_inverts_encode_in_physical_units() -> None:
    builder = make_observation("estimate", M, SCOPE)
    assert isinstance(builder, EstimatedObservation)
    est = estimate()
    obs = builder.encode(np.zeros(M), est, TARGET_BASE, ACTUATORS, index=1)
    np.testing.assert_array_equal(obs, builder.from_estimate(est, 1, TARGET_BASE, ACTUATORS))
    seen = builder.decode(obs)
    np.testing.assert_allclose(seen.tip_mm, est.tip_mm[1], atol=1e-4)
    np.testing.assert_allclose(seen.target_base_mm, TARGET_BASE, atol=1e-4)
    assert seen.force_n == pytest.approx(float(est.force_n[1]), abs=1e-6)
    assert seen.contact == bool(est.contact[1])
    low, high = SCOPE.insertion_range_mm
    expected_insertion = low + 0.5 * (ACTUATORS[0] + 1.0) * (high - low)
    assert seen.insertion_mm == pytest.approx(expected_insertion, abs=1e-4)
    assert seen.roll_rad == pytest.approx(ACTUATORS[1] * np.pi, abs=1e-6)
    assert seen.bend_rad == pytest.approx(ACTUATORS[2] * SCOPE.max_bend_rad, abs=1e-6)
    assert seen.strains_ue is None
    with pytest.raises(ValueError, match=r"shape \(31,\)"):
        builder.decode(np.zeros(30))
    with pytest.raises(TypeError, match="needs an Estimate"):
        builder.encode(np.zeros(M), None, TARGET_BASE, ACTUATORS)


def test_raw_decode_gives_strains_and_target() -> None:
    raw = make_observation("raw", 4, SCOPE)
    assert isinstance(raw, RawStrainObservation)
    strains = np.array([100.0, -200.0, 0.0, 3000.0])
    obs = raw.encode(strains, None, np.array([75.0, -15.0, 30.0]), np.zeros(3))
    seen = raw.decode(obs)
    np.testing.assert_allclose(seen.strains_ue, strains, atol=1e-3)
    np.testing.assert_allclose(seen.target_base_mm, [75.0, -15.0, 30.0], atol=1e-4)
    assert seen.tip_mm is None and seen.force_n is None


def test_factory_arguments_are_checked() -> None:
    with pytest.raises(TypeError, match="ScopeConfig, got object"):
        make_observation("estimate", M, object())
    for nodes in (0, 2.5, True):
        with pytest.raises(ValueError, match="num_nodes must be an int >= 1"):
            make_observation("estimate", nodes, SCOPE)
    with pytest.raises(TypeError, match="ObservationScales, got dict"):
        make_observation("estimate", M, SCOPE, scales={"force_scale_n": 1.0})
    with pytest.raises(ValueError, match="force_scale_n"):
        ObservationScales(force_scale_n=0.0)
    for bins in (0, 1.5, True):
        with pytest.raises(ValueError, match="curvature_bins must be an int >= 1"):
            ObservationScales(curvature_bins=bins)
    with pytest.deprecated_call():
        assert ObservationBuilder("raw", 4, SCOPE).kind == "raw"
    with pytest.warns(
        DeprecationWarning, match=r"^ObservationBuilder is deprecated; use .*\.make_o"
    ):
        built = ObservationBuilder("estimate", M, SCOPE, ObservationScales(force_scale_n=1.0))
    assert isinstance(built, EstimatedObservation)
    assert built.num_nodes == M and built.scope is SCOPE and built.scales.force_scale_n == 1.0


def test_decode_gives_every_estimated_block_back() -> None:
    builder = make_observation("estimate", M, SCOPE)
    est = estimate()
    seen = builder.decode(builder.encode(np.zeros(M), est, TARGET_BASE, ACTUATORS, index=1))
    np.testing.assert_allclose(seen.tip_direction, [0.6, 0.8, 0.0], atol=1e-6)
    # Row 1's bins (see estimate()): their mean (c_x, c_y), 1/m.
    bins = [(30, 0), (0, 60), (-60, 0), (0, -75), (15, 15), (15, 15), (15, 15), (15, 15)]
    assert seen.curvature_profile_per_m.shape == (8, 2)
    np.testing.assert_allclose(seen.curvature_profile_per_m, bins, atol=1e-4)
    assert seen.force_location_mm == pytest.approx(90.0, abs=1e-4)


def test_encode_reads_row_0_unless_told() -> None:
    builder = make_observation("estimate", M, SCOPE)
    est = estimate()
    first = builder.encode(np.zeros(M), est, TARGET_BASE, ACTUATORS)
    np.testing.assert_array_equal(first, builder.from_estimate(est, 0, TARGET_BASE, ACTUATORS))
    assert not np.array_equal(first, builder.from_estimate(est, 1, TARGET_BASE, ACTUATORS))


def test_insertion_decodes_over_a_range_that_does_not_start_at_zero() -> None:
    scope = ScopeConfig(insertion_range_mm=(10.0, 70.0))
    raw = make_observation("raw", 4, scope)
    block = raw.actuator_block(25.0, 0.5, 1.0)
    assert block[0] == pytest.approx(2.0 * 15.0 / 60.0 - 1.0)
    seen = raw.decode(raw.encode(np.zeros(4), None, np.zeros(3), block))
    assert seen.insertion_mm == pytest.approx(25.0, abs=1e-5)


def test_raw_observation_reads_a_nan_target_as_zero_in_float32() -> None:
    raw = make_observation("raw", 4, SCOPE)
    obs = raw.encode(np.array([np.nan, 600.0, 0.0, 0.0]), None, np.array([np.nan, 15.0, 0.0]),
                     np.array([0.5, np.nan, 0.0]))  # fmt: skip
    assert obs.dtype == np.float32
    np.testing.assert_array_equal(obs[:4], np.float32([0.0, 0.1, 0.0, 0.0]))
    np.testing.assert_array_equal(obs[4:7], np.float32([0.0, 0.1, 0.0]))
    np.testing.assert_array_equal(obs[7:], np.float32([0.5, 0.0, 0.0]))


def test_sizes_and_bins_at_their_limits() -> None:
    assert make_observation("estimate", 1, SCOPE).size == 15 + 2 * 8
    assert make_observation("raw", 1, SCOPE).size == 1 + 3 + 3
    one = make_observation("estimate", M, SCOPE, ObservationScales(curvature_bins=1))
    assert one.blocks["curvature_profile"] == 2


# ---------------------------------------------------------------------------- force profile
def _with_distribution(distribution: np.ndarray) -> SimpleNamespace:
    """:func:`estimate` whose row 1 has ``distribution`` (M,) N, row 0 a decoy of 5 N."""
    return estimate(force_distribution_n=np.stack([np.full(M, 5.0), distribution]))


def test_force_profile_is_the_largest_value_per_bin_appended_after_the_actuators() -> None:
    plain = make_observation("estimate", M, SCOPE)
    profiled = make_observation("estimate", M, SCOPE, ObservationScales(force_profile_bins=4))
    distribution = np.zeros(M)  # 4 bins of 4 nodes: 0-3, 4-7, 8-11, 12-15
    distribution[[1, 2]] = [0.1, 0.3]  # bin 0: its largest, 0.3 N
    distribution[9] = 0.5  # bin 2
    distribution[12:] = [0.2, 0.4, 0.6, 0.8]  # bin 3: the last node, 0.8 N
    est = _with_distribution(distribution)
    obs = profiled.from_estimate(est, 1, TARGET_BASE, ACTUATORS)
    assert list(profiled.blocks)[-1] == "force_profile" and profiled.size == plain.size + 4
    assert profiled.slices()["force_profile"] == slice(31, 35)
    # the blocks before the profile are the plain layout's bits
    assert obs[:31].tobytes() == plain.from_estimate(est, 1, TARGET_BASE, ACTUATORS).tobytes()
    np.testing.assert_allclose(obs[31:], [0.15, 0.0, 0.25, 0.4], atol=1e-7)  # / 2 N
    np.testing.assert_allclose(profiled.decode(obs).force_profile_n, [0.3, 0.0, 0.5, 0.8])
    assert plain.decode(obs[:31]).force_profile_n is None
    assert profiled.space.contains(obs)
    np.testing.assert_array_equal(profiled.space.low[31:], 0.0)


def test_force_profile_is_clipped_and_reads_nan_as_zero() -> None:
    profiled = make_observation("estimate", M, SCOPE, ObservationScales(force_profile_bins=2))
    distribution = np.zeros(M)
    distribution[0] = 3.0  # 1.5x the 2 N scale
    distribution[8:] = np.nan  # an estimator without force
    obs = profiled.from_estimate(_with_distribution(distribution), 1, TARGET_BASE, ACTUATORS)
    np.testing.assert_array_equal(obs[-2:], [1.0, 0.0])
    negative = profiled.from_estimate(_with_distribution(-np.ones(M)), 1, TARGET_BASE, ACTUATORS)
    np.testing.assert_array_equal(negative[-2:], [0.0, 0.0])


def test_force_profile_rows_are_the_single_encodings_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    profiled = make_observation("estimate", M, SCOPE, ObservationScales(force_profile_bins=5))
    est = estimate(
        force_distribution_n=rng.uniform(0.0, 2.5, (2, M)),
        force_n=np.array([0.3, 0.5]),
    )
    rows = np.array([1, 0, 1])
    targets = rng.normal(0.0, 40.0, (3, 3))
    actuators = rng.uniform(-1.0, 1.0, (3, 3))
    batch = profiled.encode_rows(None, est, targets, actuators, rows)
    for i, row in enumerate(rows):
        one = profiled.encode(None, est, targets[i], actuators[i], int(row))
        assert batch[i].tobytes() == one.tobytes()


def test_force_profile_bins_are_checked() -> None:
    for bad in (-1, 1.5, True, "4"):
        with pytest.raises(ValueError, match="force_profile_bins must be an int >= 0"):
            ObservationScales(force_profile_bins=bad)
    with pytest.raises(ValueError, match="at most num_nodes=16"):
        make_observation("estimate", M, SCOPE, ObservationScales(force_profile_bins=M + 1))
    assert (
        make_observation("estimate", M, SCOPE, ObservationScales(force_profile_bins=M)).size
        == 31 + M
    )
    with pytest.raises(ValueError, match="'raw' observation has no force profile"):
        make_observation("raw", M, SCOPE, ObservationScales(force_profile_bins=2))


# ------------------------------------------------ the batched encoders (the native vector env's)
def _random_estimate(rng: np.random.Generator, batch: int) -> SimpleNamespace:
    """Estimates over and beyond every block's bounds (clipping), NaN forces included."""
    nodes = rng.normal(0.0, 40.0, (batch, M, 3))
    force = rng.uniform(-0.5, 3.0, batch)
    force[0] = np.nan  # reads as no force
    return SimpleNamespace(
        node_positions_mm=nodes,
        tip_mm=nodes[:, -1] + rng.normal(0.0, 3.0, (batch, 3)),
        curvature_per_m=rng.uniform(0.0, 400.0, (batch, M)),
        bend_direction_rad=rng.uniform(-math.pi, math.pi, (batch, M)),
        force_n=force,
        force_location_mm=rng.uniform(-10.0, 150.0, batch),
        contact=rng.random(batch) < 0.5,
        force_distribution_n=rng.uniform(0.0, 2.5, (batch, M)),
    )


@pytest.mark.parametrize("insertion", [(0.0, 60.0), (10.0, 70.0)])
def test_actuator_rows_are_each_rows_actuator_block_bit_for_bit(insertion) -> None:
    rng = np.random.default_rng(11)
    scope = ScopeConfig(insertion_range_mm=insertion)
    builder = make_observation("estimate", M, scope)
    low, high = scope.insertion_range_mm
    states = np.column_stack(
        [
            rng.uniform(low - 5.0, high + 5.0, 9),
            rng.uniform(-4.0, 4.0, 9),
            rng.uniform(-scope.max_bend_rad, scope.max_bend_rad, 9),
        ]
    )
    states[0] = [low, 0.0, 0.0]
    states[1] = [high, np.pi, scope.max_bend_rad]
    states[2] = [0.75 * low + 0.25 * high, -np.pi, -scope.max_bend_rad]
    rows = builder.actuator_rows(states)
    assert rows.shape == (9, 3) and rows.dtype == np.float64
    for state, row in zip(states, rows, strict=True):
        assert row.tobytes() == builder.actuator_block(*state).tobytes()
    np.testing.assert_array_equal(rows[0], [-1.0, 0.0, 0.0])
    np.testing.assert_array_equal(rows[1], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(rows[2], [-0.5, -1.0, -1.0], rtol=1e-12)


def test_raw_rows_are_each_rows_encoding_bit_for_bit() -> None:
    rng = np.random.default_rng(12)
    builder = make_observation("raw", M, SCOPE)
    scales = builder.scales
    strains = rng.normal(0.0, 1.5 * scales.strain_scale_ue, (6, M))
    strains[2, 3] = np.nan  # a dead grating reads 0
    targets = rng.normal(0.0, 1.5 * scales.target_scale_mm, (6, 3))
    actuators = rng.uniform(-1.2, 1.2, (6, 3))
    batch = builder.encode_rows(strains, None, targets, actuators, np.arange(6))
    assert batch.shape == (6, builder.size) and batch.dtype == np.float32
    for i in range(6):
        one = builder.encode(strains[i], None, targets[i], actuators[i])
        assert batch[i].tobytes() == one.tobytes()
    sl = builder.slices()
    assert batch[2, sl["strains"]][3] == 0.0
    inside = np.abs(strains[1] / scales.strain_scale_ue) < 1.0
    np.testing.assert_allclose(
        batch[1, sl["strains"]][inside], (strains[1] / scales.strain_scale_ue)[inside], rtol=1e-6
    )
    assert np.all(np.abs(batch) <= 1.0)  # everything beyond the bounds is clipped
    assert np.any(np.abs(batch) == 1.0)


@pytest.mark.parametrize("bins", [0, 4])
def test_estimate_rows_are_each_rows_encoding_bit_for_bit(bins: int) -> None:
    rng = np.random.default_rng(13 + bins)
    builder = make_observation("estimate", M, SCOPE, ObservationScales(force_profile_bins=bins))
    est = _random_estimate(rng, 5)
    rows = np.array([4, 0, 2, 2, 1, 3])  # out of order, one row twice
    targets = rng.normal(0.0, 60.0, (6, 3))
    actuators = rng.uniform(-1.0, 1.0, (6, 3))
    batch = builder.encode_rows(None, est, targets, actuators, rows)
    assert batch.shape == (6, builder.size) and batch.dtype == np.float32
    for i, row in enumerate(rows):
        one = builder.encode(None, est, targets[i], actuators[i], int(row))
        assert batch[i].tobytes() == one.tobytes(), i
    sl = builder.slices()
    for name in set(sl) - {"target_relative", "actuators"}:  # the estimate's own blocks
        assert batch[2, sl[name]].tobytes() == batch[3, sl[name]].tobytes(), name
    assert batch[1, sl["force"]][0] == 0.0  # row 0's NaN force
    assert np.all(batch >= builder.space.low) and np.all(batch <= builder.space.high)
    with pytest.raises(TypeError, match="needs an Estimate"):
        builder.encode_rows(None, None, targets, actuators, rows)


def test_float32_inputs_encode_as_their_float64_values() -> None:
    """The encoders compute in float64 whatever the dtype of the strains, targets and actuator
    blocks (the env's are float64, a user's may be float32): the same bits as those inputs cast
    to float64 first."""
    rng = np.random.default_rng(14)
    raw = make_observation("raw", M, SCOPE)
    strains = rng.normal(0.0, 800.0, (4, M)).astype(np.float32)
    targets = rng.normal(0.0, 60.0, (4, 3)).astype(np.float32)
    actuators = rng.uniform(-1.0, 1.0, (4, 3)).astype(np.float32)
    cast = [a.astype(np.float64) for a in (strains, targets, actuators)]
    rows = raw.encode_rows(strains, None, targets, actuators, np.arange(4))
    assert rows.tobytes() == raw.encode_rows(cast[0], None, *cast[1:], np.arange(4)).tobytes()
    one = raw.encode(strains[1], None, targets[1], actuators[1])
    assert one.tobytes() == raw.encode(cast[0][1], None, cast[1][1], cast[2][1]).tobytes()
    builder = make_observation("estimate", M, SCOPE, ObservationScales(force_profile_bins=4))
    est = _random_estimate(rng, 4)  # an Estimate's arrays are float64; the targets are not
    rows = [3, 1]
    got = builder.encode_rows(None, est, targets[:2], actuators[:2], rows)
    want = builder.encode_rows(None, est, cast[1][:2], cast[2][:2], rows)
    assert got.tobytes() == want.tobytes()
    one = builder.encode(None, est, targets[0], actuators[0], 3)
    assert one.tobytes() == builder.encode(None, est, cast[1][0], cast[2][0], 3).tobytes()


def test_errors_name_what_was_expected() -> None:
    """Each error names the setting or the input it is about, from its first word."""
    builder = make_observation("estimate", M, SCOPE)
    needs = r"^an 'estimate' observation needs an Estimate, got None$"
    with pytest.raises(TypeError, match=needs):
        builder.encode(None, None, TARGET_BASE, ACTUATORS)
    with pytest.raises(TypeError, match=needs):
        builder.encode_rows(None, None, TARGET_BASE[None], ACTUATORS[None], np.zeros(1, int))
    with pytest.raises(ValueError, match=r"^ObservationScales\.curvature_bins must be an int"):
        ObservationScales(curvature_bins=0)
    with pytest.raises(ValueError, match=r"^ObservationScales\.force_profile_bins must be an int"):
        ObservationScales(force_profile_bins=-1)
    with pytest.raises(ValueError, match=r"^the 'raw' observation has no force profile \("):
        make_observation("raw", M, SCOPE, ObservationScales(force_profile_bins=2))
