"""simulate(): drivers plan the cycles, the machine model computes the physics, the sensors measure.

Runs are organised in sessions (a driver's shift on one site: same driver,
material, surface and heap-truck geometry for a few cycles, with per-cycle
variation), as the paper's data came from several drivers on several days.
Everything random comes from one numpy Generator seeded with `seed`, so the
same arguments give the same arrays, bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S, Phase
from can_gateway.sim.driver import (
    DRIVER_PROFILES,
    KMH,
    PROFILES,
    CycleContext,
    CycleDriver,
    Plan,
)
from can_gateway.sim.machine import MATERIALS, SITES, MachineParams, machine_states
from can_gateway.sim.sensors import measure

FloatArray = npt.NDArray[np.float64]

# Default site mix: mostly gravel yards, some paved, a few soft (sand) sites.
_SITE_WEIGHTS = {"paved": 0.3, "gravel": 0.6, "soft": 0.1}


@dataclass(frozen=True, slots=True)
class CycleInfo:
    """One Y cycle: who, where, with what, and its samples [start, end)."""

    index: int
    driver: str
    material: str
    site: str
    rolling_resistance: float
    distance_m: float  # heap to truck
    angle_deg: float  # between the reverse-out line and the heap-truck line
    payload_kg: float
    start: int  # first sample index (inclusive)
    end: int  # last sample index + 1 (exclusive)
    redig: bool
    pause: bool
    start_loaded: bool  # the cycle begins on the way to the truck, not with loading


@dataclass
class SimulationResult:
    """One continuous simulated recording at 50 Hz; every array has one row per sample.

    - t: sample instants t0 + k * 0.02 [s, epoch], the clock of the bus log;
    - signals: (N, 5) sensor readings in INPUT_SIGNALS order and DBC units
      (bar, km/h signed, selector 0 N / 1 F / 2 R), lagged, noisy, clipped and
      quantised exactly as the bus carries them;
    - phase / phase_clean: labels 0 travel, 1 loading, 2 unloading, after and
      before label noise (definitions: can_gateway.sim.driver);
    - cycle, driver: cycle index and index into DRIVER_PROFILES per sample;
    - cycles_info: one CycleInfo per cycle;
    - state: noise-free physics (SI units unless the key says otherwise):
      velocity_mps, accel_mps2, mass_kg, payload_kg, traction_force_n (signed,
      forward positive), rolling_force_n, heap_force_n, traction_power_w
      (signed), brake_power_w (>= 0, taken out of the motion by the drive line),
      drive_pressure_bar, boom_height_m, boom_pressure_bar, boom_lift_power_w
      (>= 0, hydraulic power into lifting), bucket_angle_deg,
      bucket_pressure_bar, rolling_resistance, selector.
    """

    t: npt.NDArray[np.float64]
    signals: npt.NDArray[np.float64]
    phase: npt.NDArray[np.int8]
    phase_clean: npt.NDArray[np.int8]
    cycle: npt.NDArray[np.int32]
    cycles_info: list[CycleInfo]
    state: dict[str, npt.NDArray[np.float64]]
    driver: npt.NDArray[np.int8]
    seed: int = 0
    label_noise: float = 0.0
    params: MachineParams = field(default_factory=MachineParams)

    @property
    def duration_s(self) -> float:
        return len(self.t) * SAMPLE_PERIOD_S

    def phase_shares(self, clean: bool = True) -> dict[str, float]:
        labels = self.phase_clean if clean else self.phase
        n = max(len(labels), 1)
        return {
            ph.label: float(np.count_nonzero(labels == ph)) / n
            for ph in (Phase.TRAVEL, Phase.LOADING, Phase.UNLOADING)
        }

    def signal(self, name: str) -> npt.NDArray[np.float64]:
        return self.signals[:, INPUT_SIGNALS.index(name)]

    def slice(self, start: int, stop: int) -> SimulationResult:
        """Samples start..stop-1 (e.g. a few seconds for a quick test); cycles cut to the window."""
        start, stop, _ = slice(start, stop).indices(len(self.t))
        infos = [
            replace(c, start=max(c.start, start) - start, end=min(c.end, stop) - start)
            for c in self.cycles_info
            if c.end > start and c.start < stop
        ]
        return SimulationResult(
            t=self.t[start:stop],
            signals=self.signals[start:stop],
            phase=self.phase[start:stop],
            phase_clean=self.phase_clean[start:stop],
            cycle=self.cycle[start:stop],
            cycles_info=infos,
            state={k: v[start:stop] for k, v in self.state.items()},
            driver=self.driver[start:stop],
            seed=self.seed,
            label_noise=self.label_noise,
            params=self.params,
        )


@dataclass
class _Session:
    driver: str
    material: str
    site: str
    distance_m: float
    angle_deg: float
    density: float
    cycles: int


def _check_args(
    cycles: int,
    drivers: Sequence[str] | None,
    material: str | None,
    label_noise: float,
    site: str | None,
    distance_m: float | None,
    angle_deg: float | None,
) -> tuple[str, ...]:
    if not isinstance(cycles, int | np.integer) or cycles < 1:
        raise ValueError(f"cycles must be an integer >= 1, got {cycles!r}")
    if isinstance(drivers, str):
        drivers = (drivers,)
    chosen = tuple(drivers) if drivers else DRIVER_PROFILES
    unknown = [d for d in chosen if d not in PROFILES]
    if unknown:
        raise ValueError(
            f"unknown driver profile(s) {unknown}; known: {', '.join(DRIVER_PROFILES)}"
        )
    if material is not None and material not in MATERIALS:
        raise ValueError(f"material must be one of {sorted(MATERIALS)}, got {material!r}")
    if site is not None and site not in SITES:
        raise ValueError(f"site must be one of {sorted(SITES)}, got {site!r}")
    if not 0.0 <= label_noise < 1.0:
        raise ValueError(f"label_noise must be in [0, 1), got {label_noise}")
    if distance_m is not None and not 4.0 <= distance_m <= 60.0:
        raise ValueError(f"distance_m must be within 4..60 m, got {distance_m}")
    if angle_deg is not None and not 10.0 <= angle_deg <= 120.0:
        raise ValueError(f"angle_deg must be within 10..120 degrees, got {angle_deg}")
    return chosen


def _sessions(
    rng: np.random.Generator,
    cycles: int,
    drivers: tuple[str, ...],
    material: str | None,
    site: str | None,
    distance_m: float | None,
    angle_deg: float | None,
) -> list[_Session]:
    order = list(rng.permutation(len(drivers)))
    sessions: list[_Session] = []
    left = cycles
    while left > 0:
        n = min(left, int(rng.integers(2, 7)))
        mat = material or ("wet" if rng.random() < 0.4 else "dry")
        lo, hi = MATERIALS[mat]
        surface = site or str(rng.choice(list(_SITE_WEIGHTS), p=list(_SITE_WEIGHTS.values())))
        sessions.append(
            _Session(
                driver=drivers[order[len(sessions) % len(drivers)]],
                material=mat,
                site=surface,
                distance_m=distance_m if distance_m is not None else float(rng.uniform(8.0, 20.0)),
                angle_deg=angle_deg if angle_deg is not None else float(rng.uniform(35.0, 75.0)),
                density=float(rng.uniform(lo, hi)),
                cycles=n,
            )
        )
        left -= n
    return sessions


def _geometry(
    rng: np.random.Generator, distance: float, angle_deg: float
) -> tuple[float, float, float]:
    """Reverse-out length, truck run, reverse from the truck for heap-truck `distance` at `angle`."""
    reverse_out = float(np.clip(distance * rng.uniform(0.45, 0.6), 4.0, 25.0))
    cos = np.cos(np.radians(angle_deg))
    truck_run = float(
        np.sqrt(max(reverse_out**2 + distance**2 - 2 * reverse_out * distance * cos, 16.0))
    )
    reverse_truck = truck_run * float(rng.uniform(0.8, 1.0))
    return reverse_out, truck_run, reverse_truck


def simulate(
    cycles: int,
    seed: int,
    *,
    drivers: Sequence[str] | None = None,
    material: str | None = None,
    distance_m: float | None = None,
    angle_deg: float | None = None,
    label_noise: float = 0.0,
    t0: float = 1_700_000_000.0,
    site: str | None = None,
    params: MachineParams | None = None,
) -> SimulationResult:
    """Simulate `cycles` Y cycles at 50 Hz; None arguments are varied by the seed (see module docs).

    `drivers` are rotated session by session; `site` picks the rolling resistance
    (paved 0.01, gravel 0.05, soft 0.3).
    """
    chosen = _check_args(cycles, drivers, material, label_noise, site, distance_m, angle_deg)
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    machine = params or MachineParams()
    rng = np.random.default_rng(seed)
    plan = Plan(machine)
    actor = CycleDriver(plan, rng)
    infos: list[CycleInfo] = []
    rolling = []
    index = 0
    heap_distance: float | None = None
    for session in _sessions(rng, cycles, chosen, material, site, distance_m, angle_deg):
        profile = PROFILES[session.driver]
        for _ in range(session.cycles):
            dist = (
                session.distance_m
                if distance_m is not None
                else session.distance_m * float(rng.uniform(0.9, 1.1))
            )
            ang = (
                session.angle_deg
                if angle_deg is not None
                else session.angle_deg + float(rng.normal(0, 4.0))
            )
            reverse_out, truck_run, reverse_truck = _geometry(rng, dist, ang)
            payload = machine.bucket_volume_m3 * session.density * float(rng.uniform(0.9, 1.05))
            ctx = CycleContext(
                profile=profile,
                material=session.material,
                rolling_resistance=SITES[session.site],
                payload_kg=payload,
                heap_distance_m=heap_distance if heap_distance is not None else reverse_out,
                reverse_out_m=reverse_out,
                truck_run_m=truck_run,
                reverse_truck_m=reverse_truck,
                speed_factor=float(np.exp(rng.normal(0, profile.variability))),
                time_factor=float(np.exp(rng.normal(0, profile.variability))),
            )
            start = plan.length
            actor.paused = actor.redig = False
            start_loaded = index == 0 and rng.random() < 0.5
            if start_loaded:
                plan.payload, plan.angle, plan.height = payload, 45.0, 0.8
                actor.truck_run(ctx)
            elif rng.random() < 0.06:
                actor.reposition(ctx)
            actor.heap_run(ctx)
            actor.truck_run(ctx)
            heap_distance = reverse_out * float(rng.uniform(0.9, 1.1))
            infos.append(
                CycleInfo(
                    index=index,
                    driver=session.driver,
                    material=session.material,
                    site=session.site,
                    rolling_resistance=SITES[session.site],
                    distance_m=dist,
                    angle_deg=ang,
                    payload_kg=payload,
                    start=start,
                    end=plan.length,
                    redig=actor.redig,
                    pause=actor.paused,
                    start_loaded=start_loaded,
                )
            )
            rolling.append(np.full(plan.length - start, SITES[session.site]))
            index += 1

    planned = plan.arrays()
    n = plan.length
    state = machine_states(
        velocity_mps=planned["velocity"],
        push_n=planned["push"],
        selector=planned["selector"],
        boom_height_m=planned["height"],
        ground_support=planned["ground"],
        boom_dig_bar=planned["boom_dig"],
        bucket_angle_deg=planned["angle"],
        bucket_dig_bar=planned["bucket_dig"],
        payload_kg=planned["payload"],
        rolling_resistance=np.concatenate(rolling),
        dt=SAMPLE_PERIOD_S,
        params=machine,
    )
    state["selector"] = planned["selector"]
    physical = np.column_stack(
        [
            state["bucket_pressure_bar"],
            state["velocity_mps"] / KMH,
            planned["selector"],
            state["drive_pressure_bar"],
            state["boom_pressure_bar"],
        ]
    )
    signals = measure(physical, rng)
    phase_clean = planned["phase"].astype(np.int8)
    phase = _label_noise(phase_clean, label_noise, rng)
    cycle = np.empty(n, dtype=np.int32)
    driver = np.empty(n, dtype=np.int8)
    for info in infos:
        cycle[info.start : info.end] = info.index
        driver[info.start : info.end] = DRIVER_PROFILES.index(info.driver)
    t = t0 + np.arange(n, dtype=np.float64) * SAMPLE_PERIOD_S
    return SimulationResult(
        t=t,
        signals=signals,
        phase=phase,
        phase_clean=phase_clean,
        cycle=cycle,
        cycles_info=infos,
        state=state,
        driver=driver,
        seed=seed,
        label_noise=label_noise,
        params=machine,
    )


def _label_noise(
    clean: npt.NDArray[np.int8], share: float, rng: np.random.Generator
) -> npt.NDArray[np.int8]:
    """Mislabel exactly round(share * N) samples, each to one of the two other classes."""
    noisy = clean.copy()
    k = round(share * len(clean))
    if k == 0:
        return noisy
    idx = rng.choice(len(clean), size=k, replace=False)
    noisy[idx] = ((clean[idx].astype(np.int16) + rng.integers(1, 3, size=k)) % 3).astype(np.int8)
    return noisy
