"""The simulated data-collection protocols: one simulator and one sensor (a
:class:`SimulationProtocol`) running the static, dynamic or kidney protocol for a seeded sample
or trajectory, rebuilt in every worker from picklable :class:`GeneratorSettings`.

Units: mm, N, rad, 1/m, rad/m, microstrain (µε), s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from estimators.data.container import PAPER_INITIAL_BENDS_DEG, contact_columns
from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.sensing.in_situ_calibration import CalibrationFixture
from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.sim.scenes import KidneyScene, ProbeScene
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator

#: The dynamic protocol's sweeps: out to 270 deg and back, turning back early where the contact
#: passes the set's largest probe force (``"turn-back"``), or always the whole way (``"full"``).
SWEEPS = ("turn-back", "full")
DEFAULT_SWEEP = "turn-back"


# ---------------------------------------------------------------------- generation settings
@dataclass(frozen=True)
class GeneratorSettings:
    """Everything a worker needs to rebuild the generator (picklable, JSON-able via asdict)."""

    kind: str
    noise: dict
    contact_threshold_n: float
    max_force_n: float
    contact_span_mm: float
    settle_s: float
    max_settle_s: float
    settle_window_s: float
    settle_force_tol_n: float
    settle_tip_tol_mm: float
    control_period_s: float
    # static
    contact_probability: float = 0.0
    # dynamic
    initial_bends_deg: tuple[float, ...] = PAPER_INITIAL_BENDS_DEG
    bend_jitter_deg: float = 0.0
    min_force_n: float = 0.0
    sweep: str = DEFAULT_SWEEP
    # kidney
    anatomy_seeds: tuple[tuple[int, ...], ...] = ()
    voxel_mm: float = 0.75
    mesh_dir: str | None = None
    insertion_range_mm: tuple[float, float] = (20.0, 40.0)
    max_roll_rad: float = 0.0
    bend_speed_fraction: float = 1.0
    turn_back_force_n: float = 0.0
    motion: str = "sweep"
    num_waypoints: int = 0
    # device calibration spread (per-grating transfer error, relative; angle error, rad)
    transfer_std_rel: float | None = None
    angle_std_rad: float | None = None
    # one device for every sample (the paper's platform): its calibration seed; None = a new
    # device per sample / trajectory
    device_seed: int | None = None
    # run the in-situ calibration routine on every device (its corrected strains are recorded)
    in_situ: bool = False

    @classmethod
    def from_metadata(cls, metadata: dict) -> GeneratorSettings:
        """The settings a data set was generated with, from its metadata (``kind``, ``noise``
        and the ``generator`` fields :mod:`~estimators.data.generation` wrote; the count and
        other extra keys there are not settings and are skipped)."""
        names = {f.name for f in fields(cls)} - {"kind", "noise"}
        known = {k: v for k, v in dict(metadata.get("generator", {})).items() if k in names}
        for key in ("initial_bends_deg", "insertion_range_mm"):
            if key in known:
                known[key] = tuple(known[key])
        known["anatomy_seeds"] = tuple(tuple(s) for s in known.get("anatomy_seeds", ()))
        return cls(kind=metadata["kind"], noise=dict(metadata["noise"]), **known)


class SimulationProtocol:
    """One simulator and one sensor, producing rows for sample / trajectory seeds."""

    def __init__(self, settings: GeneratorSettings) -> None:

        self.settings = settings
        spread = {}
        if settings.transfer_std_rel is not None:
            spread["transfer_std_rel"] = settings.transfer_std_rel
        if settings.angle_std_rad is not None:
            spread["angle_std_rad"] = settings.angle_std_rad
        noise = SensorNoiseConfig.from_dict(settings.noise)
        if settings.device_seed is None:
            self.sensor = FBGSensor(noise=noise, randomize_calibration=True, **spread)
        else:
            self.sensor = FBGSensor.for_device(settings.device_seed, noise=noise, **spread)
        if settings.in_situ:
            self.sensor.in_situ = CalibrationFixture()
        if settings.kind == "kidney":
            scene = KidneyScene(
                build_anatomies(settings.anatomy_seeds),
                voxel_mm=settings.voxel_mm,
                mesh_dir=settings.mesh_dir,
                visual_meshes=False,  # SDF contact; nothing is rendered
            )
        else:
            scene = ProbeScene()
        self.sim = ScopeSimulator(
            scene=scene, node_arc_mm=np.asarray(self.sensor.layout.axial_positions_mm)
        )

    def close(self) -> None:
        self.sim.close()

    def run(self, index: int, seed: np.random.SeedSequence) -> tuple[list[dict], dict]:
        """Rows of sample / trajectory ``index`` and its diagnostics."""
        rng = np.random.default_rng(seed)
        kind = self.settings.kind
        if kind == "static":
            return self._static(index, rng)
        if kind == "dynamic":
            return self._dynamic(index, rng)
        if self.settings.motion == "waypoints":
            return self._kidney_waypoints(index, rng)
        return self._kidney(index, rng)

    # ------------------------------------------------------------------ helpers
    def _start(self, actuators: Any) -> None:
        """Reset the world to ``actuators`` (relaxed), the same however many runs came before.

        pybullet's restoreState keeps the contact points of the last step (the probe's force
        loop would read the previous sample's contact on its first substep), so one substep of
        the initial world, with the probe parked, refreshes them before the real reset.
        """
        self.sim.reset()
        self.sim.settle(self.sim.config.physics_timestep_s)
        self.sim.reset(actuators, relaxed=True)

    def _settle(self) -> float:
        """Hold the actuators until force and tip stop changing; returns the time used, s."""
        s = self.settings
        sim = self.sim
        sim.settle(s.settle_s)
        elapsed = s.settle_s
        previous = sim.ground_truth()
        while elapsed < s.max_settle_s - 1e-9 and not sim.physics_fault:
            sim.settle(s.settle_window_s)
            elapsed += s.settle_window_s
            current = sim.ground_truth()
            force_change = abs(current.max_contact_force_n - previous.max_contact_force_n)
            tip_change = np.linalg.norm(
                current.tip_position_base_mm - previous.tip_position_base_mm
            )
            if force_change < s.settle_force_tol_n and tip_change < s.settle_tip_tol_mm:
                break
            previous = current
        return elapsed

    def _record(
        self,
        rng: np.random.Generator,
        dt_s: float,
        sequence: int,
        step: int,
        commanded_force_n: float,
        commanded_arc_mm: float,
    ) -> dict | None:
        """The ground truth now and one measurement; None after a physics fault."""
        truth = self.sim.ground_truth()
        if self.sim.physics_fault or not truth.is_finite():
            return None
        strains = self.sensor.measure(truth.profile, dt_s, rng)
        force = truth.max_contact_force_n
        contact = force > self.settings.contact_threshold_n
        forces, arcs = contact_columns(truth.contacts, self.settings.contact_threshold_n)
        return {
            "strains_ue": strains.astype(np.float32),
            "curvature_per_m": truth.curvature_per_m,
            "bend_direction_rad": truth.bend_direction_rad,
            "twist_rate_rad_per_m": truth.twist_rate_rad_per_m,
            "curvature_vector_per_m": truth.curvature_vector_per_m,
            "node_positions_mm": truth.node_positions_base_mm,
            "tip_mm": truth.tip_position_base_mm,
            "force_n": force,
            "force_location_mm": truth.dominant_contact.arc_mm if contact else 0.0,
            "contact": bool(contact),
            "sequence_id": sequence,
            "time_index": step,
            "actuators": self.sim.actuators.as_array(),
            "commanded_force_n": commanded_force_n,
            "commanded_arc_mm": commanded_arc_mm,
            "temperature_c": self.sensor.temperature_c,
            "contact_forces_n": forces,
            "contact_arcs_mm": arcs,
        }

    def _probe_draw(
        self, rng: np.random.Generator, min_force_n: float
    ) -> tuple[float, float, float]:
        """Arc (mm) within the distal span, force (N) in (min, max], azimuth 0 or pi (rad)."""
        s = self.settings
        length = self.sim.config.tube_length_mm
        arc = float(rng.uniform(length - s.contact_span_mm, length))
        force = float(min_force_n + (s.max_force_n - min_force_n) * (1.0 - rng.random()))
        azimuth = math.pi * int(rng.integers(2))
        return arc, force, azimuth

    # ------------------------------------------------------------------ kinds
    def _static(self, index: int, rng: np.random.Generator) -> tuple[list[dict], dict]:

        s = self.settings
        max_bend = self.sim.config.max_bend_rad
        for attempt in range(4):
            bend = float(rng.uniform(-max_bend, max_bend))
            with_contact = bool(rng.random() < s.contact_probability)
            arc, force, azimuth = self._probe_draw(rng, 0.0)
            self._start(ActuatorState(bend_rad=bend))
            self.sensor.reset(rng)
            if with_contact:
                self.sim.engage_probe(arc, force, azimuth)
            settle = self._settle()
            row = self._record(
                rng, 0.0, index, 0, force if with_contact else 0.0, arc if with_contact else 0.0
            )
            if row is not None:
                return [row], {"settle_s": settle, "retries": attempt, "dropped_steps": 0}
        raise RuntimeError(f"static sample {index}: physics fault in 4 attempts")

    def _dynamic(self, index: int, rng: np.random.Generator) -> tuple[list[dict], dict]:

        s = self.settings
        base = s.initial_bends_deg[index % len(s.initial_bends_deg)]
        jitter = float(rng.uniform(-s.bend_jitter_deg, s.bend_jitter_deg))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        max_bend = self.sim.config.max_bend_rad
        initial = sign * min(math.radians(base + jitter), max_bend)
        arc, force, azimuth = self._probe_draw(rng, s.min_force_n)
        self._start(ActuatorState(bend_rad=initial))
        self.sensor.reset(rng)
        self.sim.engage_probe(arc, force, azimuth)
        settle = self._settle()
        self.sim.scene.hold()
        rows: list[dict] = []
        row = self._record(rng, 0.0, index, 0, force, arc)
        dropped = 0
        if row is not None:
            rows.append(row)
            limit = s.max_force_n if s.sweep == "turn-back" else math.inf
            for goal in (sign * max_bend, initial):
                while row is not None and abs(self.sim.actuators.bend_rad - goal) > 1e-9:
                    self.sim.step(ActuatorState(bend_rad=goal), s.control_period_s)
                    row = self._record(rng, s.control_period_s, index, len(rows), force, arc)
                    if row is not None:
                        rows.append(row)
                        if row["force_n"] > limit:
                            break  # past the set's range: bend back from here (or stop)
        if row is None:
            dropped = 1
        return rows, {"settle_s": settle, "retries": 0, "dropped_steps": dropped}

    def _kidney_start(self, index: int, rng: np.random.Generator) -> dict | None:
        """Anatomy ``index % count``, the scope in the ureter, a new device: the first row
        (None after a physics fault)."""
        scene = self.sim.scene
        scene.select(index % len(scene.anatomies), 0)
        self._start(ActuatorState(insertion_mm=self.sim.config.insertion_range_mm[0]))
        self.sensor.reset(rng)
        return self._record(rng, 0.0, index, 0, 0.0, 0.0)

    def _kidney(self, index: int, rng: np.random.Generator) -> tuple[list[dict], dict]:

        s = self.settings
        insertion = float(rng.uniform(*s.insertion_range_mm))
        roll = float(rng.uniform(-s.max_roll_rad, s.max_roll_rad))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        config = self.sim.config
        row = self._kidney_start(index, rng)
        if row is None:
            return [], {"settle_s": 0.0, "retries": 0, "dropped_steps": 1}
        rows = [row]
        dt = s.control_period_s
        # the scope's rate limits, roll and bend slowed to bend_speed_fraction
        slow = config.max_rates * np.array([1.0, s.bend_speed_fraction, s.bend_speed_fraction])
        # Insert (backing off 5 mm if the tip meets a wall), bend out (turning back at a
        # contact above turn_back_force_n), bend back to straight.
        phases = [
            ("insert", np.array([insertion, 0.0, 0.0])),
            ("bend", np.array([insertion, roll, sign * config.max_bend_rad])),
            ("return", np.array([insertion, roll, 0.0])),
        ]
        while phases and row is not None:
            name, goal = phases.pop(0)
            while True:
                current = self.sim.actuators.as_array()
                if np.max(np.abs(current - goal)) <= 1e-9:
                    break
                target = current + np.clip(goal - current, -slow * dt, slow * dt)
                self.sim.step(ActuatorState.from_array(target), dt)
                row = self._record(rng, dt, index, len(rows), 0.0, 0.0)
                if row is None:
                    break
                rows.append(row)
                if row["force_n"] > s.turn_back_force_n and name in ("insert", "bend"):
                    if name == "insert":
                        depth = max(config.insertion_range_mm[0], row["actuators"][0] - 5.0)
                        phases = [
                            ("retract", np.array([depth, 0.0, 0.0])),
                            *((n, np.array([depth, *g[1:]])) for n, g in phases),
                        ]
                    break
        return rows, {"settle_s": 0.0, "retries": 0, "dropped_steps": int(row is None)}

    def _kidney_waypoints(self, index: int, rng: np.random.Generator) -> tuple[list[dict], dict]:
        """From the ureter, move toward ``num_waypoints`` random actuator states (insertion, roll
        and bend uniform over the settings' ranges, each at its own fraction of the rate
        limits), backing off (insertion and bend) whenever a contact exceeds
        ``turn_back_force_n``."""
        s = self.settings
        sim, config = self.sim, self.sim.config
        row = self._kidney_start(index, rng)
        if row is None:
            return [], {"settle_s": 0.0, "retries": 0, "dropped_steps": 1}
        rows = [row]
        dt = s.control_period_s
        low = np.array([s.insertion_range_mm[0], -s.max_roll_rad, -config.max_bend_rad])
        high = np.array([s.insertion_range_mm[1], s.max_roll_rad, config.max_bend_rad])
        max_steps = math.ceil(2 * config.max_bend_rad / config.max_bend_rate_rad_s / dt)
        goals = [rng.uniform(low, high) for _ in range(s.num_waypoints)]
        while goals and row is not None:
            goal = goals.pop(0)
            rate = config.max_rates * rng.uniform(s.bend_speed_fraction, 1.0)
            for _ in range(max_steps):
                current = sim.actuators.as_array()
                if np.max(np.abs(current - goal)) <= 1e-9:
                    break
                sim.step(
                    ActuatorState.from_array(
                        current + np.clip(goal - current, -rate * dt, rate * dt)
                    ),
                    dt,
                )
                row = self._record(rng, dt, index, len(rows), 0.0, 0.0)
                if row is None:
                    break
                rows.append(row)
                if row["force_n"] > s.turn_back_force_n:
                    back = row["actuators"].copy()
                    back[0] = max(low[0], back[0] - rng.uniform(3.0, 8.0))
                    back[2] *= rng.uniform(0.3, 0.8)
                    goals.insert(0, back)
                    break
        return rows, {"settle_s": 0.0, "retries": 0, "dropped_steps": int(row is None)}


def build_anatomies(seeds: Sequence[Sequence[int]]) -> list:

    return [sample_kidney(np.random.default_rng(list(seed))) for seed in seeds]
