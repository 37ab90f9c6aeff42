"""Energy model of regeneration in the Y cycle (the paper's potential analysis).

What belongs here: the physics of one wheel loader's energy flows, pure
functions of arrays and numbers, SI units throughout (J, W, N, kg, m, s). No
I/O, no clock: live accounting takes time as an argument.

The model (Xiang & Geimer's potential analysis, parameters of the paper):

- kinetic energy of machine + material, E = m v^2 / 2 (10 t + 4 t);
- rolling resistance F = f m g for f = 0.01 (hard road), 0.05 (gravel, the
  typical site) and 0.3 (soft ground);
- wheel power the driver's speed profile asks for,
  P_wheel = m v dv/dt + f m g |v| + P_external (digging, breakout);
  P_wheel > 0 is traction, P_wheel < 0 is braking power that would otherwise be
  burnt (hydrostatic braking over relief valves or in the service brakes);
- forward drive: engine shaft -> pump 0.8 -> motor 0.8 -> mechanical 0.98;
- regeneration: wheel -> mechanical 0.98 -> motor working as a pump 0.8 ->
  pump working as a motor 0.8 -> engine shaft, where it replaces fuel energy
  the working pump would otherwise draw for the lift;
- no accumulator: recovered power is usable only while the lift draws power at
  that very moment, so recovered power = min(braking power x chain, lift shaft
  power). The lift shaft power is the boom's hydraulic power / working pump 0.8.

The engine shaft energy is the input; the useful output is the lift work plus
the work done on the material while digging. System efficiency is output /
input; regeneration lowers the input and leaves the output as it is.

That bound ("lift at that moment") and the ideal accumulator are kept as named
variants. The paper's own mechanism is the shaft model (`ShaftParams`,
`shaft_response`): the engine, its flywheel and the pumps on it are the store.

- the shaft's demand at every moment: drive and lift shaft power, plus the
  auxiliary loads (fan, boost, steering and pilot pumps, alternator) and the
  engine's own drag (motoring friction, FMEP x displacement / 4 pi, rising
  with speed); the engine's fuel supplies what regeneration does not;
- regeneration puts braking power x chain into the shaft; fuel is cut while it
  covers the demand (fuel power >= 0, never negative);
- the engine follows its speed reference first order (time constant tau): the
  working speed, or while the gateway's TSC1 override is on the requested
  speed, within [working, maximum]; the shaft absorbs regeneration only as far
  as the reference lets it speed up: J w dw/dt = fuel + regen - demand(w);
- above the reference the governor injects nothing and the speed falls as the
  loads (lift, auxiliaries, drag) draw the stored J (w^2 - w0^2) / 2.

The input is then the fuel's work at the shaft (brake work + engine drag: what
fuel must supply), and the gain the same output from less of it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

GRAVITY_MPS2 = 9.81
# The paper's three rolling-friction coefficients; 0.05 is the typical site.
FRICTION_CASES = (0.01, 0.05, 0.3)
TYPICAL_FRICTION = 0.05


@dataclass(frozen=True)
class MachineParams:
    """The paper's machine: masses and component efficiencies."""

    vehicle_mass_kg: float = 10_000.0
    material_mass_kg: float = 4_000.0
    motor_efficiency: float = 0.8  # hydraulic drive motor (works as a pump when regenerating)
    pump_efficiency: float = 0.8  # drive pump (works as a motor when regenerating)
    mechanical_efficiency: float = 0.98  # axles, gearbox
    work_pump_efficiency: float = 0.8  # engine shaft -> boom cylinder hydraulic power
    # The boom pump's rating: the lift can never absorb more shaft power than this.
    lift_shaft_power_max_w: float = 80_000.0

    def __post_init__(self) -> None:
        for name in (
            "motor_efficiency",
            "pump_efficiency",
            "mechanical_efficiency",
            "work_pump_efficiency",
        ):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {value}")
        if self.vehicle_mass_kg <= 0 or self.material_mass_kg < 0:
            raise ValueError("masses must be positive")
        if self.lift_shaft_power_max_w <= 0:
            raise ValueError("lift_shaft_power_max_w must be positive")

    @property
    def loaded_mass_kg(self) -> float:
        return self.vehicle_mass_kg + self.material_mass_kg

    @property
    def regen_chain_efficiency(self) -> float:
        """Wheel -> engine shaft when braking: mechanical x motor-as-pump x pump-as-motor."""
        return self.mechanical_efficiency * self.motor_efficiency * self.pump_efficiency

    @property
    def drive_efficiency(self) -> float:
        """Engine shaft -> wheel when driving: pump x motor x mechanical."""
        return self.pump_efficiency * self.motor_efficiency * self.mechanical_efficiency


PAPER_MACHINE = MachineParams()


def _check_friction(friction: float) -> None:
    if not (friction >= 0.0 and math.isfinite(friction)):
        raise ValueError(f"rolling friction must be a finite number >= 0, got {friction}")


# ---------------------------------------------------------------- point physics


def kinetic_energy_j(mass_kg: float, speed_mps: float) -> float:
    """Translational kinetic energy of machine + material."""
    if mass_kg < 0:
        raise ValueError("mass must be >= 0")
    return 0.5 * mass_kg * speed_mps * speed_mps


def rolling_resistance_n(mass_kg: float, friction: float) -> float:
    """Rolling resistance force on level ground, F = f m g."""
    _check_friction(friction)
    return friction * mass_kg * GRAVITY_MPS2


def braking_wheel_power_w(
    mass_kg: float, speed_mps: float, deceleration_mps2: float, friction: float
) -> float:
    """Power the wheels must absorb to decelerate at `deceleration_mps2` (>= 0).

    Rolling resistance already decelerates the machine by f g; only the rest
    has to be braked, and only that part can be recovered.
    """
    _check_friction(friction)
    excess = deceleration_mps2 - friction * GRAVITY_MPS2
    if excess <= 0.0 or mass_kg <= 0.0:
        return 0.0
    return mass_kg * excess * abs(speed_mps)


def lift_energy_j(lifted_mass_kg: float, height_m: float) -> float:
    """Potential energy the boom gives the load (bucket + material) when raising it by `height_m`."""
    if lifted_mass_kg < 0:
        raise ValueError("lifted mass must be >= 0")
    return lifted_mass_kg * GRAVITY_MPS2 * max(0.0, height_m)


def lift_shaft_energy_j(
    lift_energy_at_cylinder_j: float, params: MachineParams = PAPER_MACHINE
) -> float:
    """Engine shaft energy the working pump needs to deliver a lift energy at the cylinder."""
    return max(0.0, lift_energy_at_cylinder_j) / params.work_pump_efficiency


def nominal_lift_energy_j(
    payload_kg: float = PAPER_MACHINE.material_mass_kg,
    lift_height_m: float = 2.6,
    boom_and_bucket_kg: float = 1_300.0,
) -> float:
    """Lift energy at the boom cylinder of a truck-loading lift: load from carry to dump height.

    A prior for the strategy's remaining lift energy when nothing better is
    known (the boom height is not on the bus): 4 t of material plus the
    boom's and bucket's share raised 2.6 m (carry ~0.8 m to dump ~3.4 m).
    """
    return lift_energy_j(max(0.0, payload_kg) + boom_and_bucket_kg, lift_height_m)


@dataclass(frozen=True)
class StopRecovery:
    """What one constant-deceleration stop from `speed_mps` can recover."""

    kinetic_j: float  # kinetic energy at the start
    rolling_loss_j: float  # eaten by rolling resistance during the stop
    braking_wheel_j: float  # left for the brakes (or the motor working as a pump)
    recoverable_shaft_j: float  # braking energy x regeneration chain
    recovered_shaft_j: float  # what the lift can take of it
    duration_s: float


def recoverable_energy_of_stop(
    mass_kg: float,
    speed_mps: float,
    deceleration_mps2: float,
    friction: float,
    lift_shaft_energy_needed_j: float = math.inf,
    params: MachineParams = PAPER_MACHINE,
) -> StopRecovery:
    """Closed form for a stop at constant deceleration a from speed v.

    Distance s = v^2 / (2a); braking energy = (m a - f m g) s = E_k (1 - f g / a),
    zero when rolling resistance alone stops the machine at least as fast. The
    lift can take at most `lift_shaft_energy_needed_j` of it (and at most its
    rated power over the stop).
    """
    _check_friction(friction)
    if deceleration_mps2 <= 0 or not math.isfinite(deceleration_mps2):
        raise ValueError("deceleration must be a positive finite number (m/s^2)")
    speed = abs(speed_mps)
    kinetic = kinetic_energy_j(mass_kg, speed)
    braked_share = max(0.0, 1.0 - friction * GRAVITY_MPS2 / deceleration_mps2)
    braking = kinetic * braked_share
    duration = speed / deceleration_mps2
    recoverable = braking * params.regen_chain_efficiency
    # The lift takes energy only as fast as its pump allows.
    recovered = min(
        recoverable, max(0.0, lift_shaft_energy_needed_j), params.lift_shaft_power_max_w * duration
    )
    return StopRecovery(
        kinetic_j=kinetic,
        rolling_loss_j=kinetic - braking,
        braking_wheel_j=braking,
        recoverable_shaft_j=recoverable,
        recovered_shaft_j=recovered,
        duration_s=duration,
    )


def regen_power_limit_w(
    speed_mps: float,
    deceleration_mps2: float,
    mass_kg: float,
    remaining_lift_energy_j: float,
    friction: float = TYPICAL_FRICTION,
    params: MachineParams = PAPER_MACHINE,
) -> float:
    """Regeneration power the strategy should request, in W at the engine shaft.

    The smallest of: what the deceleration delivers now (braking power x chain),
    what the boom pump can absorb, and the remaining lift energy spread over the
    rest of the stop (so the deceleration does not recover more than the lift
    still needs). `remaining_lift_energy_j` is energy at the boom cylinder
    (e.g. load weight x height still to go). Bad or absent input gives 0 (safe).
    """
    values = (speed_mps, deceleration_mps2, mass_kg, remaining_lift_energy_j, friction)
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
        return 0.0
    if friction < 0 or mass_kg <= 0 or remaining_lift_energy_j <= 0 or deceleration_mps2 <= 0:
        return 0.0
    speed = abs(speed_mps)
    available = (
        braking_wheel_power_w(mass_kg, speed, deceleration_mps2, friction)
        * params.regen_chain_efficiency
    )
    if available <= 0.0:
        return 0.0
    remaining_shaft = lift_shaft_energy_j(remaining_lift_energy_j, params)
    time_to_stop = speed / deceleration_mps2
    # Braking power falls linearly to zero over the stop, so the stop delivers
    # available * t / 2; scale down when the lift needs less than that.
    deliverable = 0.5 * available * time_to_stop
    spread = available * min(1.0, remaining_shaft / deliverable) if deliverable > 0 else 0.0
    return float(min(available, spread, params.lift_shaft_power_max_w))


# ---------------------------------------------------------------- time series


def _as_array(name: str, x: npt.ArrayLike, n: int | None = None) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional")
    if n is not None and len(arr) != n:
        raise ValueError(f"{name} has {len(arr)} samples, expected {n}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _integrate(power_w: FloatArray, dt_s: FloatArray) -> float:
    return float(np.sum(power_w * dt_s))


@dataclass(frozen=True)
class EnergyFlows:
    """Per-sample power flows of a stretch of operation at one rolling friction, and their integrals."""

    friction: float
    wheel_power_w: FloatArray  # + traction, - braking
    traction_shaft_power_w: FloatArray  # engine shaft power the drive takes
    braking_wheel_power_w: FloatArray  # power to be braked (>= 0)
    lift_shaft_power_w: FloatArray  # engine shaft power the lift needs (>= 0)
    recovered_shaft_power_w: FloatArray  # regeneration the lift can use at that moment
    dt_s: FloatArray
    external_work_j: float  # work on the material (digging), part of the useful output
    lift_work_j: float  # hydraulic lift work at the boom cylinder, useful output
    rolling_loss_j: float
    regen_chain_efficiency: float = PAPER_MACHINE.regen_chain_efficiency

    def total(self, name: str) -> float:
        return _integrate(getattr(self, name), self.dt_s)

    @property
    def traction_shaft_j(self) -> float:
        return self.total("traction_shaft_power_w")

    @property
    def braking_wheel_j(self) -> float:
        return self.total("braking_wheel_power_w")

    @property
    def lift_shaft_j(self) -> float:
        return self.total("lift_shaft_power_w")

    @property
    def recovered_shaft_j(self) -> float:
        return self.total("recovered_shaft_power_w")

    @property
    def recoverable_shaft_j(self) -> float:
        """All braking energy through the chain, as if an accumulator could store it."""
        return self.braking_wheel_j * self.regen_chain_efficiency

    @property
    def input_without_regen_j(self) -> float:
        return self.traction_shaft_j + self.lift_shaft_j

    @property
    def input_with_regen_j(self) -> float:
        return self.input_without_regen_j - self.recovered_shaft_j

    @property
    def useful_output_j(self) -> float:
        return self.lift_work_j + self.external_work_j

    @property
    def efficiency_without_regen(self) -> float:
        return _ratio(self.useful_output_j, self.input_without_regen_j)

    @property
    def efficiency_with_regen(self) -> float:
        return _ratio(self.useful_output_j, self.input_with_regen_j)

    @property
    def gain_pct(self) -> float:
        """Relative rise of system efficiency: eta_with / eta_without - 1, in %."""
        return efficiency_gain_pct(self.input_without_regen_j, self.recovered_shaft_j)


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else 0.0


def efficiency_gain_pct(input_without_regen_j: float, recovered_j: float) -> float:
    """Same useful output from less input: eta_with / eta_without - 1 = E_in / (E_in - E_rec) - 1."""
    remaining = input_without_regen_j - recovered_j
    if input_without_regen_j <= 0 or remaining <= 0:
        return 0.0
    return 100.0 * (input_without_regen_j / remaining - 1.0)


def recovered_power_w(
    braking_wheel_power_w: npt.ArrayLike,
    lift_hydraulic_power_w: npt.ArrayLike,
    regen_allowed: npt.ArrayLike | None = None,
    params: MachineParams = PAPER_MACHINE,
) -> FloatArray:
    """Per sample: min(braking power x chain, lift shaft power) where regeneration is enabled."""
    braking = np.maximum(np.asarray(braking_wheel_power_w, dtype=np.float64), 0.0)
    lift_shaft = np.maximum(np.asarray(lift_hydraulic_power_w, dtype=np.float64), 0.0)
    lift_shaft = lift_shaft / params.work_pump_efficiency
    power = np.minimum(braking * params.regen_chain_efficiency, lift_shaft)
    if regen_allowed is not None:
        power = np.where(np.asarray(regen_allowed, dtype=bool), power, 0.0)
    return power


def energy_flows(
    t_s: npt.ArrayLike,
    velocity_mps: npt.ArrayLike,
    mass_kg: npt.ArrayLike,
    lift_hydraulic_power_w: npt.ArrayLike,
    friction: float,
    external_power_w: npt.ArrayLike | None = None,
    regen_allowed: npt.ArrayLike | None = None,
    params: MachineParams = PAPER_MACHINE,
) -> EnergyFlows:
    """Energy flows of a recorded (or simulated) speed profile at rolling friction `friction`.

    The driver's speed profile is kept as it is; the friction decides how much
    of each deceleration needs braking (and how much traction the rest costs).
    `external_power_w` is power the wheels put into the material (digging);
    `lift_hydraulic_power_w` is the boom cylinder's hydraulic power (negative
    when lowering, which needs no shaft power). `regen_allowed` (bool per
    sample, default all) is the strategy's RegenEnable: recovery only counts
    where it is true.
    """
    _check_friction(friction)
    t = _as_array("t_s", t_s)
    n = len(t)
    v = _as_array("velocity_mps", velocity_mps, n)
    m = _as_array("mass_kg", np.broadcast_to(np.asarray(mass_kg, dtype=np.float64), (n,)), n)
    lift = _as_array("lift_hydraulic_power_w", lift_hydraulic_power_w, n)
    ext = (
        np.zeros(n)
        if external_power_w is None
        else _as_array("external_power_w", external_power_w, n)
    )
    allowed = (
        np.ones(n, dtype=bool) if regen_allowed is None else np.asarray(regen_allowed, dtype=bool)
    )
    if allowed.shape != (n,):
        raise ValueError(f"regen_allowed has shape {allowed.shape}, expected ({n},)")
    if n < 2:
        zeros = np.zeros(n)
        return EnergyFlows(friction, zeros, zeros, zeros, zeros, zeros, zeros, 0.0, 0.0, 0.0)
    dt_edges = np.diff(t)
    if np.any(dt_edges <= 0):
        raise ValueError("t_s must increase strictly")
    # Each sample stands for half the interval on either side (trapezoid weights).
    dt = np.empty(n)
    dt[0] = dt_edges[0] / 2
    dt[-1] = dt_edges[-1] / 2
    dt[1:-1] = (dt_edges[:-1] + dt_edges[1:]) / 2
    accel = np.gradient(v, t)
    speed = np.abs(v)
    inertial = m * v * accel  # d/dt (m v^2 / 2) at constant mass, sign-correct in reverse
    rolling = friction * m * GRAVITY_MPS2 * speed
    wheel = inertial + rolling + np.maximum(ext, 0.0)
    traction_shaft = np.maximum(wheel, 0.0) / params.drive_efficiency
    braking = np.maximum(-wheel, 0.0)
    lift_shaft = np.maximum(lift, 0.0) / params.work_pump_efficiency
    recovered = recovered_power_w(braking, lift, allowed, params)
    return EnergyFlows(
        friction=friction,
        wheel_power_w=wheel,
        traction_shaft_power_w=traction_shaft,
        braking_wheel_power_w=braking,
        lift_shaft_power_w=lift_shaft,
        recovered_shaft_power_w=recovered,
        dt_s=dt,
        external_work_j=_integrate(np.maximum(ext, 0.0), dt),
        lift_work_j=_integrate(np.maximum(lift, 0.0), dt),
        rolling_loss_j=_integrate(rolling, dt),
        regen_chain_efficiency=params.regen_chain_efficiency,
    )


# ---------------------------------------------------------------- shaft store (the paper's way)

RAD_PER_RPM: Final = math.pi / 30.0


@dataclass(frozen=True)
class ShaftParams:
    """Engine-pump shaft of a ~10 t wheel loader: datasheet-class values (sources in the docs).

    A 4-cylinder 4.5 l industrial diesel of about 100 kW (the class of engine a
    10 t loader carries) with an SAE J620 flywheel, the closed-circuit drive
    pump (A4VG 71 class) and the working pump (A10VO 74 class) on its shaft.
    """

    # engine rotating parts 0.25 + flywheel 1.2 + pumps and pump drive 0.05
    inertia_kgm2: float = 1.5
    working_speed_rpm: float = 1800.0  # the governor's set point in the Y cycle
    max_speed_rpm: float = 2300.0  # high idle: the top of the allowed range
    # fan 3 kW (mild ambient), drive boost pump 1.8, steering/brake/pilot standby 0.7, alternator 0.5
    aux_power_w: float = 6_000.0
    displacement_m3: float = 4.5e-3
    # motoring friction mean effective pressure: 1.5 bar at 1800 rpm, +0.6 bar per 1000 rpm
    fmep_pa_at_working: float = 1.5e5
    fmep_pa_per_krpm: float = 0.6e5
    time_constant_s: float = 0.2  # speed response of the governed engine (first order)

    def __post_init__(self) -> None:
        values = {
            "inertia_kgm2": self.inertia_kgm2 > 0,
            "working_speed_rpm": self.working_speed_rpm > 0,
            "max_speed_rpm": self.max_speed_rpm >= self.working_speed_rpm,
            "aux_power_w": self.aux_power_w >= 0,
            "displacement_m3": self.displacement_m3 >= 0,
            "fmep_pa_at_working": self.fmep_pa_at_working >= 0,
            "fmep_pa_per_krpm": self.fmep_pa_per_krpm >= 0,
            "time_constant_s": self.time_constant_s > 0,
        }
        for name, ok in values.items():
            if not (ok and math.isfinite(getattr(self, name))):
                raise ValueError(f"ShaftParams: {name}={getattr(self, name)!r} is out of range")

    @property
    def working_omega(self) -> float:
        return self.working_speed_rpm * RAD_PER_RPM

    @property
    def max_omega(self) -> float:
        return self.max_speed_rpm * RAD_PER_RPM

    def drag_power_w(self, omega: float) -> float:
        """Engine drag at shaft speed `omega` (rad/s): FMEP(n) x displacement / (4 pi) x omega."""
        rpm = omega / RAD_PER_RPM
        fmep = (
            self.fmep_pa_at_working + self.fmep_pa_per_krpm * (rpm - self.working_speed_rpm) / 1e3
        )
        return max(0.0, fmep) * self.displacement_m3 / (4.0 * math.pi) * omega

    def sink_power_w(self, omega: float) -> float:
        """What the shaft draws at every moment, whatever the machine does: auxiliaries + drag."""
        return self.aux_power_w + self.drag_power_w(omega)

    def stored_energy_j(self, omega: float) -> float:
        """Kinetic energy of the shaft above the working speed."""
        return 0.5 * self.inertia_kgm2 * (omega * omega - self.working_omega**2)

    @property
    def capacity_j(self) -> float:
        """The store: J (w_max^2 - w_work^2) / 2."""
        return self.stored_energy_j(self.max_omega)


LOADER_SHAFT = ShaftParams()


def requested_omega_step(
    omega_request: float, regen_power_w: float, dt_s: float, shaft: ShaftParams = LOADER_SHAFT
) -> float:
    """Next speed request while regenerating: store what regeneration brings beyond the sinks.

    The surplus regen_power - (auxiliaries + drag at the requested speed) goes
    into J w dw/dt, so the request rises as fast as braking alone can speed the
    shaft up (no fuel burnt to get there), and falls back when braking is weaker
    than the sinks; always within [working, maximum] speed. Bad input: working speed.
    """
    if not (math.isfinite(omega_request) and math.isfinite(regen_power_w) and math.isfinite(dt_s)):
        return shaft.working_omega
    omega = min(max(omega_request, shaft.working_omega), shaft.max_omega)
    surplus = max(0.0, regen_power_w) - shaft.sink_power_w(omega)
    squared = omega * omega + 2.0 * surplus * max(0.0, dt_s) / shaft.inertia_kgm2
    return min(max(math.sqrt(max(squared, 0.0)), shaft.working_omega), shaft.max_omega)


def shaft_step(
    omega: float,
    reference: float,
    load_w: float,
    offered_w: float,
    dt_s: float,
    shaft: ShaftParams = LOADER_SHAFT,
) -> tuple[float, float, float]:
    """One step of the governed shaft: (next speed, regeneration taken, fuel power).

    `load_w` is everything the shaft drives (drive, lift, auxiliaries, drag).
    At or below the reference the governor follows it first order, asking for
    P* = J w (w_ref - w) / tau + load; regeneration covers what it can of P*,
    fuel the rest. Above the reference it injects nothing: regeneration covers at
    most the load, and the shaft slows down as the load draws the stored energy.
    The speed stays within [working, maximum].
    """
    j = shaft.inertia_kgm2
    dt = max(0.0, dt_s)
    if omega > reference:
        regen = min(max(0.0, offered_w), load_w)
        fuel = 0.0
        # Not below the reference within the step: the governor refuels from there on
        # (charged to the fuel, so the energy balance holds to the joule).
        above = 0.5 * j * (omega * omega - reference * reference)
        deficit = (load_w - regen) * dt
        if deficit > above and dt > 0:
            return reference, regen, (deficit - above) / dt
    else:
        wanted = j * omega * (reference - omega) / shaft.time_constant_s + load_w
        regen = min(max(0.0, offered_w), max(0.0, wanted))
        fuel = max(0.0, wanted - regen)
    squared = omega * omega + 2.0 * (fuel + regen - load_w) * dt / j
    next_omega = min(max(math.sqrt(max(squared, 0.0)), shaft.working_omega), shaft.max_omega)
    return next_omega, regen, fuel


@dataclass(frozen=True)
class ShaftFlows:
    """Per-sample result of `shaft_response` and its integrals (J)."""

    omega: FloatArray  # shaft speed, rad/s
    fuel_power_w: FloatArray  # what the fuel supplies at the shaft (brake work + drag)
    regen_power_w: FloatArray  # regeneration the shaft took
    drag_power_w: FloatArray
    dt_s: FloatArray
    aux_j: float
    demand_j: float  # drive + lift shaft work

    def total(self, name: str) -> float:
        return _integrate(getattr(self, name), self.dt_s)

    @property
    def fuel_j(self) -> float:
        return self.total("fuel_power_w")

    @property
    def regen_j(self) -> float:
        return self.total("regen_power_w")

    @property
    def drag_j(self) -> float:
        return self.total("drag_power_w")


def shaft_response(
    t_s: npt.ArrayLike,
    demand_power_w: npt.ArrayLike,
    regen_available_w: npt.ArrayLike,
    omega_reference: npt.ArrayLike | None = None,
    shaft: ShaftParams = LOADER_SHAFT,
) -> ShaftFlows:
    """Shaft speed, fuel and accepted regeneration over a stretch of operation.

    `demand_power_w`: drive + lift shaft power (>= 0); `regen_available_w`:
    braking power x chain where the strategy lets the drive regenerate, else 0;
    `omega_reference`: the engine's speed reference per sample (rad/s; default the
    working speed everywhere, i.e. no TSC1 override). Each sample is one
    `shaft_step` with load = demand + auxiliaries + drag(w): what regeneration
    does not cover of the governor's demand goes to the brakes. Pure, explicit
    Euler on the samples' own time steps.
    """
    t = _as_array("t_s", t_s)
    n = len(t)
    demand = np.maximum(_as_array("demand_power_w", demand_power_w, n), 0.0)
    available = np.maximum(_as_array("regen_available_w", regen_available_w, n), 0.0)
    reference = (
        np.full(n, shaft.working_omega)
        if omega_reference is None
        else np.clip(
            _as_array("omega_reference", omega_reference, n), shaft.working_omega, shaft.max_omega
        )
    )
    if n >= 2 and np.any(np.diff(t) <= 0):
        raise ValueError("t_s must increase strictly")
    step = np.diff(t, append=t[-1]) if n else np.zeros(0)
    omega = np.empty(n)
    fuel = np.zeros(n)
    regen = np.zeros(n)
    drag = np.zeros(n)
    w = shaft.working_omega
    aux = shaft.aux_power_w
    for i in range(n):
        omega[i] = w
        d = shaft.drag_power_w(w)
        drag[i] = d
        w, regen[i], fuel[i] = shaft_step(
            w, float(reference[i]), demand[i] + aux + d, available[i], step[i], shaft
        )
    # Each sample stands for its own step here (Euler): integrals use the same weights.
    dt_w = step if n else np.zeros(0)
    return ShaftFlows(
        omega=omega,
        fuel_power_w=fuel,
        regen_power_w=regen,
        drag_power_w=drag,
        dt_s=dt_w,
        aux_j=aux * float(dt_w.sum()),
        demand_j=_integrate(demand, dt_w),
    )


# ---------------------------------------------------------------- live accounting


COMPLETED_CYCLES_KEPT: Final = 1000


@dataclass
class RegenAccount:
    """Estimate of recovered energy per Y cycle from the gateway's decisions stream.

    Feed it one decision per sample: time, decided phase, RegenEnable, and
    what else is known of that sample, the vehicle speed, the power limit
    that was sent and the engine speed requested by TSC1 (None: override off).
    While regeneration is enabled and the machine decelerates faster than
    rolling resistance alone would, braking power x chain (within the limit;
    without a speed, the limit) is offered to the shaft, and the estimate adds
    what the shaft model takes of it (`shaft_response`'s rule, on the account's
    own first-order estimate of the engine speed): the auxiliaries and the
    engine drag at that speed plus the speed-up towards the requested speed.
    The lift's power is not on the bus, so what the lift takes at that moment
    beyond that is not counted (the estimate errs low). A cycle ends when the
    phase enters loading again (the start of the next Y cycle); `update`
    returns that cycle's energy then. Pure: time is an argument, no clock.
    """

    mass_kg: float = PAPER_MACHINE.loaded_mass_kg
    friction: float = TYPICAL_FRICTION
    params: MachineParams = PAPER_MACHINE
    max_gap_s: float = 0.5  # longer gaps between samples are not integrated over
    shaft: ShaftParams = LOADER_SHAFT
    # State, set by __post_init__ (mypyc's compiled dataclasses leave init=False defaults unset).
    cycle_energy_j: float = field(init=False)
    total_energy_j: float = field(init=False)
    # The latest cycles only: the service runs for months (about 2,300 cycles a day).
    completed_cycles_j: deque[float] = field(init=False)
    completed_cycles: int = field(init=False)  # all of them, kept or not
    # (start, end) of each kept cycle, beside completed_cycles_j: the times phase entered
    # loading; start None for the stretch before the first loading (no cycle start seen).
    completed_cycles_t: deque[tuple[float | None, float]] = field(init=False)
    cycle_start_t: float | None = field(init=False)
    _last_t: float | None = field(init=False, repr=False)
    _last_speed: float | None = field(init=False, repr=False)
    _last_phase: str | None = field(init=False, repr=False)
    _omega: float | None = field(init=False, repr=False)  # engine speed estimate

    def __post_init__(self) -> None:
        self.cycle_energy_j = 0.0
        self.total_energy_j = 0.0
        self.completed_cycles_j = deque(maxlen=COMPLETED_CYCLES_KEPT)
        self.completed_cycles = 0
        self.completed_cycles_t = deque(maxlen=COMPLETED_CYCLES_KEPT)
        self.cycle_start_t = None
        self._last_t = None
        self._last_speed = None
        self._last_phase = None
        self._omega = None

    @property
    def engine_speed_rpm(self) -> float:
        """The account's estimate of the engine speed (working speed before the first sample)."""
        omega = self._omega if self._omega is not None else self.shaft.working_omega
        return omega / RAD_PER_RPM

    def _shaft_takes(self, offered_w: float, omega_reference: float | None, dt: float) -> float:
        """One step of the shaft model without the (unknown) lift: regeneration it accepts."""
        shaft = self.shaft
        omega = self._omega if self._omega is not None else shaft.working_omega
        reference = shaft.working_omega if omega_reference is None else omega_reference
        reference = min(max(reference, shaft.working_omega), shaft.max_omega)
        self._omega, accepted, _ = shaft_step(
            omega, reference, shaft.sink_power_w(omega), offered_w, dt, shaft
        )
        return accepted

    def update(
        self,
        t_s: float,
        phase: str,
        regen: bool,
        speed_mps: float | None = None,
        power_limit_w: float | None = None,
        requested_speed_rpm: float | None = None,
    ) -> float | None:
        """Account one decision; returns the finished cycle's energy (J) when a cycle closes."""
        finished: float | None = None
        if phase == "loading" and self._last_phase not in (None, "loading"):
            finished = self.cycle_energy_j
            self.completed_cycles_j.append(finished)
            self.completed_cycles_t.append((self.cycle_start_t, t_s))
            self.completed_cycles += 1
            self.cycle_energy_j = 0.0
            self.cycle_start_t = t_s
        self._last_phase = phase
        if not math.isfinite(t_s):
            return finished
        speed = speed_mps if speed_mps is not None and math.isfinite(speed_mps) else None
        limit = (
            max(0.0, power_limit_w)
            if power_limit_w is not None and math.isfinite(power_limit_w)
            else None
        )
        dt = t_s - self._last_t if self._last_t is not None else 0.0
        if 0.0 < dt <= self.max_gap_s:
            offered = 0.0
            if not regen:
                pass
            elif speed is not None and self._last_speed is not None:
                deceleration = (abs(self._last_speed) - abs(speed)) / dt
                mid_speed = 0.5 * (abs(self._last_speed) + abs(speed))
                offered = (
                    braking_wheel_power_w(self.mass_kg, mid_speed, deceleration, self.friction)
                    * self.params.regen_chain_efficiency
                )
                if limit is not None:
                    offered = min(offered, limit)
            elif speed_mps is None and limit is not None:
                offered = limit
            reference = (
                requested_speed_rpm * RAD_PER_RPM
                if regen and requested_speed_rpm is not None and math.isfinite(requested_speed_rpm)
                else None
            )
            power = self._shaft_takes(offered, reference, dt)
            self.cycle_energy_j += power * dt
            self.total_energy_j += power * dt
        if speed_mps is None or speed is not None:
            self._last_t = t_s
            self._last_speed = speed
        return finished


# ---------------------------------------------------------------- detection errors


@dataclass(frozen=True)
class DetectionCost:
    """What a detector's regeneration decisions cost against a reference's, in joules.

    A reference event is a run of consecutive samples where the reference
    enables regeneration. Energy is the lift-bounded recoverable energy.
    """

    reference_j: float  # recovered with the reference decisions
    achieved_j: float  # recovered with the detector's decisions (anywhere)
    missed_j: float  # reference energy the detector did not recover
    missed_late_j: float  # ... before the detector's first regen sample of a detected event
    missed_undetected_j: float  # ... in events the detector never enabled
    missed_dropout_j: float  # ... after a late or timely start (detector off mid-event)
    extra_j: float  # recovered by the detector outside reference events
    events: int  # reference events with recoverable energy
    events_undetected: int
    mean_delay_s: float  # first detector regen sample - event start, over detected events
    false_events: int  # detector regen runs that overlap no reference event
    false_event_s: float
    false_braking_wheel_j: float  # braking energy at the wheels during false events


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end) of each run of True."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True))


def detection_cost(
    t_s: npt.ArrayLike,
    recoverable_power_w: npt.ArrayLike,
    braking_wheel_power_w: npt.ArrayLike,
    reference_regen: npt.ArrayLike,
    detector_regen: npt.ArrayLike,
) -> DetectionCost:
    """Compare two RegenEnable streams on the same samples (see DetectionCost)."""
    t = _as_array("t_s", t_s)
    n = len(t)
    power = np.maximum(_as_array("recoverable_power_w", recoverable_power_w, n), 0.0)
    braking = np.maximum(_as_array("braking_wheel_power_w", braking_wheel_power_w, n), 0.0)
    ref = np.asarray(reference_regen, dtype=bool)
    det = np.asarray(detector_regen, dtype=bool)
    if ref.shape != (n,) or det.shape != (n,):
        raise ValueError("regen streams must have one value per sample")
    if n >= 2 and np.any(np.diff(t) <= 0):
        raise ValueError("t_s must increase strictly")
    dt = np.gradient(t) if n >= 2 else np.zeros(n)
    energy = power * dt
    late = undetected = dropout = 0.0
    events = undetected_events = 0
    delays: list[float] = []
    for start, end in _runs(ref):
        event_energy = float(energy[start:end].sum())
        if event_energy <= 0.0:
            continue
        events += 1
        hits = np.flatnonzero(det[start:end])
        if len(hits) == 0:
            undetected_events += 1
            undetected += event_energy
            continue
        first = start + int(hits[0])
        delays.append(float(t[first] - t[start]))
        late += float(energy[start:first].sum())
        dropout += float((energy[first:end] * ~det[first:end]).sum())
    false_events = 0
    false_s = false_braking = 0.0
    for start, end in _runs(det):
        if not ref[start:end].any():
            false_events += 1
            false_s += float(dt[start:end].sum())
            false_braking += float((braking[start:end] * dt[start:end]).sum())
    return DetectionCost(
        reference_j=float((energy * ref).sum()),
        achieved_j=float((energy * det).sum()),
        missed_j=late + undetected + dropout,
        missed_late_j=late,
        missed_undetected_j=undetected,
        missed_dropout_j=dropout,
        extra_j=float((energy * (det & ~ref)).sum()),
        events=events,
        events_undetected=undetected_events,
        mean_delay_s=float(np.mean(delays)) if delays else 0.0,
        false_events=false_events,
        false_event_s=false_s,
        false_braking_wheel_j=false_braking,
    )
