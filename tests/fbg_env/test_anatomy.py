"""Tests of the kidney anatomy (fbg_env.anatomy) and its clinical generator
(fbg_env.anatomy.clinical_kidney)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fbg_env.anatomy.clinical_kidney import KidneyConfig, TruncatedNormal, sample_kidney
from fbg_env.anatomy.kidney import GROUPS, KidneyAnatomy
from fbg_env.sim.scope_config import ScopeConfig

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
    assert first.targets_mm.shape != other.targets_mm.shape or not np.allclose(
        first.targets_mm, other.targets_mm
    )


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


def test_group_directions_follow_the_drawn_angles(kidneys: list[KidneyAnatomy]) -> None:
    """Upper infundibula point forward, middle ones sideways, lower ones 180 deg - IPA from the
    entry axis (within the per-calyx jitter)."""
    config = KidneyConfig()
    jitter = math.radians(config.lower_calyx_jitter_deg)
    for anatomy in kidneys:
        ipa = anatomy.lower_ipa_rad
        assert config.lower_ipa_deg.low <= math.degrees(ipa) <= config.lower_ipa_deg.high
        for calyx in anatomy.calyces:
            angle = calyx.deflection_rad  # the infundibulum's chord
            if calyx.group == "lower":
                assert abs(angle - (math.pi - ipa)) <= jitter + 1e-9
            else:
                low, high = getattr(config, f"{calyx.group}_deflection_deg")
                assert math.radians(low) - 1e-9 <= angle <= math.radians(high) + 1e-9


def test_pinned_ipa_sets_every_lower_infundibulum() -> None:
    config = KidneyConfig(lower_ipa_deg=TruncatedNormal.pinned(40.0), lower_calyx_jitter_deg=0.0)
    for seed in range(3):
        anatomy = sample_kidney(np.random.default_rng(seed), config)
        assert anatomy.lower_ipa_rad == pytest.approx(math.radians(40.0))
        lower = [c.deflection_rad for c in anatomy.calyces if c.group == "lower"]
        np.testing.assert_allclose(lower, math.radians(140.0), atol=1e-9)


def test_sizes_within_configured_ranges(kidneys: list[KidneyAnatomy]) -> None:
    config = KidneyConfig()

    def within(value: float, bounds) -> bool:
        return bounds[0] - 1e-9 <= value <= bounds[1] + 1e-9

    for anatomy in kidneys:
        lateral, ap, axial = anatomy.pelvis_semi_axes_mm
        assert within(lateral, config.pelvis_lateral_semi_axis_mm)
        assert within(ap, config.pelvis_ap_semi_axis_mm)
        assert within(axial, config.pelvis_axial_semi_axis_mm)
        assert anatomy.ureter_radius_mm == config.ureter_radius_mm
        groups = [c.group for c in anatomy.calyces]
        assert groups == sorted(groups, key=GROUPS.index)  # upper, middle, lower
        assert len(groups) in dict(config.minor_calyx_counts)
        assert groups.count("lower") in dict(config.lower_calyx_counts)
        for calyx in anatomy.calyces:
            width = 2 * calyx.infundibulum_radius_mm
            widths = (
                config.lower_infundibulum_width_mm
                if calyx.group == "lower"
                else config.infundibulum_width_mm
            )
            assert within(width, (widths.low, widths.high))
            assert within(calyx.cup_radius_mm, config.cup_radius_mm)
            # The lumen path runs from inside the pelvis (the lower pole's may open from the
            # proximal ureter, a UPJ funnel) to the cup centre without gaps.
            path = calyx.lumen_path_mm
            local = (path[0] - anatomy.pelvis_center_mm) @ anatomy.pelvis_axes
            in_pelvis = np.sum((local / anatomy.pelvis_semi_axes_mm) ** 2) < 1.0
            in_ureter = np.linalg.norm(path[0][:2]) < 1e-9 and -8.0 - 1e-9 <= path[0][2] <= 0.0
            assert in_pelvis or (calyx.group == "lower" and in_ureter)
            np.testing.assert_array_equal(path[-1], calyx.cup_center_mm)
            assert np.all(anatomy.signed_distance(path) < -min(calyx.lumen_radii_mm) + 1e-6)


def test_drawn_statistics_match_the_clinical_figures() -> None:
    """Over 300 kidneys: lower-pole calyces 2.37 +/- 0.75 per kidney, 7-8 minor calyces in most,
    IPA about 75.8 +/- 15.3 deg (truncated), lower infundibulum lengths skewed like the IVU's
    11.95 +/- 6.52 mm (the cap at 0.75 of the bending section trims the tail)."""
    kidneys = [sample_kidney(np.random.default_rng(1000 + s)) for s in range(300)]
    lower = np.array([len(k.target_indices("lower")) for k in kidneys])
    totals = np.array([len(k.calyces) for k in kidneys])
    ipa = np.degrees([k.lower_ipa_rad for k in kidneys])
    assert lower.mean() == pytest.approx(2.37, abs=0.12)
    assert lower.std() == pytest.approx(0.73, abs=0.12)
    assert np.mean((totals == 7) | (totals == 8)) == pytest.approx(0.81, abs=0.07)
    assert ipa.mean() == pytest.approx(75.8, abs=2.5)
    assert ipa.std() == pytest.approx(15.3, abs=2.5)
    lengths = np.array(
        [c.infundibulum_length_mm for k in kidneys for c in k.calyces if c.group == "lower"]
    )
    assert np.median(lengths) < lengths.mean() < 13.0  # right-skewed, mean near 12 mm
    assert lengths.max() <= 0.75 * ScopeConfig().bending_length_mm + 1.0


def test_truncated_normal_stays_in_range_and_pins() -> None:
    rng = np.random.default_rng(0)
    law = TruncatedNormal(10.0, 5.0, 8.0, 20.0)
    values = np.array([law.draw(rng) for _ in range(500)])
    assert values.min() >= 8.0 and values.max() <= 20.0
    assert TruncatedNormal.pinned(3.0).draw(rng) == 3.0
    with pytest.raises(ValueError, match="TruncatedNormal"):
        TruncatedNormal(1.0, -1.0, 0.0, 2.0)
    with pytest.raises(ValueError, match="log-normal"):
        TruncatedNormal(1.0, 1.0, 0.0, 2.0, log_normal=True)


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
        ({"lower_ipa_deg": 55.0}, "lower_ipa_deg"),
        ({"lower_ipa_deg": TruncatedNormal(100.0, 10.0, 90.0, 190.0)}, "lower_ipa_deg"),
        ({"upper_deflection_deg": (-5.0, 10.0)}, "upper_deflection_deg"),
        ({"minor_calyx_counts": ((7, 0.5), (8, 0.4))}, "minor_calyx_counts"),
        ({"minor_calyx_counts": ((3, 1.0),)}, "minor_calyx_counts"),
        ({"lower_calyx_counts": ((-1, 1.0),)}, "lower_calyx_counts"),
        ({"fan_deg": (10.0,)}, "fan_deg"),
        ({"cup_radius_mm": (4.0, math.inf)}, "cup_radius_mm"),
        ({"target_clearance_mm": 4.5}, "target_clearance_mm"),
        ({"blend_radius_mm": -1.0}, "blend_radius_mm"),
        ({"margin_mm": -0.5}, "margin_mm"),
    ],
)
def test_config_validation_names_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        KidneyConfig(**kwargs)


def test_sample_kidney_rejects_a_wrong_config() -> None:
    with pytest.raises(ValueError, match="KidneyConfig"):
        sample_kidney(np.random.default_rng(0), {"lower_ipa_deg": 50})  # type: ignore[arg-type]


def test_the_scope_can_put_its_bending_section_where_the_calyces_are_placed() -> None:
    """Every placement height of the bending section's start is within the insertion range
    (the tube starts with its tip ``tip_start_mm`` before the UPJ) and the whole section then
    lies beyond the access sheath's end, in compliant tissue."""
    import inspect

    from fbg_env.sim.scenes import KidneyScene

    config, scope = KidneyConfig(), ScopeConfig()
    defaults = inspect.signature(KidneyScene.__init__).parameters
    tip_start = defaults["tip_start_mm"].default
    sheath_end = defaults["sheath_end_mm"].default
    low, high = scope.insertion_range_mm
    for lift_low, lift_high in (config.bend_start_mm, config.lower_bend_start_mm):
        # insertion that puts the bending section's start at height h: h + tip_start + L
        assert low <= lift_low + tip_start + scope.bending_length_mm
        assert lift_high + tip_start + scope.bending_length_mm <= high
        assert lift_low > -sheath_end
