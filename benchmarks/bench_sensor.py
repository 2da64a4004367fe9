"""Throughput of the helical FBG sensor model (a script, not a test).

Run: ``python benchmarks/bench_sensor.py`` with the package installed (or ``PYTHONPATH=.``
from the repository root). Reports the median over repeats of

* ``FBGSensor.measure`` (one profile, full noise model), the same with the in-situ calibration
  routine's correction (``in_situ=CalibrationFixture()``; the routine itself runs once per
  reset, timed too), and ``FBGSensor.ideal``,
* ``HelixStrainModel.strains_batch`` (many profiles on one arc grid), per call and per profile.

On a loaded machine multi-threaded OpenBLAS makes the large-batch numbers erratic (threads spin
waiting for a busy core); ``OPENBLAS_NUM_THREADS=1`` gives stable figures.
"""

from __future__ import annotations

import numpy as np

from fbg_env.sensing.calibration import Calibration
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.in_situ_calibration import CalibrationFixture
from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sim.ground_truth import CurvatureProfile
from fbg_env.utils.benchmark import median_seconds


def random_profile(rng: np.random.Generator, arc_mm: np.ndarray) -> CurvatureProfile:
    j = arc_mm.shape[0]
    return CurvatureProfile(
        arc_mm, rng.normal(0, 60, (j, 2)), rng.normal(0, 5, j), rng.normal(0, 1e-3, j)
    )


def main() -> None:
    rng = np.random.default_rng(0)
    arc = np.linspace(0.0, 120.0, 41)
    sensor = FBGSensor(calibration=Calibration.from_device_seed(FiberLayout(), 1))
    sensor.reset(rng)
    profile = random_profile(rng, arc)
    m = sensor.num_samples
    print(f"M = {m} samples, {sensor.model.gauge_points} gauge points, profile J = {arc.shape[0]}")

    t = median_seconds(lambda: sensor.measure(profile, 0.05, rng), number=20000)
    print(f"FBGSensor.measure : {t * 1e6:8.2f} µs/call  {1 / t:12,.0f} measurements/s")
    corrected = FBGSensor(
        calibration=Calibration.from_device_seed(FiberLayout(), 1), in_situ=CalibrationFixture()
    )
    corrected.reset(rng)
    t_in_situ = median_seconds(lambda: corrected.measure(profile, 0.05, rng), number=20000)
    print(
        f"  with in-situ    : {t_in_situ * 1e6:8.2f} µs/call  ({t_in_situ / t:.2f}x; the "
        "correction and the temperature compensation)"
    )
    t = median_seconds(lambda: corrected.reset(rng), number=20)
    print(f"  its routine     : {t * 1e3:8.2f} ms per reset (7 poses x 10 readings, the fit)")
    t = median_seconds(lambda: sensor.ideal(profile), number=20000)
    print(f"FBGSensor.ideal   : {t * 1e6:8.2f} µs/call  {1 / t:12,.0f} measurements/s")

    model, calibration = sensor.model, sensor.calibration
    for batch in (1, 256, 4096):
        curv = rng.normal(0, 60, (batch, arc.shape[0], 2))
        twist = rng.normal(0, 5, (batch, arc.shape[0]))
        axial = rng.normal(0, 1e-3, (batch, arc.shape[0]))
        number = max(5, 20000 // batch)
        t = median_seconds(
            lambda c=curv, w=twist, a=axial: model.strains_batch(arc, c, w, a, calibration),
            number=number,
        )
        print(
            f"strains_batch B={batch:5d}: {t * 1e6:10.2f} µs/call  "
            f"{batch / t:12,.0f} profiles/s  {batch * m / t:14,.0f} strains/s"
        )


if __name__ == "__main__":
    main()
