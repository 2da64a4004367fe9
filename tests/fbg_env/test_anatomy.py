"""Tests of the procedural kidney anatomy (fbg_env.anatomy.kidney)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fbg_env.anatomy.kidney import GROUPS, KidneyAnatomy, KidneyConfig, sample_kidney

TUBE_RADIUS_MM = 2.0
SEEDS = range(8)


@pytest.fixture(scope="module")
def kidneys() -> list[KidneyAnatomy]:
    return [sample_kidney(np.random.default_rng(seed)) for seed in SEEDS]


def test_same_seed_same_anatomy_and_different_seeds_differ() -> None:
    first = sample_kidney(np.random.default_rng(123))
    again = sample_kidney(np.random.default_rng(123))
    other = sample_kidney(np.random.default_rng(124))
    assert first == again
    assert first.to_dict() == again.to_dict()
    assert first != other
    assert not np.allclose(first.targets_mm, other.targets_mm)


def test_to_dict_is_json_and_round_trips() -> None:
    anatomy = sample_kidney(np.random.default_rng(5))
    record = json.loads(json.dumps(anatomy.to_dict()))
    rebuilt = KidneyAnatomy.from_dict(record)
    assert rebuilt == anatomy
    points = np.random.default_rng(0).uniform(-20, 20, size=(100, 3))
    np.testing.assert_array_equal(rebuilt.signed_distance(points), anatomy.signed_distance(points))


def test_arrays_are_read_only(kidneys: list[KidneyAnatomy]) -> None:
    with pytest.raises(ValueError):
        kidneys[0].targets_mm[0, 0] = 1.0
    with pytest.raises(ValueError):
        kidneys[0].calyces[0].cup_center_mm[0] = 1.0


def test_targets_leave_room_for_the_tube(kidneys: list[KidneyAnatomy]) -> None:
    config = KidneyConfig()
    for anatomy in kidneys:
        assert anatomy.targets_mm.shape == (len(anatomy.calyces), 3)
        sdf = anatomy.signed_distance(anatomy.targets_mm)
        assert np.all(sdf < -TUBE_RADIUS_MM)
        for calyx, target in zip(anatomy.calyces, anatomy.targets_mm, strict=True):
            offset = np.linalg.norm(target - calyx.cup_center_mm)
            assert offset <= calyx.cup_radius_mm - config.target_clearance_mm + 1e-9


def test_ureter_holds_the_tube_with_clearance(kidneys: list[KidneyAnatomy]) -> None:
    for anatomy in kidneys:
        z = np.linspace(-anatomy.ureter_length_mm + 5.0, -1.0, 200)
        axis = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
        assert np.all(anatomy.signed_distance(axis) <= -(TUBE_RADIUS_MM + 0.8))
        # 130 mm of ureter below the UPJ holds the whole 120 mm tube.
        assert anatomy.ureter_length_mm >= 120.0
        np.testing.assert_array_equal(anatomy.entry_point_mm, np.zeros(3))
        np.testing.assert_array_equal(anatomy.entry_axis, [0.0, 0.0, 1.0])


def test_pelvis_wall_passes_through_the_upj(kidneys: list[KidneyAnatomy]) -> None:
    for anatomy in kidneys:
        local = (anatomy.entry_point_mm - anatomy.pelvis_center_mm) @ anatomy.pelvis_axes
        assert np.sum((local / anatomy.pelvis_semi_axes_mm) ** 2) == pytest.approx(1.0)
        # Just beyond the UPJ the lumen continues into the pelvis.
        beyond = np.array([[0.0, 0.0, z] for z in (0.0, 2.0, 5.0, 8.0)])
        assert np.all(anatomy.signed_distance(beyond) < -TUBE_RADIUS_MM)


def test_group_directions(kidneys: list[KidneyAnatomy]) -> None:
    """Upper pole forward, middle sideways, lower pole back toward the entry (> 120 degrees)."""
    for anatomy in kidneys:
        deflection = {
            g: [c.deflection_rad for c in anatomy.calyces if c.group == g] for g in GROUPS
        }
        assert all(d < math.radians(60) for d in deflection["upper"])
        assert all(math.radians(60) < d < math.radians(120) for d in deflection["middle"])
        assert all(d > math.radians(120) for d in deflection["lower"])
        z_center = anatomy.pelvis_center_mm[2]
        upper_z = anatomy.targets_mm[anatomy.target_indices("upper"), 2]
        lower_z = anatomy.targets_mm[anatomy.target_indices("lower"), 2]
        assert np.all(lower_z < z_center)
        assert np.all(upper_z > z_center)
        assert lower_z.max() < upper_z.min()


def test_sizes_within_configured_ranges(kidneys: list[KidneyAnatomy]) -> None:
    config = KidneyConfig()

    def within(value: float, bounds: tuple[float, float]) -> bool:
        return bounds[0] - 1e-9 <= value <= bounds[1] + 1e-9

    for anatomy in kidneys:
        lateral, ap, axial = anatomy.pelvis_semi_axes_mm
        assert within(lateral, config.pelvis_lateral_semi_axis_mm)
        assert within(ap, config.pelvis_ap_semi_axis_mm)
        assert within(axial, config.pelvis_axial_semi_axis_mm)
        assert 20.0 <= 2 * anatomy.pelvis_semi_axes_mm.max() <= 30.0
        assert anatomy.ureter_radius_mm == config.ureter_radius_mm
        assert [c.group for c in anatomy.calyces] == ["upper"] * 2 + ["middle"] * 2 + ["lower"] * 2
        for calyx in anatomy.calyces:
            assert within(calyx.infundibulum_radius_mm, config.infundibulum_radius_mm)
            assert within(calyx.infundibulum_length_mm, config.infundibulum_length_mm)
            assert within(calyx.cup_radius_mm, config.cup_radius_mm)
            assert 5.0 <= 2 * calyx.infundibulum_radius_mm <= 8.0
            assert 8.0 <= 2 * calyx.cup_radius_mm <= 10.0
            # The neck leaves the pelvis wall and runs length_mm to the cup centre.
            wall = calyx.infundibulum_start_mm + calyx.infundibulum_radius_mm * calyx.direction
            local = (wall - anatomy.pelvis_center_mm) @ anatomy.pelvis_axes
            assert np.sum((local / anatomy.pelvis_semi_axes_mm) ** 2) == pytest.approx(1.0)
            assert np.linalg.norm(calyx.cup_center_mm - wall) == pytest.approx(
                calyx.infundibulum_length_mm
            )


def test_calyx_counts_are_configurable() -> None:
    config = KidneyConfig(upper_calyces=1, middle_calyces=0, lower_calyces=3)
    anatomy = sample_kidney(np.random.default_rng(0), config)
    assert anatomy.target_groups == ("upper", "lower", "lower", "lower")
    assert anatomy.targets_mm.shape == (4, 3)
    assert np.all(anatomy.signed_distance(anatomy.targets_mm) < -TUBE_RADIUS_MM)


def test_bounds_contain_the_lumen_with_margin(kidneys: list[KidneyAnatomy]) -> None:
    rng = np.random.default_rng(0)
    for anatomy in kidneys[:3]:
        lower, upper = anatomy.bounds_mm()
        assert lower.shape == upper.shape == (3,)
        points = rng.uniform(lower - 15.0, upper + 15.0, size=(200_000, 3))
        lumen = points[anatomy.signed_distance(points) < 0]
        assert lumen.shape[0] > 1000
        assert np.all(lumen >= lower + anatomy.margin_mm)
        assert np.all(lumen <= upper - anatomy.margin_mm)
        # The box is not absurdly loose either: the lumen reaches within a few mm of each face.
        assert np.all(lumen.min(axis=0) - lower < anatomy.margin_mm + 2.0)
        assert np.all(upper - lumen.max(axis=0) < anatomy.margin_mm + 2.0)


def test_signed_distance_shapes_and_signs() -> None:
    anatomy = sample_kidney(np.random.default_rng(1))
    single = anatomy.signed_distance(np.array([0.0, 0.0, -50.0]))
    assert np.ndim(single) == 0
    assert single == pytest.approx(-anatomy.ureter_radius_mm)
    # On the ureter wall, away from other primitives, the distance is exact.
    assert anatomy.signed_distance(np.array([[anatomy.ureter_radius_mm + 1.5, 0.0, -60.0]]))[
        0
    ] == pytest.approx(1.5)
    with pytest.raises(ValueError, match="points_mm"):
        anatomy.signed_distance(np.zeros((4, 2)))


def test_pelvis_estimate_is_exact_for_a_sphere_and_on_the_surface() -> None:
    from fbg_env.anatomy.kidney import _ellipsoid_sdf

    rng = np.random.default_rng(0)
    points = rng.normal(size=(500, 3)) * 10
    sphere = _ellipsoid_sdf(points, np.zeros(3), np.eye(3), np.full(3, 7.0))
    np.testing.assert_allclose(sphere, np.linalg.norm(points, axis=1) - 7.0, atol=1e-12)
    semi = np.array([15.0, 8.0, 10.0])
    unit = rng.normal(size=(500, 3))
    unit /= np.linalg.norm(unit, axis=1)[:, None]
    surface = unit * semi
    np.testing.assert_allclose(_ellipsoid_sdf(surface, np.zeros(3), np.eye(3), semi), 0, atol=1e-9)
    # Off the surface along the normal the estimate stays close (documented error bound).
    normal = surface / semi**2
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    for depth, tolerance in ((-1.0, 0.05), (1.0, 0.05), (2.0, 0.15)):
        estimate = _ellipsoid_sdf(surface + depth * normal, np.zeros(3), np.eye(3), semi)
        # |estimate - true| <= tolerance; true distance is |depth| for points this close.
        assert np.all(np.abs(estimate - depth) <= tolerance)


def test_rng_must_be_a_generator() -> None:
    with pytest.raises(ValueError, match="rng"):
        sample_kidney(np.random.RandomState(0))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"ureter_radius_mm": 0.0}, "ureter_radius_mm"),
        ({"ureter_length_mm": float("nan")}, "ureter_length_mm"),
        ({"pelvis_lateral_semi_axis_mm": (15.0, 11.0)}, "pelvis_lateral_semi_axis_mm"),
        ({"pelvis_ap_semi_axis_mm": (-1.0, 5.0)}, "pelvis_ap_semi_axis_mm"),
        ({"pelvis_axial_semi_axis_mm": 12.0}, "pelvis_axial_semi_axis_mm"),
        ({"pelvis_lateral_offset_mm": (0.0, 20.0)}, "pelvis_lateral_offset_mm"),
        ({"lower_deflection_rad": (2.0, 4.0)}, "lower_deflection_rad"),
        ({"middle_calyces": -1}, "middle_calyces"),
        ({"upper_calyces": 1.5}, "upper_calyces"),
        ({"upper_calyces": 0, "middle_calyces": 0, "lower_calyces": 0}, "upper_calyces"),
        ({"calyx_fan_rad": (0.1, 2.0)}, "calyx_fan_rad"),
        ({"infundibulum_radius_mm": (0.0, 3.0)}, "infundibulum_radius_mm"),
        ({"infundibulum_length_mm": (10.0, math.inf)}, "infundibulum_length_mm"),
        ({"cup_radius_mm": (4.0,)}, "cup_radius_mm"),
        ({"target_clearance_mm": 4.5}, "target_clearance_mm"),
        ({"blend_radius_mm": -1.0}, "blend_radius_mm"),
        ({"margin_mm": -0.5}, "margin_mm"),
    ],
)
def test_config_validation_names_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        KidneyConfig(**kwargs)
