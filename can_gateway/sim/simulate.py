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
from can_gateway.sim.domains import (
    VARIANTS,
    Domain,
    SensorDraw,
    draw_machine,
    draw_sensors,
    draw_site,
)
from can_gateway.sim.driver import (
    ALL_DRIVERS,
    DRIVER_PROFILES,
    KMH,
    PROFILES,
    CycleContext,
    CycleDriver,
    DriverProfile,
    Plan,
)
from can_gateway.sim.machine import MATERIALS, SITES, MachineParams, machine_states
from can_gateway.sim.sensors import dropout_spans, measure, measure_channels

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
    variant: str = "classic"  # domains.VARIANTS name; "classic": drawn from the driver's profile


@dataclass
class SimulationResult:
    """One continuous simulated recording at 50 Hz; every array has one row per sample.

    - t: sample instants t0 + k * 0.02 [s, epoch], the clock of the bus log;
    - signals: (N, 5) sensor readings in INPUT_SIGNALS order and DBC units
      (bar, km/h signed, selector 0 N / 1 F / 2 R), lagged, noisy, clipped and
      quantised exactly as the bus carries them;
    - phase / phase_clean: labels 0 travel, 1 loading, 2 unloading, after and
      before label noise (definitions: can_gateway.sim.driver);
    - cycle, driver: cycle index and index into ALL_DRIVERS per sample;
    - cycles_info: one CycleInfo per cycle;
    - state: noise-free physics (SI units unless the key says otherwise):
      velocity_mps, accel_mps2, mass_kg, payload_kg, traction_force_n (signed,
      forward positive), rolling_force_n, heap_force_n, traction_power_w
      (signed), brake_power_w (>= 0, taken out of the motion by the drive line),
      drive_pressure_bar, boom_height_m, boom_pressure_bar, boom_lift_power_w
      (>= 0, hydraulic power into lifting), bucket_angle_deg,
      bucket_pressure_bar, rolling_resistance, selector.
    - domain, sensors, missing_frames: set by simulate_domain() (see there).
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
    # simulate_domain() only: what was simulated, and the frames each message never sent
    # (buslog omits them: the gateway sees a timeout). Empty for the classic profile.
    domain: Domain | None = None
    sensors: SensorDraw | None = None
    missing_frames: dict[str, npt.NDArray[np.bool_]] = field(default_factory=dict)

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
            domain=self.domain,
            sensors=self.sensors,
            missing_frames={k: v[start:stop] for k, v in self.missing_frames.items()},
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
        raise ValueError(f"unknown driver profile(s) {unknown}; known: {', '.join(ALL_DRIVERS)}")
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
            ctx = _context(
                rng,
                profile,
                session.material,
                SITES[session.site],
                payload,
                heap_distance,
                (reverse_out, truck_run, reverse_truck),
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
    state, physical = _physical(planned, np.concatenate(rolling), machine)
    signals = measure(physical, rng)
    phase_clean = planned["phase"].astype(np.int8)
    phase = _label_noise(phase_clean, label_noise, rng)
    cycle, driver = _per_sample(infos, n)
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


def _context(
    rng: np.random.Generator,
    profile: DriverProfile,
    material: str,
    rolling_resistance: float,
    payload_kg: float,
    heap_distance: float | None,
    geometry: tuple[float, float, float],
) -> CycleContext:
    """One cycle's context; draws the speed and time factors (in this order) from `rng`."""
    reverse_out, truck_run, reverse_truck = geometry
    return CycleContext(
        profile=profile,
        material=material,
        rolling_resistance=rolling_resistance,
        payload_kg=payload_kg,
        heap_distance_m=heap_distance if heap_distance is not None else reverse_out,
        reverse_out_m=reverse_out,
        truck_run_m=truck_run,
        reverse_truck_m=reverse_truck,
        speed_factor=float(np.exp(rng.normal(0, profile.variability))),
        time_factor=float(np.exp(rng.normal(0, profile.variability))),
    )


def _per_sample(
    infos: Sequence[CycleInfo], n: int
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int8]]:
    """Cycle index and driver index (into ALL_DRIVERS) of every sample."""
    cycle = np.empty(n, dtype=np.int32)
    driver = np.empty(n, dtype=np.int8)
    for info in infos:
        cycle[info.start : info.end] = info.index
        driver[info.start : info.end] = ALL_DRIVERS.index(info.driver)
    return cycle, driver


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


def _physical(
    planned: dict[str, FloatArray], rolling: FloatArray, machine: MachineParams
) -> tuple[dict[str, FloatArray], FloatArray]:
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
        rolling_resistance=rolling,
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
    return state, physical


def _domain_geometry(
    rng: np.random.Generator, variant: str, distance: float, angle_deg: float
) -> tuple[float, float, float, float]:
    """Heap-truck distance, reverse-out, truck run and reverse from the truck for a variant."""
    if variant == "short_carry":
        distance = float(rng.uniform(4.0, 8.0))
    elif variant == "v_pattern":  # short and direct: truck close, small angle
        distance, angle_deg = float(rng.uniform(5.0, 9.0)), float(rng.uniform(20.0, 35.0))
    elif variant == "long_carry":
        distance = float(rng.uniform(30.0, 60.0))
    reverse_out, truck_run, reverse_truck = _geometry(rng, distance, angle_deg)
    if variant == "long_carry":  # back out a little, turn, carry far
        reverse_out = float(rng.uniform(5.0, 10.0))
        cos = np.cos(np.radians(angle_deg))
        truck_run = float(
            np.sqrt(max(reverse_out**2 + distance**2 - 2 * reverse_out * distance * cos, 16.0))
        )
        reverse_truck = truck_run * float(rng.uniform(0.8, 1.0))
    return distance, reverse_out, truck_run, reverse_truck


def _run_unit(actor: CycleDriver, ctx: CycleContext, variant: str, start_loaded: bool) -> None:
    """Plan one work unit of `variant` (domains.VARIANTS)."""
    rng = actor.rng
    if variant == "levelling":
        actor.level(ctx)
        return
    if variant == "idle":
        actor.idle(ctx)
        return
    if variant == "no_cycle":
        if rng.random() < 0.5:
            actor.reposition(ctx)
        else:
            actor.road_travel(ctx)
        return
    wait_at_heap = variant == "truck_wait" and rng.random() < 0.3
    wait_at_truck = variant == "truck_wait" and not wait_at_heap
    carry: dict[str, float] = {}
    if variant == "long_carry":  # faster, boom low until the last part of the run
        carry = {
            "cruise_factor": float(rng.uniform(1.3, 1.6)),
            "lift_start": float(rng.uniform(0.6, 0.8)),
        }
    if start_loaded:
        actor.truck_run(ctx, wait=False, **carry)
    actor.heap_run(
        ctx,
        wait=wait_at_heap,
        redig=variant == "redig",
        lift_while_reversing=True
        if variant == "v_pattern"
        else (False if variant == "long_carry" else None),
    )
    actor.truck_run(ctx, wait=wait_at_truck, **carry)


def simulate_domain(
    domain: Domain,
    cycles: int,
    seed: int,
    *,
    label_noise: float = 0.0,
    t0: float = 1_700_000_000.0,
) -> SimulationResult:
    """Simulate `cycles` work units of `domain` at 50 Hz, everything drawn from `seed`.

    One machine (drawn from the domain's class) with one set of sensors (drawn from its
    setup) works on the domain's site in sessions of 2-6 units; each session has one
    driver (the domain's drivers rotated), surface, material and layout. Each unit is a
    variant drawn from the domain's mix with domains.VARIANTS weights: a Y cycle of some
    kind, or a unit that is no cycle (levelling, idle, no_cycle: travel only). The clean
    'y' has no re-dig and no wait: those are the 'redig' and 'truck_wait' variants, so a
    held-out variant never appears through a driver's habits. The machine, the sensors,
    the plan and the dropped frames come from independent streams of `seed`: the same
    seed and machine class give the same machine whatever the other axes are.
    """
    if not isinstance(domain, Domain):
        raise TypeError(f"domain must be a Domain, got {type(domain).__name__}")
    if not isinstance(cycles, int | np.integer) or cycles < 1:
        raise ValueError(f"cycles must be an integer >= 1, got {cycles!r}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not 0.0 <= label_noise < 1.0:
        raise ValueError(f"label_noise must be in [0, 1), got {label_noise}")
    streams = np.random.SeedSequence([int(seed), 14]).spawn(4)
    machine_rng, sensor_rng, rng, frame_rng = (np.random.default_rng(s) for s in streams)
    machine = draw_machine(domain.machine_class, machine_rng)
    sensors = draw_sensors(domain.sensors, sensor_rng)
    weights = domain.variant_weights()
    names, probs = list(weights), np.array(list(weights.values()))
    plan = Plan(machine)
    actor = CycleDriver(plan, rng)
    infos: list[CycleInfo] = []
    rolling: list[FloatArray] = []
    order = list(rng.permutation(len(domain.drivers)))
    heap_distance: float | None = None
    session = 0
    while len(infos) < cycles:
        site = draw_site(domain.site, rng)
        lo, hi = MATERIALS[site.material]
        density = float(rng.uniform(lo, hi))
        driver = domain.drivers[order[session % len(order)]]
        profile = PROFILES[driver]
        session += 1
        for _ in range(min(cycles - len(infos), int(rng.integers(2, 7)))):
            variant = names[int(rng.choice(len(names), p=probs))]
            dist, reverse_out, truck_run, reverse_truck = _domain_geometry(
                rng,
                variant,
                site.distance_m * float(rng.uniform(0.9, 1.1)),
                site.angle_deg + float(rng.normal(0, 4.0)),
            )
            payload = machine.bucket_volume_m3 * density * float(rng.uniform(0.9, 1.05))
            ctx = _context(
                rng,
                profile,
                site.material,
                site.rolling_resistance,
                payload,
                heap_distance,
                (reverse_out, truck_run, reverse_truck),
            )
            start = plan.length
            actor.paused = actor.redig = False
            loads = VARIANTS[variant].loads
            start_loaded = not infos and loads and rng.random() < 0.5
            if start_loaded:
                plan.payload, plan.angle, plan.height = payload, 45.0, 0.8
            _run_unit(actor, ctx, variant, start_loaded)
            heap_distance = reverse_out * float(rng.uniform(0.9, 1.1)) if loads else None
            infos.append(
                CycleInfo(
                    index=len(infos),
                    driver=driver,
                    material=site.material,
                    site=site.site,
                    rolling_resistance=site.rolling_resistance,
                    distance_m=dist,
                    angle_deg=site.angle_deg,
                    payload_kg=payload if loads else 0.0,
                    start=start,
                    end=plan.length,
                    redig=actor.redig,
                    pause=actor.paused or variant == "idle",
                    start_loaded=start_loaded,
                    variant=variant,
                )
            )
            rolling.append(np.full(plan.length - start, site.rolling_resistance))

    planned = plan.arrays()
    n = plan.length
    state, physical = _physical(planned, np.concatenate(rolling) + planned["drag"], machine)
    signals = measure_channels(physical, sensors.channels, rng)
    missing: dict[str, npt.NDArray[np.bool_]] = {}
    for message in ("WL_Hydraulics", "WL_Drive"):
        mask = np.zeros(n, dtype=np.bool_)
        for begin, stop in dropout_spans(n, sensors.missing_per_min, sensors.missing_s, frame_rng):
            mask[begin:stop] = True
        missing[message] = mask
    phase_clean = planned["phase"].astype(np.int8)
    phase = _label_noise(phase_clean, label_noise, rng)
    cycle, driver_index = _per_sample(infos, n)
    return SimulationResult(
        t=t0 + np.arange(n, dtype=np.float64) * SAMPLE_PERIOD_S,
        signals=signals,
        phase=phase,
        phase_clean=phase_clean,
        cycle=cycle,
        cycles_info=infos,
        state=state,
        driver=driver_index,
        seed=int(seed),
        label_noise=label_noise,
        params=machine,
        domain=domain,
        sensors=sensors,
        missing_frames=missing,
    )
