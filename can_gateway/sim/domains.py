"""Domains of the simulator as data: what varies between machines, sensors, sites, drivers, cycles.

Issue 14: a model trained on one simulated 10 t machine learns that machine, not
wheel loaders. This module names every axis along which recordings differ and
the documented range behind each named value; it draws the concrete parameters
of one recording from a seed. What belongs here: the tables (MACHINE_CLASSES,
SENSOR_SETUPS, SITE_SPECS, VARIANTS, the driver styles live in driver.py), the
`Domain` that picks one value (or a set, for drivers and variants) per axis,
and the draws (`draw_machine`, `draw_sensors`, `draw_site`). The cycle planning
is driver.py's, the physics machine.py's, the loop simulate.py's
(`simulate_domain`), held-out splits splits.py's.

Axes (AXES maps each to its values):

- machine_class: compact 5-8 t, medium 9-14 t (the classic 10 t machine is
  one), large 15-25 t. A machine's payload is 36-44 % of its operating mass,
  its bucket holds that at 1.55-1.75 t/m^3; boom, bucket and wheels grow with
  the linear size (mass^(1/3)); cylinder areas, motor displacement and gear
  ratio follow from the loads and a pressure level drawn per machine and
  circuit (boom and bucket: class nominal 0.9 / 1.0 / 1.08 x 0.8-1.25; drive:
  0.95 / 1.0 / 1.05 x 0.85-1.15), so bigger machines have bigger cylinders and
  the pressures differ by up to +-25 % between machines of a class while the
  working peaks stay plausible (99th percentiles over Y cycles: boom ~145-240,
  bucket ~180-320, drive ~250-450 bar); relief pressures sit above them.
- sensors: classic (today's sensors exactly), good, typical, poor: per signal
  gain, offset, noise, resolution, lag, dead band (speed), short hold-last
  freezes and short runs of missing frames per message (SENSOR_SETUPS).
- site: paved (mu 0.01-0.02), gravel (0.03-0.07), loose (0.08-0.18), soft
  (0.2-0.3): rolling resistance, share of wet material (density from
  machine.MATERIALS), heap-truck distance and Y angle.
- drivers: driver.ALL_DRIVERS (the classic five, hesitant, smooth_fast).
- variants: y (clean Y: no re-dig, no wait), v_pattern, short_carry,
  long_carry, redig, truck_wait, levelling, idle, no_cycle (VARIANTS).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from can_gateway.core.signals import INPUT_SIGNALS
from can_gateway.sim.driver import ALL_DRIVERS, DRIVER_PROFILES
from can_gateway.sim.machine import GRAVITY, MachineParams
from can_gateway.sim.sensors import SENSORS, SensorChannel

_CLASSIC = MachineParams()
_CLASSIC_LIFTED_KG = _CLASSIC.boom_share_kg + _CLASSIC.bucket_mass_kg + _CLASSIC.nominal_payload_kg
_CLASSIC_TILTED_KG = _CLASSIC.bucket_mass_kg + _CLASSIC.nominal_payload_kg


# --- machine classes ---------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class MachineClass:
    """Ranges a machine of this class is drawn from; pressure levels relative to the classic 10 t."""

    name: str
    mass_t: tuple[float, float]  # operating mass without payload
    pressure_level: float  # boom and bucket, class nominal; each machine x PRESSURE_SPREAD
    drive_level: float  # drive circuit, class nominal; each machine x DRIVE_SPREAD
    description: str


MACHINE_CLASSES: dict[str, MachineClass] = {
    c.name: c
    for c in (
        MachineClass("compact", (5.0, 8.0), 0.9, 0.95, "compact loader, 5-8 t, ~1.2-2.1 m^3"),
        MachineClass("medium", (9.0, 14.0), 1.0, 1.0, "medium loader, 9-14 t (the classic 10 t)"),
        MachineClass("large", (15.0, 25.0), 1.08, 1.05, "large loader, 15-25 t, ~3.5-6.5 m^3"),
    )
}
PRESSURE_SPREAD = (0.8, 1.25)  # boom and bucket, per machine and circuit, times the class nominal
# The drive circuit spreads less: the classic machine's pushes already reach ~330 bar of 450.
DRIVE_SPREAD = (0.85, 1.15)
PAYLOAD_SHARE = (0.36, 0.44)  # payload / operating mass (the classic: 0.4)
RATED_DENSITY = (1550.0, 1750.0)  # kg/m^3 the bucket is sized for


def draw_machine(machine_class: str, rng: np.random.Generator) -> MachineParams:
    """A physically consistent machine of `machine_class` (see the module docstring)."""
    if machine_class not in MACHINE_CLASSES:
        raise ValueError(
            f"unknown machine class {machine_class!r}; known: {', '.join(MACHINE_CLASSES)}"
        )
    c = MACHINE_CLASSES[machine_class]
    mass = float(rng.uniform(*c.mass_t)) * 1000.0
    size = (mass / _CLASSIC.vehicle_mass_kg) ** (1.0 / 3.0)  # linear scale
    payload = mass * float(rng.uniform(*PAYLOAD_SHARE))
    bucket_mass = mass * 0.08 * float(rng.uniform(0.9, 1.1))
    boom_share = mass * 0.05 * float(rng.uniform(0.9, 1.1))
    boom_level, bucket_level = (
        c.pressure_level * float(np.exp(rng.uniform(*np.log(PRESSURE_SPREAD)))) for _ in range(2)
    )
    drive_level = c.drive_level * float(np.exp(rng.uniform(*np.log(DRIVE_SPREAD))))
    # Boom: area for this machine's lifted load at `boom_level` x the classic pressures.
    lifted = boom_share + bucket_mass + payload
    boom_area = _CLASSIC.boom_area_m2 * (lifted / _CLASSIC_LIFTED_KG) / boom_level
    # Bucket: bar per kg of bucket + payload falls as its cylinder grows with the load.
    tilted = bucket_mass + payload
    bucket_bar_per_kg = _CLASSIC.bucket_bar_per_kg * (_CLASSIC_TILTED_KG / tilted) * bucket_level
    # Drive: wheel radius with size; gear ratio and motor displacement so that the same share
    # of adhesion gives `drive_level` x the classic pressure.
    wheel_radius = _CLASSIC.wheel_radius_m * size * float(rng.uniform(0.95, 1.05))
    adhesion = float(rng.uniform(0.6, 0.7))
    drive_ratio = _CLASSIC.drive_ratio * float(rng.uniform(0.8, 1.25))
    traction = adhesion * (mass + payload) * GRAVITY
    classic_traction = _CLASSIC.max_traction_n
    motor_displacement = (
        _CLASSIC.motor_displacement_m3
        * (traction / classic_traction)
        * (wheel_radius / _CLASSIC.wheel_radius_m)
        * (_CLASSIC.drive_ratio / drive_ratio)
        / drive_level
    )
    # The heap's push on the cutting edge: same bar for the same share of traction.
    heap_reaction = _CLASSIC.heap_reaction_bar_per_n * (classic_traction / traction) * bucket_level
    return MachineParams(
        vehicle_mass_kg=mass,
        nominal_payload_kg=payload,
        bucket_volume_m3=payload / float(rng.uniform(*RATED_DENSITY)),
        pump_efficiency=float(rng.uniform(0.76, 0.84)),
        motor_efficiency=float(rng.uniform(0.76, 0.84)),
        mechanical_efficiency=float(rng.uniform(0.97, 0.985)),
        wheel_radius_m=wheel_radius,
        drive_ratio=drive_ratio,
        motor_displacement_m3=motor_displacement,
        drive_relief_bar=float(np.clip(450.0 * max(drive_level, 0.95), 430.0, 480.0)),
        adhesion=adhesion,
        boom_area_m2=boom_area,
        boom_share_kg=boom_share,
        bucket_mass_kg=bucket_mass,
        boom_max_height_m=_CLASSIC.boom_max_height_m * size**0.8,
        boom_flow_loss_bar=_CLASSIC.boom_flow_loss_bar * float(rng.uniform(0.7, 1.4)),
        boom_relief_bar=float(np.clip(280.0 * boom_level, 230.0, 350.0)),
        bucket_bar_per_kg=bucket_bar_per_kg,
        bucket_balance_deg=float(rng.uniform(-18.0, -12.0)),
        bucket_flow_loss_bar=_CLASSIC.bucket_flow_loss_bar * float(rng.uniform(0.7, 1.4)),
        bucket_relief_bar=float(np.clip(300.0 * bucket_level, 240.0, 360.0)),
        dig_pressure_scale=bucket_level,
        heap_reaction_bar_per_n=heap_reaction,
        name=f"{machine_class}-{mass / 1000:.1f}t",
    )


# --- sensor setups -----------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SignalRanges:
    """Ranges one signal's sensor is drawn from (uniform; noise and lag relative to classic)."""

    gain: tuple[float, float] = (1.0, 1.0)
    offset: tuple[float, float] = (0.0, 0.0)  # +- in signal units
    noise: tuple[float, float] = (1.0, 1.0)  # times the classic noise
    step: tuple[float, ...] = (0.0,)  # resolutions to choose from; 0: the DBC's
    tau: tuple[float, float] = (1.0, 1.0)  # times the classic lag
    dead_band: tuple[float, float] | None = None  # None: the classic's
    hold_per_min: float = 0.0


@dataclass(frozen=True, slots=True)
class SensorSetup:
    """A class of sensor installations; `missing_per_min` runs of frames a message never sends."""

    name: str
    pressure: SignalRanges
    speed: SignalRanges
    missing_per_min: float
    missing_s: tuple[float, float]
    description: str


SENSOR_SETUPS: dict[str, SensorSetup] = {
    s.name: s
    for s in (
        SensorSetup(
            "classic", SignalRanges(), SignalRanges(), 0.0, (0.04, 0.2), "today's sensors exactly"
        ),
        SensorSetup(
            "good",
            SignalRanges((0.97, 1.03), (-1.0, 1.0), (0.5, 1.0), (0.0,), (0.7, 1.2)),
            SignalRanges((0.98, 1.02), (0.0, 0.0), (0.5, 1.0), (0.0,), (0.8, 1.2), (0.05, 0.15)),
            0.0,
            (0.04, 0.2),
            "calibrated transducers, no dropouts",
        ),
        SensorSetup(
            "typical",
            SignalRanges(
                (0.92, 1.08), (-3.0, 3.0), (0.8, 1.6), (0.0, 0.5, 1.0), (0.7, 2.0), None, 0.2
            ),
            SignalRanges(
                (0.95, 1.05), (-0.03, 0.03), (0.8, 1.5), (0.0, 0.05), (0.7, 1.5), (0.1, 0.3), 0.1
            ),
            0.2,
            (0.04, 0.2),
            "series sensors: small gain and offset errors, rare short dropouts",
        ),
        SensorSetup(
            "poor",
            SignalRanges(
                (0.85, 1.15), (-6.0, 6.0), (1.5, 3.0), (0.5, 1.0, 2.0), (1.5, 4.0), None, 0.8
            ),
            SignalRanges(
                (0.9, 1.1), (-0.05, 0.05), (1.2, 2.5), (0.05, 0.1), (1.2, 2.5), (0.2, 0.5), 0.4
            ),
            0.6,
            (0.04, 0.2),
            "worn or uncalibrated sensors behind long hoses, more dropouts (still rare and short)",
        ),
    )
}
_PRESSURES = ("BucketCylPressureDiff", "DriveCircuitPressureDiff", "BoomCylPressureDiff")


@dataclass(frozen=True, slots=True)
class SensorDraw:
    """The sensors of one recording: a channel per signal, missing-frame rate per message."""

    setup: str
    channels: dict[str, SensorChannel]
    missing_per_min: float
    missing_s: tuple[float, float]

    def to_json(self) -> dict[str, Any]:
        return {
            "setup": self.setup,
            "channels": {k: asdict(v) for k, v in self.channels.items()},
            "missing_per_min": self.missing_per_min,
            "missing_s": list(self.missing_s),
        }


def draw_sensors(setup: str, rng: np.random.Generator) -> SensorDraw:
    """Per-signal sensors drawn from `setup`; 'classic' gives today's sensor model exactly."""
    if setup not in SENSOR_SETUPS:
        raise ValueError(f"unknown sensor setup {setup!r}; known: {', '.join(SENSOR_SETUPS)}")
    s = SENSOR_SETUPS[setup]
    channels: dict[str, SensorChannel] = {}
    for name in INPUT_SIGNALS:
        base = SENSORS[name]
        if name == "DirectionSelector":  # a switch: exact, never frozen
            channels[name] = SensorChannel()
            continue
        r = s.pressure if name in _PRESSURES else s.speed
        dead = base.dead_band if r.dead_band is None else float(rng.uniform(*r.dead_band))
        channels[name] = SensorChannel(
            gain=float(rng.uniform(*r.gain)),
            offset=float(rng.uniform(*r.offset)),
            noise_sd=base.noise_sd * float(rng.uniform(*r.noise)),
            step=float(r.step[int(rng.integers(len(r.step)))]),
            tau_s=base.tau_s * float(rng.uniform(*r.tau)),
            dead_band=dead,
            hold_per_min=r.hold_per_min,
        )
    return SensorDraw(setup, channels, s.missing_per_min, s.missing_s)


# --- sites -------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SiteSpec:
    """A yard: surface (rolling resistance), how often the material is wet, heap-truck layout."""

    name: str
    rolling: tuple[float, float]
    wet_share: float
    distance_m: tuple[float, float]
    angle_deg: tuple[float, float]
    description: str


SITE_SPECS: dict[str, SiteSpec] = {
    s.name: s
    for s in (
        SiteSpec("paved", (0.01, 0.02), 0.2, (8.0, 20.0), (35.0, 75.0), "concrete or asphalt yard"),
        SiteSpec("gravel", (0.03, 0.07), 0.4, (8.0, 20.0), (35.0, 75.0), "compacted gravel"),
        SiteSpec("loose", (0.08, 0.18), 0.5, (8.0, 22.0), (35.0, 80.0), "loose gravel, ruts"),
        SiteSpec("soft", (0.2, 0.3), 0.6, (6.0, 16.0), (35.0, 75.0), "sand or mud"),
    )
}


@dataclass(frozen=True, slots=True)
class SiteDraw:
    """One session's surface and layout on a site."""

    site: str
    rolling_resistance: float
    material: str  # machine.MATERIALS key
    distance_m: float
    angle_deg: float


def draw_site(site: str, rng: np.random.Generator) -> SiteDraw:
    if site not in SITE_SPECS:
        raise ValueError(f"unknown site {site!r}; known: {', '.join(SITE_SPECS)}")
    s = SITE_SPECS[site]
    return SiteDraw(
        site=site,
        rolling_resistance=float(rng.uniform(*s.rolling)),
        material="wet" if rng.random() < s.wet_share else "dry",
        distance_m=float(rng.uniform(*s.distance_m)),
        angle_deg=float(rng.uniform(*s.angle_deg)),
    )


# --- cycle variants ----------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Variant:
    """A kind of work unit; `weight` its share in a mix (relative), `loads` whether it digs."""

    name: str
    weight: float
    loads: bool
    description: str


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("y", 4.0, True, "clean Y cycle: no re-dig, no wait"),
        Variant("v_pattern", 1.0, True, "V: short direct run, lift while backing out, 5-9 m"),
        Variant("short_carry", 1.0, True, "truck 4-8 m from the heap"),
        Variant("long_carry", 1.0, True, "load and carry 30-60 m, faster, boom low until late"),
        Variant("redig", 1.0, True, "dig, short reverse, dig again"),
        Variant("truck_wait", 1.0, True, "wait for the truck (at the turning point or truck)"),
        Variant("levelling", 0.6, False, "bucket on the ground, forward and back: travel"),
        Variant("idle", 0.5, False, "standstill 10-60 s, neutral or in gear"),
        Variant("no_cycle", 0.5, False, "repositioning or road travel with the bucket carried"),
    )
}
AXES: dict[str, tuple[str, ...]] = {
    "machine_class": tuple(MACHINE_CLASSES),
    "sensors": tuple(SENSOR_SETUPS),
    "site": tuple(SITE_SPECS),
    "drivers": ALL_DRIVERS,
    "variants": tuple(VARIANTS),
}
SET_AXES = ("drivers", "variants")  # a domain holds a set of these; one value of the others


# --- the domain --------------------------------------------------------------------------
@dataclass(frozen=True)
class Domain:
    """One choice per axis: what `simulate_domain` simulates (drivers rotated per session,
    variants drawn per work unit with their weights)."""

    machine_class: str = "medium"
    sensors: str = "typical"
    site: str = "gravel"
    drivers: tuple[str, ...] = DRIVER_PROFILES  # default: the classic five, rotated
    variants: tuple[str, ...] = ("y", "redig", "truck_wait")  # default: the classic cycle kinds
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        for axis in SET_AXES:  # sets, in the table's order, no duplicates
            raw = getattr(self, axis)
            values = (raw,) if isinstance(raw, str) else tuple(raw)
            if not values:
                raise ValueError(f"domain {axis} must name at least one value")
            object.__setattr__(self, axis, tuple(v for v in AXES[axis] if v in values))
            unknown = sorted(set(values) - set(AXES[axis]))
            if unknown:
                raise ValueError(f"unknown {axis} {unknown}; known: {', '.join(AXES[axis])}")
        for axis in AXES:
            if axis not in SET_AXES and getattr(self, axis) not in AXES[axis]:
                raise ValueError(
                    f"unknown {axis} {getattr(self, axis)!r}; known: {', '.join(AXES[axis])}"
                )
        if not self.name:
            object.__setattr__(self, "name", self.label())

    def values(self, axis: str) -> frozenset[str]:
        """The values this domain has on `axis` (one, or a set for drivers and variants)."""
        if axis not in AXES:
            raise ValueError(f"unknown axis {axis!r}; known: {', '.join(AXES)}")
        value = getattr(self, axis)
        return frozenset(value) if axis in SET_AXES else frozenset((value,))

    def label(self) -> str:
        return "/".join(
            "+".join(getattr(self, a)) if a in SET_AXES else getattr(self, a) for a in AXES
        )

    def variant_weights(self) -> dict[str, float]:
        total = sum(VARIANTS[v].weight for v in self.variants)
        return {v: VARIANTS[v].weight / total for v in self.variants}

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Domain:
        known = {f.name for f in fields(cls)}
        extra = sorted(set(data) - known)
        if extra:
            raise ValueError(f"unknown domain keys {extra}")
        kwargs: dict[str, Any] = {k: tuple(v) if k in SET_AXES else v for k, v in data.items()}
        return cls(**kwargs)


def random_domain(
    rng: np.random.Generator,
    allowed: Mapping[str, Iterable[str]] | None = None,
    *,
    max_drivers: int = 3,
) -> Domain:
    """A domain with every axis drawn from `allowed` values (default: all of AXES).

    Drivers: 1..max_drivers of them; variants: 'y' when allowed, plus a random subset
    of the other allowed variants (at least one variant that loads).
    """
    pools = {
        a: tuple(v for v in AXES[a] if allowed is None or v in set(allowed.get(a, AXES[a])))
        for a in AXES
    }
    for axis, pool in pools.items():
        if not pool:
            raise ValueError(f"no {axis} value left to draw from")
    loading = [v for v in pools["variants"] if VARIANTS[v].loads]
    if not loading:
        raise ValueError("no variant that loads is left to draw from")
    drivers = rng.choice(
        pools["drivers"],
        size=int(rng.integers(1, min(max_drivers, len(pools["drivers"])) + 1)),
        replace=False,
    )
    others = [v for v in pools["variants"] if rng.random() < 0.5]
    if "y" in pools["variants"]:
        others.append("y")
    if not any(VARIANTS[v].loads for v in others):
        others.append(str(rng.choice(loading)))
    return Domain(
        machine_class=str(rng.choice(pools["machine_class"])),
        sensors=str(rng.choice(pools["sensors"])),
        site=str(rng.choice(pools["site"])),
        drivers=tuple(str(d) for d in drivers),
        variants=tuple(others),
    )
