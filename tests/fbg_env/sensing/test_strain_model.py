"""The ideal helix strain model against closed forms written out here, term by term."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbg_env.sensing.calibration import Calibration
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.strain_model import (
    HelixStrainModel,
    helix_strain,
    ideal_strains,
    interpolation_matrix,
)
from fbg_env.sim.ground_truth import CurvatureProfile

R_T_M = 2.0e-3  # tube radius, m
PITCH_MM = 30.0
PSI = math.atan(2 * math.pi * 2.0 / PITCH_MM)
ETA = 0.02
NU = 0.49
KAPPA_MAX = 1000.0 / 7.5  # 133.3 1/m


def gauge_mean_cos(layout: FiberLayout, phase: np.ndarray) -> np.ndarray:
    """Average of cos(theta - phi) over a gauge centred at ``phase = theta_s - phi``.

    The gauge spans an angle w = 2 pi * gauge * cos(psi) / h_s, so the mean is
    [sin(phase + w/2) - sin(phase - w/2)] / w.
    """
    width = 2 * math.pi * layout.gauge_length_mm * math.cos(PSI) / layout.pitch_mm
    return (np.sin(phase + width / 2) - np.sin(phase - width / 2)) / width


def closed_form_bend(layout: FiberLayout, kappa: float, phi: float) -> np.ndarray:
    theta = 2 * math.pi * layout.axial_positions_mm / PITCH_MM + layout.start_angle_rad
    mean_cos = gauge_mean_cos(layout, theta - phi)
    return -1e6 * ETA * math.cos(PSI) ** 2 * kappa * R_T_M * mean_cos


@pytest.fixture
def layout() -> FiberLayout:
    return FiberLayout(start_angle_rad=0.3)


@pytest.fixture
def nominal(layout: FiberLayout) -> Calibration:
    return Calibration.nominal(layout, transfer=ETA, poisson_ratio=NU)


@pytest.mark.parametrize("phi", [0.0, math.pi / 3, 2 * math.pi / 3, math.pi, -math.pi / 2, 5.0])
@pytest.mark.parametrize("kappa", [KAPPA_MAX, 40.0])
def test_constant_bend_matches_gauge_averaged_closed_form(
    layout: FiberLayout, nominal: Calibration, kappa: float, phi: float
) -> None:
    profile = CurvatureProfile.constant(120.0, kappa, phi)
    strains = HelixStrainModel(layout).strains(profile, nominal)
    expected = closed_form_bend(layout, kappa, phi)
    np.testing.assert_allclose(strains, expected, rtol=0, atol=1e-9)


def test_gauge_average_differs_measurably_from_the_point_value(
    layout: FiberLayout, nominal: Calibration
) -> None:
    profile = CurvatureProfile.constant(120.0, KAPPA_MAX, 0.0)
    strains = HelixStrainModel(layout).strains(profile, nominal)
    theta = layout.angles_rad
    point = -1e6 * ETA * math.cos(PSI) ** 2 * KAPPA_MAX * R_T_M * np.cos(theta)
    # Averaging over 0.29 rad of helix shrinks the amplitude by ~0.35 %: ~16 µε at kappa_max.
    assert 10.0 < np.max(np.abs(strains - point)) < 25.0


def test_tiny_gauge_gives_the_point_formula(nominal: Calibration) -> None:
    layout = FiberLayout(start_angle_rad=0.3, gauge_length_mm=1e-6)
    for phi in (0.0, 1.0, -2.5):
        profile = CurvatureProfile.constant(120.0, KAPPA_MAX, phi)
        strains = ideal_strains(layout, profile, nominal)
        theta = 0.3 + 2 * math.pi * layout.axial_positions_mm / PITCH_MM
        point = -1e6 * ETA * math.cos(PSI) ** 2 * KAPPA_MAX * R_T_M * np.cos(theta - phi)
        np.testing.assert_allclose(strains, point, rtol=0, atol=1e-9)


def test_max_bend_gives_a_few_thousand_microstrain_compressive_inside(
    layout: FiberLayout, nominal: Calibration
) -> None:
    # Bend toward grating 10: it lies on the inside of the bend and is compressed the most.
    phi = float(layout.angles_rad[10])
    profile = CurvatureProfile.constant(120.0, KAPPA_MAX, phi)
    strains = ideal_strains(layout, profile, nominal)
    # 133.3 1/m * 2 mm * cos^2(22.7 deg) * 0.02 = 4537.2 µε, x 0.9965 from the gauge average.
    assert strains[10] == pytest.approx(-4521.4, abs=0.2)
    assert int(np.argmin(strains)) == 10
    # Gratings half a turn away are stretched by nearly as much.
    assert 4000.0 < np.max(strains) < 4520.0


def test_pure_twist_strains_every_grating_equally(
    layout: FiberLayout, nominal: Calibration
) -> None:
    tau = 10.0  # rad/m
    profile = CurvatureProfile.constant(120.0, twist_rate_rad_per_m=tau)
    strains = ideal_strains(layout, profile, nominal)
    expected = 1e6 * ETA * R_T_M * tau * math.sin(PSI) * math.cos(PSI)
    assert expected == pytest.approx(142.5, abs=0.1)
    np.testing.assert_allclose(strains, expected, rtol=0, atol=1e-9)


def test_pure_axial_strain_includes_poisson_contraction(
    layout: FiberLayout, nominal: Calibration
) -> None:
    eps_a = 0.01
    profile = CurvatureProfile.constant(120.0, axial_strain=eps_a)
    strains = ideal_strains(layout, profile, nominal)
    expected = 1e6 * ETA * eps_a * (math.cos(PSI) ** 2 - NU * math.sin(PSI) ** 2)
    assert expected == pytest.approx(155.5, abs=0.1)  # 200 µε * (0.851 - 0.49 * 0.149)
    np.testing.assert_allclose(strains, expected, rtol=0, atol=1e-9)


def test_combined_state_is_the_sum_of_its_parts(layout: FiberLayout, nominal: Calibration) -> None:
    model = HelixStrainModel(layout)
    combined = CurvatureProfile.constant(120.0, 80.0, 1.2, 5.0, 0.003)
    parts = [
        CurvatureProfile.constant(120.0, 80.0, 1.2),
        CurvatureProfile.constant(120.0, twist_rate_rad_per_m=5.0),
        CurvatureProfile.constant(120.0, axial_strain=0.003),
    ]
    total = sum(model.strains(p, nominal) for p in parts)
    np.testing.assert_allclose(model.strains(combined, nominal), total, rtol=0, atol=1e-9)


def test_profile_is_sampled_at_the_sample_positions(
    layout: FiberLayout, nominal: Calibration
) -> None:
    # Axial strain rising linearly along the tube: the gauge average of a linear field is its
    # value at the gauge centre z_s.
    arc = np.array([0.0, 120.0])
    axial = np.array([0.0, 0.012])
    profile = CurvatureProfile(arc, np.zeros((2, 2)), np.zeros(2), axial)
    strains = ideal_strains(layout, profile, nominal)
    k = math.cos(PSI) ** 2 - NU * math.sin(PSI) ** 2
    expected = 1e6 * ETA * k * 0.012 * layout.axial_positions_mm / 120.0
    np.testing.assert_allclose(strains, expected, rtol=0, atol=1e-9)
    # A bend only on the distal half leaves the proximal gratings unstrained.
    arc = np.array([0.0, 59.0, 61.0, 120.0])
    curv = np.array([[0.0, 0.0], [0.0, 0.0], [100.0, 0.0], [100.0, 0.0]])
    bend = CurvatureProfile(arc, curv, np.zeros(4), np.zeros(4))
    strains = ideal_strains(layout, bend, nominal)
    z = layout.axial_positions_mm
    assert np.all(strains[z < 58.0] == 0.0)
    assert np.all(np.abs(strains[z > 62.0]) > 0.0)


def test_calibration_scales_and_rotates_each_grating(layout: FiberLayout) -> None:
    transfer = np.full(40, ETA)
    transfer[5] = 1.1 * ETA
    offset = np.zeros(40)
    offset[7] = 0.1
    device = Calibration(transfer, offset, NU)
    profile = CurvatureProfile.constant(120.0, KAPPA_MAX, 0.7)
    strains = ideal_strains(layout, profile, device)
    expected = closed_form_bend(layout, KAPPA_MAX, 0.7)
    expected[5] *= 1.1
    # Grating 7 sits 0.1 rad further round the tube: same as a bend 0.1 rad less.
    expected[7] = closed_form_bend(layout, KAPPA_MAX, 0.6)[7]
    np.testing.assert_allclose(strains, expected, rtol=0, atol=1e-9)


def test_model_cache_follows_the_calibration(layout: FiberLayout, nominal: Calibration) -> None:
    model = HelixStrainModel(layout)
    device = Calibration(np.full(40, 2 * ETA), np.full(40, 0.2), NU)
    profile = CurvatureProfile.constant(120.0, 60.0, 0.0)
    a = model.strains(profile, nominal)
    b = model.strains(profile, device)
    np.testing.assert_allclose(model.strains(profile, nominal), a, atol=0)
    np.testing.assert_allclose(b, 2 * closed_form_bend(layout, 60.0, -0.2), atol=1e-9)


def test_point_function_matches_the_helix_formula(layout: FiberLayout) -> None:
    rng = np.random.default_rng(3)
    curv = rng.normal(0, 50, size=(7, 2))
    twist = rng.normal(0, 5, size=7)
    axial = rng.normal(0, 1e-3, size=7)
    theta = rng.uniform(-4, 4, size=7)
    got = helix_strain(layout, curv, twist, axial, theta, ETA, NU)
    kappa = np.hypot(curv[:, 0], curv[:, 1])
    phi = np.arctan2(curv[:, 1], curv[:, 0])
    c2, s2 = math.cos(PSI) ** 2, math.sin(PSI) ** 2
    expected = (
        1e6
        * ETA
        * (
            c2 * (axial - kappa * R_T_M * np.cos(theta - phi))
            + R_T_M * twist * math.sin(PSI) * math.cos(PSI)
            - NU * axial * s2
        )
    )
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)


def test_batch_matches_single_profiles(layout: FiberLayout) -> None:
    rng = np.random.default_rng(11)
    device = Calibration.sample(layout, rng)
    model = HelixStrainModel(layout)
    arc = np.concatenate([[0.0], np.sort(rng.uniform(1, 119, 30)), [120.0]])
    b, j = 6, arc.shape[0]
    curv = rng.normal(0, 60, size=(b, j, 2))
    twist = rng.normal(0, 5, size=(b, j))
    axial = rng.normal(0, 1e-3, size=(b, j))
    batch = model.strains_batch(arc, curv, twist, axial, device)
    assert batch.shape == (b, 40)
    for i in range(b):
        single = model.strains(CurvatureProfile(arc, curv[i], twist[i], axial[i]), device)
        np.testing.assert_allclose(batch[i], single, rtol=0, atol=1e-9)
    # Short grid (profile shorter than the tube): clamped ends, as np.interp.
    short = np.array([10.0, 50.0])
    out = model.strains_batch(short, curv[:, :2], twist[:, :2], axial[:, :2], device)
    single = model.strains(CurvatureProfile(short, curv[0, :2], twist[0, :2], axial[0, :2]), device)
    np.testing.assert_allclose(out[0], single, rtol=0, atol=1e-9)


def test_interpolation_matrix_equals_numpy_interp() -> None:
    rng = np.random.default_rng(5)
    grid = np.sort(rng.uniform(0, 100, 12))
    values = rng.normal(size=12)
    query = rng.uniform(-10, 110, 50)
    weights = interpolation_matrix(grid, query)
    np.testing.assert_allclose(weights @ values, np.interp(query, grid, values), atol=1e-12)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-12)


def test_bad_inputs_raise(layout: FiberLayout, nominal: Calibration) -> None:
    model = HelixStrainModel(layout)
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        helix_strain(layout, np.zeros((4, 3)), 0.0, 0.0, 0.0, ETA, NU)
    with pytest.raises(ValueError, match="theta_rad"):
        helix_strain(layout, np.zeros((4, 2)), 0.0, 0.0, np.full(4, np.nan), ETA, NU)
    with pytest.raises(ValueError, match="CurvatureProfile"):
        model.strains(np.zeros((10, 2)), nominal)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="num_samples"):
        model.strains(
            CurvatureProfile.constant(120.0), Calibration.nominal(FiberLayout(num_samples=30))
        )
    with pytest.raises(ValueError, match="num_points"):
        HelixStrainModel(layout, gauge_points=0)
    arc = np.linspace(0, 120, 5)
    with pytest.raises(ValueError, match=r"\(B, 5, 2\)"):
        model.strains_batch(arc, np.zeros((3, 4, 2)), np.zeros((3, 5)), np.zeros((3, 5)), nominal)
    with pytest.raises(ValueError, match="twist_rate_rad_per_m"):
        model.strains_batch(arc, np.zeros((3, 5, 2)), np.zeros((3, 4)), np.zeros((3, 5)), nominal)
    with pytest.raises(ValueError, match="axial_strain"):
        bad = np.zeros((3, 5))
        bad[1, 2] = np.inf
        model.strains_batch(arc, np.zeros((3, 5, 2)), np.zeros((3, 5)), bad, nominal)
    with pytest.raises(ValueError, match="strictly increasing"):
        model.strains_batch(
            arc[::-1], np.zeros((3, 5, 2)), np.zeros((3, 5)), np.zeros((3, 5)), nominal
        )


# ---------------------------------------------------------------------------- shapes, names, caches
@pytest.mark.parametrize(
    "name", ["curvature_vector_per_m", "twist_rate_rad_per_m", "axial_strain", "theta_rad",
             "transfer"],
)  # fmt: skip
def test_helix_strain_names_the_non_finite_argument(layout: FiberLayout, name: str) -> None:
    args = {
        "curvature_vector_per_m": np.zeros((4, 2)),
        "twist_rate_rad_per_m": np.zeros(4),
        "axial_strain": np.zeros(4),
        "theta_rad": np.zeros(4),
        "transfer": np.full(4, ETA),
    }
    args[name] = np.full_like(args[name], np.nan)
    with pytest.raises(ValueError, match=rf"^helix_strain: {name} must be finite$"):
        helix_strain(layout, poisson_ratio=NU, **args)


def test_helix_strain_accepts_any_leading_shape(layout: FiberLayout) -> None:
    c = np.array([40.0, -30.0])  # a single curvature vector, shape (2,)
    one = helix_strain(layout, c, 5.0, 1e-3, 0.7, ETA, NU)
    # written out: eta [cos^2 psi (eps_a - r (c_x cos t + c_y sin t)) + r tau sin psi cos psi
    #                   - nu eps_a sin^2 psi], in microstrain
    bend = 40.0 * math.cos(0.7) - 30.0 * math.sin(0.7)
    expected = (
        1e6
        * ETA
        * (
            math.cos(PSI) ** 2 * (1e-3 - R_T_M * bend)
            + R_T_M * 5.0 * math.sin(PSI) * math.cos(PSI)
            - NU * 1e-3 * math.sin(PSI) ** 2
        )
    )
    assert one.shape == () and float(one) == pytest.approx(expected, rel=1e-12)
    grid = helix_strain(layout, np.broadcast_to(c, (3, 4, 2)), 5.0, 1e-3, 0.7, ETA, NU)
    assert grid.shape == (3, 4)
    np.testing.assert_allclose(grid, expected, rtol=1e-12)
    with pytest.raises(
        ValueError,
        match=r"^helix_strain: curvature_vector_per_m must have shape \(\.\.\., 2\), got \(\)$",
    ):
        helix_strain(layout, np.float64(1.0), 0.0, 0.0, 0.0, ETA, NU)


def test_default_gauge_has_five_points_and_ideal_strains_passes_its_count(
    layout: FiberLayout, nominal: Calibration
) -> None:
    profile = CurvatureProfile(
        np.array([0.0, 60.0, 120.0]), np.array([[0.0, 0.0], [120.0, 30.0], [0.0, 0.0]]),
        np.zeros(3), np.zeros(3),
    )  # fmt: skip
    assert HelixStrainModel(layout).gauge_points == 5
    np.testing.assert_array_equal(
        ideal_strains(layout, profile, nominal),
        HelixStrainModel(layout, 5).strains(profile, nominal),
    )
    point = ideal_strains(layout, profile, nominal, gauge_points=1)
    np.testing.assert_array_equal(point, HelixStrainModel(layout, 1).strains(profile, nominal))
    assert np.max(np.abs(point - ideal_strains(layout, profile, nominal))) > 1.0


def test_interpolation_on_a_single_knot_is_constant() -> None:
    weights = interpolation_matrix(np.array([5.0]), np.array([[-3.0, 5.0], [7.0, 100.0]]))
    np.testing.assert_array_equal(weights, np.ones((4, 1)))


def test_batch_operators_are_recomputed_for_a_new_grid_or_calibration(layout: FiberLayout) -> None:
    rng = np.random.default_rng(12)
    model = HelixStrainModel(layout)
    devices = [Calibration.sample(layout, rng) for _ in range(2)]
    grids = [np.linspace(0.0, 120.0, 7), np.linspace(10.0, 110.0, 7), np.linspace(0, 120.0, 9)]
    # the same grid and calibration again (cached), the same grid with another calibration,
    # another grid of the same size, one of another size
    order = [(0, 0), (0, 0), (0, 1), (0, 1), (1, 1), (1, 0), (2, 0), (2, 1), (0, 1)]
    for grid, device in [(grids[g].copy(), devices[d]) for g, d in order]:
        j = grid.shape[0]
        curv, twist, axial = (
            rng.normal(0, 50, (2, j, 2)),
            rng.normal(0, 5, (2, j)),
            np.zeros((2, j)),
        )
        batch = model.strains_batch(grid, curv, twist, axial, device)
        single = model.strains(CurvatureProfile(grid, curv[1], twist[1], axial[1]), device)
        np.testing.assert_allclose(batch[1], single, rtol=0, atol=1e-9)
    # a one-knot grid is a constant profile
    out = model.strains_batch(
        np.array([60.0]), np.array([[[50.0, 0.0]]]), np.zeros((1, 1)), np.zeros((1, 1)), devices[0]
    )
    constant = model.strains(CurvatureProfile.constant(120.0, 50.0), devices[0])
    np.testing.assert_allclose(out[0], constant, rtol=0, atol=1e-9)


def test_strains_batch_errors_name_the_argument(layout: FiberLayout, nominal: Calibration) -> None:
    model = HelixStrainModel(layout)
    arc = np.linspace(0, 120, 5)
    good = (np.zeros((3, 5, 2)), np.zeros((3, 5)), np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"^strains_batch: arc_mm must have shape \(J,\), got "):
        model.strains_batch(np.zeros(0), *good, nominal)
    with pytest.raises(ValueError, match=r"^strains_batch: arc_mm must have shape \(J,\), got "):
        model.strains_batch(np.zeros((5, 1)), *good, nominal)
    increasing = r"^strains_batch: arc_mm must be finite and strictly increasing$"
    for bad in (np.array([0.0, 1.0, 1.0, 2.0, 3.0]), np.array([0.0, 1.0, np.nan, 2.0, 3.0])):
        with pytest.raises(ValueError, match=increasing):
            model.strains_batch(bad, *good, nominal)
    for index, name in ((1, "twist_rate_rad_per_m"), (2, "axial_strain")):
        wrong = list(good)
        wrong[index] = np.zeros((3, 4))
        with pytest.raises(
            ValueError, match=rf"^strains_batch: {name} must have shape \(3, 5\), got \(3, 4\)$"
        ):
            model.strains_batch(arc, *wrong, nominal)
    for index, name in ((0, "curvature_vector_per_m"), (1, "twist_rate_rad_per_m"),
                        (2, "axial_strain")):  # fmt: skip
        wrong = [g.copy() for g in good]
        wrong[index][0, 0] = np.inf
        with pytest.raises(ValueError, match=rf"^strains_batch: {name} must be finite$"):
            model.strains_batch(arc, *wrong, nominal)


def test_wrong_argument_types_are_named(layout: FiberLayout, nominal: Calibration) -> None:
    with pytest.raises(ValueError, match=r"^HelixStrainModel: layout must be a FiberLayout, got "):
        HelixStrainModel({"num_samples": 40})  # type: ignore[arg-type]
    model = HelixStrainModel(layout)
    with pytest.raises(ValueError, match=r"^expected a CurvatureProfile, got dict$"):
        model.strains({}, nominal)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^expected a Calibration, got None$"):
        model.strains(CurvatureProfile.constant(120.0), None)  # type: ignore[arg-type]


def test_operators_and_angle_terms_are_cached_for_the_last_grid_and_calibration(
    layout: FiberLayout,
) -> None:
    """The documented cache (what makes strains_batch cheap to call every step): the same grid
    (equal, not necessarily the same array) and calibration reuse the operators."""
    rng = np.random.default_rng(13)
    model = HelixStrainModel(layout)
    device, other = Calibration.sample(layout, rng), Calibration.sample(layout, rng)
    grid = np.linspace(0.0, 120.0, 7)
    first = model._batch_operators(grid, device)
    assert model._batch_operators(grid.copy(), device) is first
    assert model._batch_operators(grid, other) is not first
    assert model._batch_operators(np.linspace(0.0, 120.0, 8), other) is not first
    terms = model._terms(device)
    assert model._terms(device) is terms and model._terms(other) is not terms


def test_float32_inputs_are_computed_in_double_precision(layout: FiberLayout) -> None:
    rng = np.random.default_rng(14)
    args = [
        rng.normal(0, 60, (5, 2)),
        rng.normal(0, 20, 5),
        rng.normal(0, 1e-3, 5),
        rng.uniform(-3, 3, 5),
        rng.uniform(0.015, 0.025, 5),
    ]
    narrow = [a.astype(np.float32) for a in args]
    wide = [a.astype(np.float64) for a in narrow]
    got = helix_strain(layout, *narrow, NU)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, helix_strain(layout, *wide, NU), rtol=1e-13, atol=0)
    grid = np.sort(rng.uniform(0, 100, 9)).astype(np.float32)
    query = rng.uniform(-5, 105, 30).astype(np.float32)
    weights = interpolation_matrix(grid, query)
    expected = interpolation_matrix(grid.astype(np.float64), query.astype(np.float64))
    np.testing.assert_allclose(weights, expected, rtol=0, atol=1e-13)


def test_local_curvature_is_the_magnitude_of_the_gauge_mean(
    layout: FiberLayout, nominal: Calibration
) -> None:
    model = HelixStrainModel(layout)
    for phi in (0.0, math.pi / 2, 2.5):  # along x, along y, and a mix of both
        _, local = model.evaluate(CurvatureProfile.constant(120.0, 40.0, phi), nominal)
        np.testing.assert_allclose(local, 40.0, rtol=1e-12)


def test_operator_cache_tells_apart_grids_of_the_same_shape(
    layout: FiberLayout, nominal: Calibration
) -> None:
    rng = np.random.default_rng(12)
    cached = HelixStrainModel(layout)
    curv = rng.normal(0, 60, size=(2, 12, 2))
    zeros = np.zeros((2, 12))
    for shift in (0.0, 7.0, 0.0):  # same shape, other knots, then the first ones again
        arc = np.linspace(shift, 120.0 - 7.0 + shift, 12)
        fresh = HelixStrainModel(layout).strains_batch(arc, curv, zeros, zeros, nominal)
        np.testing.assert_array_equal(cached.strains_batch(arc, curv, zeros, zeros, nominal), fresh)


def test_batch_operators_follow_a_grid_changed_in_place_then_frozen(layout: FiberLayout) -> None:
    """The operators are cached by identity only for a grid that was read-only when they were
    built: a writeable grid changed in place and frozen afterwards gets new ones."""
    rng = np.random.default_rng(5)
    model = HelixStrainModel(layout)
    device = Calibration.sample(layout, rng)
    grid = np.linspace(0.0, 120.0, 7)
    curv, twist, axial = rng.normal(0, 50, (1, 7, 2)), np.zeros((1, 7)), np.zeros((1, 7))
    model.strains_batch(grid, curv, twist, axial, device)
    grid[:] = np.linspace(10.0, 110.0, 7)
    grid.setflags(write=False)
    batch = model.strains_batch(grid, curv, twist, axial, device)
    single = model.strains(CurvatureProfile(grid, curv[0], twist[0], axial[0]), device)
    np.testing.assert_allclose(batch[0], single, rtol=0, atol=1e-9)
