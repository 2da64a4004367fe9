"""Geometry of the helical fiber: defaults from the paper, sample placement, validation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fbg_env.sensing.fiber_layout import FiberLayout

# Independent closed forms for the default helix (r_t = 2 mm, h_s = 30 mm).
FIBER_PER_TURN = math.sqrt(30.0**2 + (2 * math.pi * 2.0) ** 2)
COS_PSI = 30.0 / FIBER_PER_TURN


def test_defaults_match_the_paper_geometry() -> None:
    layout = FiberLayout()
    assert math.degrees(layout.helix_angle_rad) == pytest.approx(22.73, abs=0.01)
    assert layout.fiber_length_per_turn_mm == pytest.approx(32.53, abs=0.01)
    assert layout.fiber_bend_radius_mm == pytest.approx(13.40, abs=0.01)
    assert layout.fiber_bend_radius_mm > 6.0
    z = layout.axial_positions_mm
    assert z.shape == (40,)
    span = z[-1] - z[0]
    assert span == pytest.approx(118.7, abs=0.05)  # ~119 mm of tube
    assert z[0] >= 0.0 and z[-1] <= 120.0
    assert z[0] == pytest.approx(120.0 - z[-1], abs=1e-12)  # centred on the tube


def test_axial_spacing_and_angles_follow_the_helix() -> None:
    layout = FiberLayout(start_angle_rad=0.4)
    assert layout.axial_spacing_mm == pytest.approx(3.3 * COS_PSI, rel=1e-12)
    assert layout.axial_spacing_mm == pytest.approx(3.0437, abs=1e-4)
    z = layout.axial_positions_mm
    np.testing.assert_allclose(np.diff(z), 3.3 * COS_PSI, rtol=1e-12)
    theta = layout.angles_rad
    np.testing.assert_allclose(theta, 0.4 + 2 * math.pi * z / 30.0, rtol=0, atol=1e-12)
    # Along the fiber the angle advances by 2 pi per turn of fiber: 3.3 mm -> 0.6375 rad.
    np.testing.assert_allclose(np.diff(theta), 2 * math.pi * 3.3 / FIBER_PER_TURN, atol=1e-12)
    assert np.diff(theta)[0] == pytest.approx(0.6375, abs=1e-4)


def test_first_sample_position_is_respected() -> None:
    layout = FiberLayout(first_sample_mm=1.0)
    assert layout.axial_positions_mm[0] == pytest.approx(1.0)
    assert layout.axial_positions_mm[-1] == pytest.approx(1.0 + 39 * 3.3 * COS_PSI)


def test_gauge_points_cover_the_gauge_along_the_helix() -> None:
    layout = FiberLayout()
    axial, angles = layout.gauge_points(5)
    assert axial.shape == (40, 5) and angles.shape == (40, 5)
    half_axial_extent = 0.5 * 1.5 * COS_PSI
    offsets = axial - layout.axial_positions_mm[:, None]
    assert np.all(np.abs(offsets) < half_axial_extent)
    np.testing.assert_allclose(offsets, -offsets[:, ::-1], atol=1e-12)  # symmetric
    np.testing.assert_allclose(angles, 2 * math.pi * axial / 30.0, atol=1e-12)
    weights = layout.gauge_weights(5)
    assert weights.sum() == pytest.approx(1.0, abs=1e-15)
    # The rule reproduces the uniform average over the gauge: <s^2> = L^2 / 12 (along the fiber).
    s = layout.gauge_offsets_mm(5)
    assert float(weights @ s**2) == pytest.approx(1.5**2 / 12.0, rel=1e-12)
    assert float(weights @ s**8) == pytest.approx(0.75**8 / 9.0, rel=1e-12)
    # One point is the centre.
    axial1, _ = layout.gauge_points(1)
    np.testing.assert_allclose(axial1[:, 0], layout.axial_positions_mm, atol=1e-12)


def test_arrays_are_read_only() -> None:
    layout = FiberLayout()
    with pytest.raises(ValueError):
        layout.axial_positions_mm[0] = 5.0
    with pytest.raises(ValueError):
        layout.angles_rad[0] = 5.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"pitch_mm": 10.0}, "pitch_mm"),  # R_f = 3.27 mm < 6 mm
        ({"num_samples": 41}, "num_samples"),  # 41 samples need 121.7 mm of tube
        ({"first_sample_mm": 5.0}, "first_sample_mm"),  # last sample past 120 mm
        ({"first_sample_mm": -0.1}, "first_sample_mm"),
        ({"num_samples": 2}, "num_samples"),
        ({"num_samples": 10.0}, "num_samples"),
        ({"num_samples": True}, "num_samples"),
        ({"sample_spacing_mm": 0.0}, "sample_spacing_mm"),
        ({"sample_spacing_mm": -3.3}, "sample_spacing_mm"),
        ({"pitch_mm": float("nan")}, "pitch_mm"),
        ({"tube_radius_mm": float("inf")}, "tube_radius_mm"),
        ({"tube_length_mm": 0.0}, "tube_length_mm"),
        ({"gauge_length_mm": 0.0}, "gauge_length_mm"),
        ({"start_angle_rad": float("nan")}, "start_angle_rad"),
        ({"min_fiber_bend_radius_mm": -1.0}, "min_fiber_bend_radius_mm"),
        ({"min_fiber_bend_radius_mm": 14.0}, "min_fiber_bend_radius_mm"),
        ({"tube_radius_mm": "2"}, "tube_radius_mm"),
    ],
)
def test_impossible_layouts_raise_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        FiberLayout(**kwargs)


def test_fiber_bend_radius_limit_is_exactly_the_paper_formula() -> None:
    # Pitch that gives R_f = 6 mm on r_t = 2 mm: (h / 2 pi)^2 = 6*2 - 4 = 8.
    pitch = 2 * math.pi * math.sqrt(8.0)
    at_limit = FiberLayout(pitch_mm=pitch * 1.0001, num_samples=10)
    assert at_limit.fiber_bend_radius_mm == pytest.approx(6.0, rel=1e-3)
    with pytest.raises(ValueError, match="R_f"):
        FiberLayout(pitch_mm=pitch * 0.999, num_samples=10)


def test_gauge_points_rejects_bad_counts() -> None:
    with pytest.raises(ValueError, match="num_points"):
        FiberLayout().gauge_points(0)


def test_dict_round_trip_is_json_safe() -> None:
    layout = FiberLayout(num_samples=np.int64(30), pitch_mm=25, first_sample_mm=2.0)
    data = json.loads(json.dumps(layout.to_dict()))
    assert FiberLayout.from_dict(data) == layout
    assert isinstance(data["num_samples"], int) and isinstance(data["pitch_mm"], float)
    with pytest.raises(ValueError, match="unknown"):
        FiberLayout.from_dict({**data, "helix_handedness": "left"})


def test_the_layout_is_derived_from_the_scope() -> None:
    from fbg_env.sim.scope_config import ScopeConfig

    assert FiberLayout.for_scope(ScopeConfig()) == FiberLayout()
    short = FiberLayout.for_scope(ScopeConfig(tube_length_mm=96.0))
    assert short.tube_length_mm == 96.0 and short.num_samples == 32
    assert short.axial_positions_mm[-1] <= 96.0
    assert FiberLayout.for_scope(ScopeConfig(tube_length_mm=96.0), num_samples=20).num_samples == 20
    with pytest.raises(TypeError, match="ScopeConfig"):
        FiberLayout.for_scope(120.0)
    with pytest.raises(ValueError, match="comes from the scope"):
        FiberLayout.for_scope(ScopeConfig(), tube_length_mm=100.0)
