"""KalmanSmoothedEstimator: smoothing, ramp tracking, reset, R from residuals, filterpy parity."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np
import pytest

from estimators.interface import Estimate, Estimator, gaussian_force_distribution
from estimators.kalman import (
    KalmanSmoothedEstimator,
    ProcessNoise,
    ResidualStats,
    residual_variances,
)
from estimators.model_based import ModelBasedEstimator
from estimators.shape_integration import integrate_shape
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.sim.ground_truth import CurvatureProfile, GroundTruth

M = 8
ARCS = np.linspace(10.0, 110.0, M)
TIP = 120.0
SIGMA_C, SIGMA_F, SIGMA_L = 2.0, 0.05, 3.0


class ScriptedBase(Estimator):
    """Returns whatever was queued with :meth:`push` (a stand-in for a noisy estimator)."""

    name = "scripted"
    node_arc_mm = ARCS
    tip_arc_mm = TIP

    def __init__(self) -> None:
        super().__init__(M)
        self._next: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.resets = 0

    def push(self, curvature_vector: np.ndarray, force: np.ndarray, location: np.ndarray) -> None:
        c = np.asarray(curvature_vector, dtype=float)
        self._next = (c[None] if c.ndim == 2 else c, np.atleast_1d(force), np.atleast_1d(location))

    def reset(self) -> None:
        self.resets += 1

    def estimate(
        self, strains_ue: np.ndarray, truth: Sequence[GroundTruth] | None = None
    ) -> Estimate:
        strains, dead = self.check_strains(strains_ue)
        c, force, location = self._next
        b = strains.shape[0]
        c = np.broadcast_to(c, (b, M, 2))
        kappa = np.hypot(c[..., 0], c[..., 1])
        zeros = np.zeros((b, M))
        return Estimate(
            curvature_per_m=kappa,
            bend_direction_rad=np.arctan2(c[..., 1], c[..., 0]),
            twist_rate_rad_per_m=zeros,
            node_positions_mm=np.zeros((b, M, 3)),
            tip_mm=np.zeros((b, 3)),
            force_distribution_n=gaussian_force_distribution(force, location, ARCS),
            force_n=np.broadcast_to(force, (b,)).astype(float),
            force_location_mm=np.broadcast_to(location, (b,)).astype(float),
            contact=np.broadcast_to(force, (b,)) > 0.02,
            dead_gratings=dead,
        )


def stats(scale: float = 1.0) -> ResidualStats:
    return ResidualStats(
        np.full((M, 2), (scale * SIGMA_C) ** 2), (scale * SIGMA_F) ** 2, (scale * SIGMA_L) ** 2, 100
    )


def run(filt: KalmanSmoothedEstimator, base: ScriptedBase, inputs: list[tuple]) -> list[Estimate]:
    out = []
    for c, f, loc in inputs:
        base.push(c, f, loc)
        out.append(filt.estimate(np.zeros((1, M))))
    return out


def noisy_constant(rng: np.random.Generator, steps: int) -> tuple[np.ndarray, list[tuple]]:
    truth = np.stack([np.full(M, 30.0), np.linspace(-10, 10, M)], -1)
    inputs = [
        (
            truth + SIGMA_C * rng.standard_normal((M, 2)),
            0.3 + SIGMA_F * rng.standard_normal(),
            60.0 + SIGMA_L * rng.standard_normal(),
        )
        for _ in range(steps)
    ]
    return truth, inputs


def curvature_vectors(est: Estimate) -> np.ndarray:
    return est.curvature_per_m[..., None] * np.stack(
        [np.cos(est.bend_direction_rad), np.sin(est.bend_direction_rad)], -1
    )


def test_default_process_noise_smooths() -> None:
    """The defaults allow the fastest bend rate changes, yet still remove most of the noise."""
    base = ScriptedBase()
    truth, inputs = noisy_constant(np.random.default_rng(0), 600)
    out = run(KalmanSmoothedEstimator(base, stats()), base, inputs)[100:]
    raw_c = np.stack([i[0] for i in inputs[100:]])
    smooth_c = np.stack([curvature_vectors(e)[0] for e in out])
    assert np.mean((smooth_c - truth) ** 2) < 0.5 * np.mean((raw_c - truth) ** 2)


def test_constant_state_is_smoothed() -> None:
    """With process noise set for a slowly varying state the variance drops below 0.3x."""
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, stats(), ProcessNoise(40.0, 2.0, 10.0))
    truth, inputs = noisy_constant(np.random.default_rng(0), 600)
    out = run(filt, base, inputs)[100:]
    raw_c = np.stack([i[0] for i in inputs[100:]])
    smooth_c = np.stack([curvature_vectors(e)[0] for e in out])
    assert np.mean((smooth_c - truth) ** 2) < 0.3 * np.mean((raw_c - truth) ** 2)
    raw_f = np.array([i[1] for i in inputs[100:]])
    smooth_f = np.array([e.force_n[0] for e in out])
    assert np.var(smooth_f) < 0.3 * np.var(raw_f)
    raw_l = np.array([i[2] for i in inputs[100:]])
    smooth_l = np.array([e.force_location_mm[0] for e in out])
    assert np.var(smooth_l) < 0.3 * np.var(raw_l)
    assert all(e.contact[0] for e in out)
    # The shape is re-integrated from the smoothed curvature.
    np.testing.assert_allclose(out[-1].node_positions_mm[0, 0, 2], ARCS[0], rtol=0.05)
    assert np.all(np.isfinite(out[-1].force_distribution_n))


def test_ramp_is_tracked_with_bounded_lag() -> None:
    """A bend at the maximum rate (40 1/m/s) is followed without steady-state lag."""
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, stats(0.25), dt_s=0.05)
    rng = np.random.default_rng(1)
    rate = 40.0
    times = np.arange(200) * 0.05
    inputs = [
        (
            np.stack([np.full(M, rate * t), np.zeros(M)], -1) + 0.5 * rng.standard_normal((M, 2)),
            0.0,
            0.0,
        )
        for t in times
    ]
    out = run(filt, base, inputs)
    errors = np.array(
        [curvature_vectors(e)[0, :, 0].mean() - rate * t for e, t in zip(out, times, strict=True)]
    )
    assert np.max(np.abs(errors[20:])) < 1.0  # 1/m, i.e. < half a step of ramp (2 1/m)
    assert abs(np.mean(errors[20:])) < 0.2  # no systematic lag


def test_more_residual_variance_smooths_more() -> None:
    truth, inputs = noisy_constant(np.random.default_rng(2), 400)
    variances = []
    for scale in (0.3, 1.0, 3.0):
        base = ScriptedBase()
        out = run(KalmanSmoothedEstimator(base, stats(scale)), base, inputs)[100:]
        variances.append(np.mean((np.stack([curvature_vectors(e)[0] for e in out]) - truth) ** 2))
    assert variances[0] > variances[1] > variances[2]


def test_reset_clears_state_and_resets_the_base() -> None:
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, stats())
    _, inputs = noisy_constant(np.random.default_rng(3), 30)
    run(filt, base, inputs)
    filt.reset()
    assert base.resets == 2  # at construction and now
    fresh = np.stack([np.full(M, -5.0), np.full(M, 7.0)], -1)
    out = run(filt, base, [(fresh, 0.1, 42.0)])[0]
    np.testing.assert_allclose(curvature_vectors(out)[0], fresh, atol=1e-12)
    assert out.force_n[0] == pytest.approx(0.1)
    assert out.force_location_mm[0] == pytest.approx(42.0)


def test_numpy_core_matches_filterpy() -> None:
    rng = np.random.default_rng(4)
    _, inputs = noisy_constant(rng, 40)
    # No contact for a while (location not updated), then contact again.
    inputs = [(c, f if not 10 <= i < 20 else 0.0, loc) for i, (c, f, loc) in enumerate(inputs)]
    results = {}
    for backend in ("numpy", "filterpy"):
        base = ScriptedBase()
        filt = KalmanSmoothedEstimator(
            base, stats(), ProcessNoise(50.0, 3.0, 20.0), backend=backend
        )
        results[backend] = run(filt, base, inputs)
    for a, b in zip(results["numpy"], results["filterpy"], strict=True):
        np.testing.assert_allclose(a.curvature_per_m, b.curvature_per_m, rtol=1e-10)
        np.testing.assert_allclose(a.force_n, b.force_n, rtol=1e-10)
        np.testing.assert_allclose(a.force_location_mm, b.force_location_mm, rtol=1e-10)


def test_location_holds_while_there_is_no_contact() -> None:
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, stats())
    c = np.ones((M, 2))
    run(filt, base, [(c, 0.3, 50.0)] * 20)
    out = run(filt, base, [(c, 0.0, 0.0)] * 5)
    assert all(abs(e.force_location_mm[0] - 50.0) < 1.0 for e in out)


def test_shape_only_base_keeps_force_nan_and_matches_on_a_constant_bend() -> None:
    layout = FiberLayout()
    model = ModelBasedEstimator(layout)
    sensor = FBGSensor(layout, noise=SensorNoiseConfig.off())
    sensor.reset(np.random.default_rng(0))
    strains = sensor.measure(
        CurvatureProfile.constant(120.0, 50.0, 0.3), 0.05, np.random.default_rng(0)
    )
    m = layout.num_samples
    res = ResidualStats(np.full((m, 2), 0.25))
    filt = KalmanSmoothedEstimator(model, res)
    assert filt.name == "model+kalman"
    for _ in range(5):
        out = filt.estimate(strains)
    base = model.estimate(strains)
    assert np.all(np.isnan(out.force_n)) and np.all(np.isnan(out.force_location_mm))
    assert not out.contact.any() and not out.has_force
    np.testing.assert_allclose(out.curvature_per_m, base.curvature_per_m, rtol=1e-9)
    np.testing.assert_allclose(out.tip_mm, base.tip_mm, atol=1e-6)


def test_batch_rows_are_independent_and_batch_size_is_fixed() -> None:
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, stats())
    c = np.stack([np.ones((M, 2)), 5 * np.ones((M, 2))])
    base.push(c, np.array([0.1, 0.2]), np.array([10.0, 20.0]))
    out = filt.estimate(np.zeros((2, M)))
    np.testing.assert_allclose(curvature_vectors(out), c, atol=1e-12)
    with pytest.raises(ValueError, match="batch size"):
        filt.estimate(np.zeros((3, M)))


@pytest.mark.parametrize("bad", [np.zeros(M + 1), np.zeros((2, M - 1)), np.full(M, -np.inf)])
def test_bad_strains_raise(bad: np.ndarray) -> None:
    base = ScriptedBase()
    base.push(np.ones((M, 2)), 0.0, 0.0)
    with pytest.raises(ValueError, match="strains"):
        KalmanSmoothedEstimator(base, stats()).estimate(bad)


def test_residual_variances_measure_the_noise() -> None:
    class NoisyModel(ModelBasedEstimator):
        """Model-based estimator; strains carry noise, the truth is the noise-free bend."""

    layout = FiberLayout()
    model = NoisyModel(layout)
    rng = np.random.default_rng(5)
    sensor = FBGSensor(layout, noise=SensorNoiseConfig(temperature_enabled=False))
    sensor.reset(rng)
    kappas = rng.uniform(0, 100, 50)
    phis = rng.uniform(-np.pi, np.pi, 50)
    strains = np.stack(
        [
            sensor.measure(CurvatureProfile.constant(120.0, k, p), 0.05, rng)
            for k, p in zip(kappas, phis, strict=True)
        ]
    )
    vectors = kappas[:, None] * np.stack([np.cos(phis), np.sin(phis)], -1)
    truth = np.broadcast_to(vectors[:, None, :], (50, 40, 2))
    res = residual_variances(model, strains, truth)
    assert res.curvature_vector_var.shape == (40, 2)
    assert np.all(res.curvature_vector_var > 0) and np.all(res.curvature_vector_var < 10.0)
    assert np.isnan(res.force_var) and np.isnan(res.location_var)
    assert res.num_samples == 50
    # A scripted base with known noise gives back about sigma^2.
    base = ScriptedBase()
    n = 2000
    noise = SIGMA_C * rng.standard_normal((n, M, 2))
    base.push(noise, 0.5 + SIGMA_F * rng.standard_normal(n), 30 + SIGMA_L * rng.standard_normal(n))
    res = residual_variances(
        base, np.zeros((n, M)), np.zeros((n, M, 2)), np.full(n, 0.5), np.full(n, 30.0), batch_size=n
    )
    np.testing.assert_allclose(res.curvature_vector_var, SIGMA_C**2, rtol=0.15)
    assert res.force_var == pytest.approx(SIGMA_F**2, rel=0.15)
    assert res.location_var == pytest.approx(SIGMA_L**2, rel=0.15)


def test_residual_stats_file_roundtrip_and_errors(tmp_path) -> None:
    res = ResidualStats(np.arange(2 * M, dtype=float).reshape(M, 2), float("nan"), 4.0, 7)
    path = tmp_path / "residuals_x.json"
    res.save(path)
    loaded = ResidualStats.load(path)
    np.testing.assert_array_equal(loaded.curvature_vector_var, res.curvature_vector_var)
    assert np.isnan(loaded.force_var) and loaded.location_var == 4.0 and loaded.num_samples == 7
    path.write_text("{not json")
    with pytest.raises(ValueError, match="JSON"):
        ResidualStats.load(path)
    data = res.to_dict()
    data["format_version"] = 99
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="format_version"):
        ResidualStats.load(path)
    with pytest.raises(ValueError, match="nodes"):
        KalmanSmoothedEstimator(ScriptedBase(), ResidualStats(np.ones((M + 1, 2))))


# ---------------------------------------------------------------------------- independent oracles
class TextbookFilter:
    """One constant-velocity channel with Q, R and P0 written out here (not taken from filterpy
    or the estimator): Q = sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] (piecewise-constant white
    acceleration), R = the residual variance, P0 = diag(R, (sigma_a * settle)^2), x0 = (z0, 0)."""

    def __init__(self, r: float, sigma_a: float, settle: float, dt: float) -> None:
        self.r, self.dt = r, dt
        self.f = np.array([[1.0, dt], [0.0, 1.0]])
        self.q = sigma_a**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        self.p0 = np.diag([r, (sigma_a * settle) ** 2])
        self.x: np.ndarray | None = None

    def step(self, z: float | None) -> float:
        if self.x is None:
            if z is not None:
                self.x, self.p = np.array([z, 0.0]), self.p0.copy()
            return z
        self.x, self.p = self.f @ self.x, self.f @ self.p @ self.f.T + self.q
        if z is not None:
            gain = self.p[:, 0] / (self.p[0, 0] + self.r)
            self.x = self.x + gain * (z - self.x[0])
            self.p = self.p - np.outer(gain, self.p[0])
        return float(self.x[0])


def test_q_r_and_p0_per_channel_match_the_written_out_filter() -> None:
    """Each channel uses its own residual variance as R and its group's acceleration std in Q
    and P0: distinct values everywhere, compared over steps with and without contact."""
    dt, noise = 0.1, ProcessNoise(70.0, 3.0, 15.0, rate_settle_s=0.4)
    var = (1.0 + np.arange(2 * M, dtype=float).reshape(M, 2)) ** 2 / 4.0  # per node, per component
    residuals = ResidualStats(var, force_var=0.02, location_var=9.0, num_samples=50)
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, residuals, noise, dt_s=dt)
    rng = np.random.default_rng(6)
    steps = 12
    curvature = 20.0 + np.cumsum(rng.normal(0.0, 3.0, (steps, M, 2)), axis=0)
    force = np.where(np.arange(steps) % 5 == 3, 0.0, 0.4 + 0.05 * rng.standard_normal(steps))
    location = 50.0 + rng.normal(0.0, 3.0, steps)
    out = run(filt, base, list(zip(curvature, force, location, strict=True)))
    refs_c = [[TextbookFilter(var[n, k], 70.0, 0.4, dt) for k in range(2)] for n in range(M)]
    ref_f, ref_l = TextbookFilter(0.02, 3.0, 0.4, dt), TextbookFilter(9.0, 15.0, 0.4, dt)
    for t in range(steps):
        expected_c = [[refs_c[n][k].step(curvature[t, n, k]) for k in range(2)] for n in range(M)]
        np.testing.assert_allclose(curvature_vectors(out[t])[0], expected_c, rtol=1e-9)
        assert out[t].force_n[0] == pytest.approx(ref_f.step(force[t]), rel=1e-9)
        touching = force[t] > 0.02  # the scripted base's contact flag
        expected_l = ref_l.step(location[t] if touching else None)
        assert out[t].force_location_mm[0] == pytest.approx(expected_l, rel=1e-9)


def test_steady_state_gain_is_the_analytic_alpha_beta() -> None:
    """After convergence the filter is the alpha-beta filter of tracking index
    lambda = sigma_a dt^2 / sigma_r (Kalata 1984):
    alpha = -(l^2 + 8 l - (l + 4) sqrt(l^2 + 8 l)) / 8, beta = (l^2 + 4 l - l sqrt(l^2 + 8 l)) / 4.
    Measured from the response to a unit innovation: the estimate jumps by alpha, and the next
    prediction is alpha + beta."""
    dt, sigma_a, sigma_r = 0.05, 8.0, 0.05
    lam = sigma_a * dt**2 / sigma_r
    root = math.sqrt(lam**2 + 8 * lam)
    alpha = -(lam**2 + 8 * lam - (lam + 4) * root) / 8
    beta = (lam**2 + 4 * lam - lam * root) / 4
    residuals = ResidualStats(np.full((M, 2), sigma_r**2), sigma_r**2, 1.0, 10)
    noise = ProcessNoise(curvature_accel_per_m_s2=sigma_a, force_accel_n_s2=sigma_a)
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, residuals, noise, dt_s=dt)
    zero = np.zeros((M, 2))
    run(filt, base, [(zero, 0.0, 0.0)] * 400)
    jump = run(filt, base, [(zero + 1.0, 1.0, 0.0)])[0]
    after = run(filt, base, [(zero, 0.0, 0.0)])[0]
    assert jump.force_n[0] == pytest.approx(alpha, rel=1e-6)
    np.testing.assert_allclose(curvature_vectors(jump)[0], alpha, rtol=1e-6)
    # after a zero measurement: (1 - alpha) * prediction, the prediction being alpha + beta
    assert after.force_n[0] == pytest.approx((1 - alpha) * (alpha + beta), rel=1e-6)
    np.testing.assert_allclose(curvature_vectors(after)[0], (1 - alpha) * (alpha + beta), rtol=1e-6)
    assert 0.0 < alpha < 1.0 and beta > 0.0


def test_a_zero_residual_keeps_the_measurement_and_nan_residuals_are_finite() -> None:
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, ResidualStats(np.zeros((M, 2)), 0.0, 0.0, 1))
    values = [np.full((M, 2), v) for v in (5.0, 9.0, -4.0)]
    out = run(filt, base, [(c, 0.3, 40.0) for c in values])
    for c, est in zip(values, out, strict=True):
        np.testing.assert_allclose(curvature_vectors(est)[0], c, atol=1e-6)
    # force measured but no force residual known: the filter still runs and stays finite
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, ResidualStats(np.ones((M, 2))))
    out = run(filt, base, [(np.ones((M, 2)), 0.3, 40.0)] * 3)
    assert np.isfinite(out[-1].force_n[0]) and np.isfinite(out[-1].force_location_mm[0])


# ---------------------------------------------------------------------------- pass-through, limits
class RecordingBase(ScriptedBase):
    """A scripted base with a twist profile that records the truth it is handed."""

    def __init__(self) -> None:
        super().__init__()
        self.truths: list = []

    def estimate(self, strains_ue, truth=None) -> Estimate:
        self.truths.append(truth)
        est = super().estimate(strains_ue, truth)
        twist = np.broadcast_to(np.linspace(-20.0, 20.0, M), est.curvature_per_m.shape)
        return Estimate(**{**vars(est), "twist_rate_rad_per_m": twist})


def test_twist_dead_gratings_and_truth_pass_through_the_filter() -> None:
    base = RecordingBase()
    filt = KalmanSmoothedEstimator(base, stats())
    base.push(np.ones((M, 2)), 0.3, 50.0)
    strains = np.zeros((1, M))
    strains[0, 3] = np.nan
    truth = object()
    out = filt.estimate(strains, truth=[truth])
    assert base.truths == [[truth]]
    np.testing.assert_array_equal(out.twist_rate_rad_per_m[0], np.linspace(-20.0, 20.0, M))
    assert out.twist_rate_rad_per_m.dtype == np.float64
    np.testing.assert_array_equal(out.dead_gratings[0], np.arange(M) == 3)
    # the shape is integrated with the twist too
    _, tip = integrate_shape(
        out.curvature_per_m, out.bend_direction_rad, out.twist_rate_rad_per_m, ARCS, TIP
    )
    np.testing.assert_allclose(out.tip_mm, tip, atol=1e-12)


def test_location_is_clipped_to_the_tube_and_contact_is_strictly_above_threshold() -> None:
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, ResidualStats(np.ones((M, 2)), 1e-4, 1e-4))
    c = np.ones((M, 2))
    first = run(filt, base, [(c, 0.02, 0.5)])[0]  # measured for the first time: exactly z
    assert first.force_n[0] == 0.02 and not first.contact[0]  # 0.02 N is not above 0.02 N
    assert first.force_location_mm[0] == 0.5
    filt.reset()
    out = run(filt, base, [(c, 0.3, TIP + 30.0)])[0]
    assert out.force_location_mm[0] == TIP and out.contact[0]
    filt.reset()
    out = run(filt, base, [(c, 0.3, -4.0)])[0]
    assert out.force_location_mm[0] == 0.0
    np.testing.assert_allclose(
        out.force_distribution_n,
        gaussian_force_distribution(out.force_n, out.force_location_mm, ARCS),
    )


def test_a_contact_without_a_location_leaves_the_location_unmeasured() -> None:
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, stats())
    out = run(filt, base, [(np.ones((M, 2)), 0.3, np.nan)] * 2)
    assert np.isnan(out[-1].force_location_mm[0]) and out[-1].force_n[0] > 0.0


def test_a_shape_only_base_keeps_its_own_force_distribution_and_contact() -> None:
    class ShapeOnly(ScriptedBase):
        def estimate(self, strains_ue, truth=None):
            est = super().estimate(strains_ue, truth)
            marker = np.full_like(est.force_distribution_n, 0.125)
            return Estimate(**{**vars(est), "force_distribution_n": marker})

    base = ShapeOnly()
    filt = KalmanSmoothedEstimator(base, ResidualStats(np.ones((M, 2))))
    out = run(filt, base, [(np.ones((M, 2)), np.nan, np.nan)] * 2)[-1]
    np.testing.assert_array_equal(out.force_distribution_n, 0.125)
    assert not out.contact[0] and np.isnan(out.force_n[0]) and out.contact.dtype == np.bool_


def test_contact_follows_the_smoothed_force_not_the_raw_one() -> None:
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, stats(), ProcessNoise(40.0, 1.0, 10.0))
    c = np.ones((M, 2))
    run(filt, base, [(c, 0.3, 50.0)] * 20)
    out = run(filt, base, [(c, 0.0, 0.0)])[0]  # the base reports no contact this step
    assert out.force_n[0] > 0.02 and out.contact[0] and out.contact.dtype == np.bool_


def test_explicit_arcs_override_the_bases_and_missing_ones_are_an_error() -> None:
    arcs = np.linspace(5.0, 100.0, M)
    residuals = stats()
    filt = KalmanSmoothedEstimator(ScriptedBase(), residuals, node_arc_mm=arcs, tip_arc_mm=110.0)
    np.testing.assert_array_equal(filt.node_arc_mm, arcs)
    assert filt.tip_arc_mm == 110.0 and filt.node_arc_mm.dtype == np.float64
    assert filt.residuals is residuals

    class NoArcs(ScriptedBase):
        node_arc_mm = None

    class NoTip(ScriptedBase):
        tip_arc_mm = None

    message = (
        r"^KalmanSmoothedEstimator: pass node_arc_mm and tip_arc_mm \(the base estimator "
        r"does not define them\)$"
    )
    for base in (NoArcs(), NoTip()):
        with pytest.raises(ValueError, match=message):
            KalmanSmoothedEstimator(base, stats())

    class Bare(Estimator):
        name = "bare"

        def estimate(self, strains_ue, truth=None):
            raise AssertionError

    with pytest.raises(ValueError, match=message):
        KalmanSmoothedEstimator(Bare(M), stats())
    assert KalmanSmoothedEstimator(Bare(M), stats(), node_arc_mm=arcs, tip_arc_mm=120).name == (
        "bare+kalman"
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"dt_s": 0.0}, r"^dt_s must be finite and > 0, got 0\.0$"),
        ({"dt_s": math.inf}, r"^dt_s must be finite and > 0, got inf$"),
        ({"backend": "torch"}, r"^backend must be 'numpy' or 'filterpy', got 'torch'$"),
        ({"node_arc_mm": np.zeros(M + 1)}, rf"^node_arc_mm must have shape \({M},\)$"),
    ],
)
def test_constructor_errors(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        KalmanSmoothedEstimator(ScriptedBase(), stats(), **kwargs)


def test_constructor_type_errors() -> None:
    with pytest.raises(ValueError, match=r"^KalmanSmoothedEstimator: base must be an Estimator"):
        KalmanSmoothedEstimator(object(), stats())
    with pytest.raises(ValueError, match=r"^residuals must be a ResidualStats, got \{\}$"):
        KalmanSmoothedEstimator(ScriptedBase(), {})
    filt = KalmanSmoothedEstimator(ScriptedBase(), stats())
    base = filt.base
    base.push(np.ones((M, 2)), 0.0, 0.0)
    filt.estimate(np.zeros((2, M)))
    with pytest.raises(
        ValueError, match=r"^scripted\+kalman: batch size changed from 2 to 1; call reset\(\)$"
    ):
        filt.estimate(np.zeros((1, M)))


@pytest.mark.parametrize("name", ["curvature_accel_per_m_s2", "force_accel_n_s2",
                                  "location_accel_mm_s2", "rate_settle_s"])  # fmt: skip
@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_process_noise_must_be_finite_and_positive(name: str, bad: float) -> None:
    with pytest.raises(ValueError, match=rf"^ProcessNoise\.{name} must be finite and > 0, got "):
        ProcessNoise(**{name: bad})


def test_residual_stats_validation_and_conversion() -> None:
    res = ResidualStats([[1, 2]], force_var=0, location_var=3, num_samples=7.0)
    assert res.curvature_vector_var.dtype == np.float64
    assert not res.curvature_vector_var.flags.writeable
    assert res.num_nodes == 1 and res.num_samples == 7 and isinstance(res.num_samples, int)
    assert isinstance(res.force_var, float) and res.location_var == 3.0
    shape = r"^curvature_vector_var must have shape \(M, 2\), got "
    for bad in (np.zeros((0, 2)), np.zeros((3, 3)), np.zeros(2), np.zeros((2, 2, 2))):
        with pytest.raises(ValueError, match=shape):
            ResidualStats(bad)
    for bad in (np.full((2, 2), -1.0), np.full((2, 2), np.nan), np.full((2, 2), np.inf)):
        with pytest.raises(ValueError, match=r"^curvature_vector_var must be finite and >= 0$"):
            ResidualStats(bad)
    for name in ("force_var", "location_var"):
        for bad in (-1.0, math.inf):
            with pytest.raises(ValueError, match=rf"^{name} must be NaN or finite and >= 0, got "):
                ResidualStats(np.ones((2, 2)), **{name: bad})


def test_residual_stats_dict_form() -> None:
    res = ResidualStats(np.ones((2, 2)), force_var=0.25, location_var=math.nan, num_samples=3)
    data = res.to_dict()
    assert data["force_var"] == 0.25 and data["location_var"] is None  # NaN as null
    back = ResidualStats.from_dict(data)
    assert back.force_var == 0.25 and math.isnan(back.location_var) and back.num_samples == 3
    del data["num_samples"]
    assert ResidualStats.from_dict(data).num_samples == 0
    with pytest.raises(ValueError, match=r"^ResidualStats\.from_dict: unknown keys \['extra'\]$"):
        ResidualStats.from_dict({**data, "extra": 1})
    with pytest.raises(ValueError, match=r"^ResidualStats\.from_dict expects a dict, got list$"):
        ResidualStats.from_dict([1])


def test_residual_variances_inputs_and_edge_cases() -> None:
    import warnings

    base = ScriptedBase()
    base.push(np.ones((M, 2)), np.array([0.5, 0.02]), np.array([30.0, 99.0]))
    zeros, truth_c = np.zeros((2, M)), np.ones((2, M, 2))
    shapes = (
        r"^residual_variances: strains must be \(N, M\) and truth curvature vectors "
        r"\(N, M, 2\), got "
    )
    with pytest.raises(ValueError, match=shapes + r"\(8,\) and \(8, 2\)$"):
        residual_variances(base, np.zeros(M), np.ones((M, 2)))
    with pytest.raises(ValueError, match=shapes):
        residual_variances(base, zeros, np.ones((2, M, 3)))
    with pytest.raises(ValueError, match=r"^residual_variances: needs at least one sample$"):
        residual_variances(base, np.zeros((0, M)), np.zeros((0, M, 2)))
    one = residual_variances(scripted_with(0.5, 30.0), np.zeros((1, M)), np.ones((1, M, 2)))
    assert one.num_samples == 1
    np.testing.assert_allclose(one.curvature_vector_var, 0.0, atol=1e-20)
    # no force truth: no force statistics even though the base gives a force
    res = residual_variances(base, zeros, truth_c)
    assert math.isnan(res.force_var) and math.isnan(res.location_var)
    # force truth as a column; the sample at exactly the contact threshold is not "touching"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no empty-mean warning either
        res = residual_variances(
            base, zeros, truth_c, np.array([[0.4], [0.02]]), np.array([[33.0], [0.0]])
        )
        assert res.force_var == pytest.approx((0.1**2 + 0.0**2) / 2)
        assert res.location_var == pytest.approx(9.0)  # only the first sample touches
        res = residual_variances(base, zeros, truth_c, np.array([0.0, 0.02]), np.zeros(2))
    assert math.isnan(res.location_var)
    # both touching, truths as columns: residuals -3 and -1 mm
    res = residual_variances(
        base, zeros, truth_c, np.array([[0.4], [0.5]]), np.array([[33.0], [100.0]])
    )
    assert res.location_var == pytest.approx((9.0 + 1.0) / 2)


def scripted_with(force: float, location: float) -> ScriptedBase:
    base = ScriptedBase()
    base.push(np.ones((M, 2)), force, location)
    return base


def test_a_contact_that_loses_its_location_keeps_the_filtered_one() -> None:
    base = ScriptedBase()
    filt = KalmanSmoothedEstimator(base, stats())
    c = np.ones((M, 2))
    held = run(filt, base, [(c, 0.3, 70.0)] * 10)[-1].force_location_mm[0]
    # Still in contact, but the base gives no location: predicted, not pulled toward 0.
    out = run(filt, base, [(c, 0.3, np.nan)] * 5)
    for est in out:
        assert est.force_location_mm[0] == pytest.approx(held, abs=0.5)


def test_a_nan_residual_variance_reads_as_one() -> None:
    """A channel whose validation residual is unknown (NaN) gets a measurement variance of 1."""
    rng = np.random.default_rng(9)
    _, inputs = noisy_constant(rng, 12)
    outs = []
    for force_var in (np.nan, 1.0):
        base = ScriptedBase()
        residuals = ResidualStats(np.full((M, 2), SIGMA_C**2), force_var, SIGMA_L**2, 100)
        outs.append(run(KalmanSmoothedEstimator(base, residuals), base, inputs))
    for a, b in zip(*outs, strict=True):
        assert a.force_n.tobytes() == b.force_n.tobytes()
    # and 1 is not what a small variance gives (the test can tell them apart)
    base = ScriptedBase()
    small = ResidualStats(np.full((M, 2), SIGMA_C**2), SIGMA_F**2, SIGMA_L**2, 100)
    other = run(KalmanSmoothedEstimator(base, small), base, inputs)
    assert other[-1].force_n[0] != outs[1][-1].force_n[0]


def test_each_backend_runs_its_own_filter_and_the_base_decides_the_strains(monkeypatch) -> None:
    """``backend="filterpy"`` runs filterpy's predict per scalar filter and the default numpy
    core does not call it; a smoothed estimator reads the strains its base reads (an in-situ
    network's corrected strains: the env turns the routine on from ``in_situ_strains``)."""
    import estimators.kalman as kalman
    from estimators.registry import make_estimator

    calls = []
    original = kalman.filterpy_predict

    def counting(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(kalman, "filterpy_predict", counting)
    rng = np.random.default_rng(7)
    _, inputs = noisy_constant(rng, 3)
    for backend, expected in (("numpy", False), ("filterpy", True)):
        calls.clear()
        base = ScriptedBase()
        filt = KalmanSmoothedEstimator(
            base, stats(), ProcessNoise(50.0, 3.0, 20.0), backend=backend
        )
        assert filt.backend == backend
        run(filt, base, inputs)
        assert bool(calls) is expected, backend
    assert make_estimator("conv1d_kidney_in_situ+kalman").in_situ_strains is True
    assert make_estimator("conv1d+kalman").in_situ_strains is False
