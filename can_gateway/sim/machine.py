"""Physics of the wheel loader: from planned motions to forces, powers and pressures.

The driver model (driver.py) plans what the machine does, sample by sample, as
kinematics (vehicle velocity, boom height, bucket angle, payload) plus how hard
the driver pushes into the heap. This module turns that plan into the physical
states by inverse dynamics, fully vectorised over all samples:

- Longitudinal dynamics: F_drive = m a + F_roll + F_heap, with m = vehicle +
  payload, F_roll = mu m g sign(v) (smoothed near standstill) and F_heap the
  heap's reaction to the driver's push (whatever traction exceeds what motion
  and rolling need is absorbed by the heap).
- Hydrostatic drive: wheel torque F_drive r through the axle/gear ratio i and
  the mechanical efficiency to the motor; the closed-circuit pressure
  difference follows from the motor displacement D: dp = T_motor 2 pi / D. As
  the contract says, dp is positive while the motor drives the machine
  (accelerating, holding speed, pushing into the heap, in either travel
  direction) and negative while the motor works as a pump (decelerating). The
  motor efficiency and the mechanical efficiency raise the pressure needed when
  motoring and lower the pressure produced when pumping.
- Braking power is the power taken out of the vehicle's motion by the drive
  line (hydrostatic braking and service brakes): max(0, -F_drive v). This is
  the regeneration potential before the efficiencies of the recovery path.
- Boom: a load of (boom share + bucket + payload) raised at the bucket pivot;
  the cylinder force follows from virtual work with the height-dependent
  kinematic ratio R(h) = cylinder speed / pivot speed, plus flow losses while
  moving, minus ground support while the bucket rests on the ground, plus the
  vertical breakout reaction while digging. Lift power is dp A v_cyl >= 0.
- Bucket (tilt) cylinder: the moment of bucket + payload about the bucket pivot
  (changes sign when the bucket tilts forward past its balance angle, so the
  pressure falls and turns negative while dumping), the digging/breakout force
  while crowding in the heap, and flow losses while tilting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

GRAVITY = 9.81
PA_PER_BAR = 1e5

# Rolling-resistance coefficients of the paper (site surface).
SITES: dict[str, float] = {"paved": 0.01, "gravel": 0.05, "soft": 0.3}
# Bulk density of the heap material [kg/m^3] (dry / wet sand and gravel).
MATERIALS: dict[str, tuple[float, float]] = {"dry": (1550.0, 1700.0), "wet": (1850.0, 2000.0)}


@dataclass(frozen=True, slots=True)
class MachineParams:
    """A ~10 t wheel loader with a primary-torque-controlled hydrostatic drive (paper's figures)."""

    vehicle_mass_kg: float = 10_000.0
    nominal_payload_kg: float = 4_000.0
    bucket_volume_m3: float = 2.45  # 4 t of material at ~1.63 t/m^3
    pump_efficiency: float = 0.8
    motor_efficiency: float = 0.8
    mechanical_efficiency: float = 0.98
    wheel_radius_m: float = 0.6
    drive_ratio: float = 75.0  # motor revolutions per wheel revolution (gearbox and axles)
    motor_displacement_m3: float = 140e-6  # per revolution
    drive_relief_bar: float = 450.0
    adhesion: float = 0.65  # traction limit as a share of the machine's weight
    # boom: two lift cylinders, 100 mm bore
    boom_area_m2: float = 2 * np.pi * 0.05**2
    boom_share_kg: float = 500.0  # boom mass seen at the bucket pivot
    bucket_mass_kg: float = 800.0
    boom_max_height_m: float = 3.4
    boom_flow_loss_bar: float = 12.0
    boom_relief_bar: float = 280.0
    # bucket (tilt) cylinder: bar per kg of bucket + payload per unit moment arm
    bucket_bar_per_kg: float = 0.0216
    bucket_balance_deg: float = (
        -15.0
    )  # tilt angle where the load's moment about the pivot changes sign
    bucket_flow_loss_bar: float = 18.0
    bucket_relief_bar: float = 300.0
    # Digging: the driver's breakout pressure (DriverProfile.breakout_bar, set for this machine)
    # scales with this machine's bucket cylinder; the push on the cutting edge adds bar per N.
    dig_pressure_scale: float = 1.0
    heap_reaction_bar_per_n: float = 6e-4
    name: str = "classic-10t"  # what reports call this machine (domains.draw_machine names them)

    @property
    def max_traction_n(self) -> float:
        return self.adhesion * (self.vehicle_mass_kg + self.nominal_payload_kg) * GRAVITY

    @property
    def motor_nm_per_bar(self) -> float:
        """Motor torque per bar of pressure difference (ideal)."""
        return self.motor_displacement_m3 * PA_PER_BAR / (2 * np.pi)

    @property
    def height_scale(self) -> float:
        """Boom heights (e.g. the truck's rim) relative to the classic 10 t machine's 3.4 m."""
        return self.boom_max_height_m / 3.4

    def boom_ratio(self, height_m: FloatArray) -> FloatArray:
        """Cylinder speed per pivot lifting speed; poorer leverage (more pressure) low down."""
        return 0.20 + 0.08 * np.clip(height_m, 0.0, self.boom_max_height_m) / self.boom_max_height_m


def _gradient(x: FloatArray, dt: float) -> FloatArray:
    if len(x) < 2:
        return np.zeros_like(x)
    return np.gradient(x, dt)


def machine_states(
    *,
    velocity_mps: FloatArray,
    push_n: FloatArray,
    selector: FloatArray,
    boom_height_m: FloatArray,
    ground_support: FloatArray,
    boom_dig_bar: FloatArray,
    bucket_angle_deg: FloatArray,
    bucket_dig_bar: FloatArray,
    payload_kg: FloatArray,
    rolling_resistance: FloatArray,
    dt: float,
    params: MachineParams,
) -> dict[str, FloatArray]:
    """All physical states, each (N,), from the planned motions (see the module docstring)."""
    p = params
    v = velocity_mps
    accel = _gradient(v, dt)
    mass = p.vehicle_mass_kg + payload_kg
    rolling = rolling_resistance * mass * GRAVITY * np.tanh(v / 0.05)
    motion_force = mass * accel + rolling
    # The heap absorbs the push beyond what motion needs; never more traction than adhesion allows.
    pushing = push_n > 0
    drive_force = np.where(
        pushing,
        np.maximum(motion_force, np.minimum(push_n, p.adhesion * mass * GRAVITY)),
        motion_force,
    )
    heap_force = drive_force - motion_force
    # Direction of travel; at standstill the one the selector asks for (neutral: the force's).
    sel_dir = np.where(selector == 1, 1.0, np.where(selector == 2, -1.0, 0.0))
    direction = np.where(np.abs(v) > 0.01, np.sign(v), sel_dir)
    direction = np.where(direction == 0.0, np.where(drive_force >= 0, 1.0, -1.0), direction)
    motor_torque = drive_force * direction * p.wheel_radius_m / p.drive_ratio  # > 0: motoring
    eta = p.motor_efficiency * p.mechanical_efficiency
    ideal_bar = motor_torque / p.motor_nm_per_bar
    drive_bar = np.where(ideal_bar >= 0, ideal_bar / eta, ideal_bar * eta)
    drive_bar = np.clip(drive_bar, -p.drive_relief_bar, p.drive_relief_bar)
    traction_power = drive_force * v
    brake_power = np.maximum(0.0, -traction_power)

    # Boom: virtual work at the bucket pivot -> cylinder pressure.
    h = boom_height_m
    h_dot = _gradient(h, dt)
    h_ddot = _gradient(h_dot, dt)
    lifted_mass = p.boom_share_kg + p.bucket_mass_kg + payload_kg
    ratio = p.boom_ratio(h)
    static_bar = lifted_mass * (GRAVITY + h_ddot) / (p.boom_area_m2 * ratio) / PA_PER_BAR
    boom_bar = (
        static_bar * (1.0 - ground_support)
        + p.boom_flow_loss_bar * np.tanh(h_dot / 0.05)
        + boom_dig_bar
    )
    boom_bar = np.clip(boom_bar, -p.boom_relief_bar, p.boom_relief_bar)
    cyl_speed = ratio * h_dot
    boom_lift_power = np.maximum(0.0, boom_bar * PA_PER_BAR * p.boom_area_m2 * cyl_speed)

    # Bucket: moment of bucket + payload about its pivot, digging force, flow losses.
    phi = bucket_angle_deg
    phi_dot = _gradient(phi, dt)
    arm = np.sin(np.radians(phi - p.bucket_balance_deg))
    bucket_static = p.bucket_bar_per_kg * (p.bucket_mass_kg + payload_kg) * arm
    bucket_bar = bucket_static + p.bucket_flow_loss_bar * np.tanh(phi_dot / 20.0) + bucket_dig_bar
    bucket_bar = np.clip(bucket_bar, -p.bucket_relief_bar, p.bucket_relief_bar)

    return {
        "velocity_mps": v,
        "accel_mps2": accel,
        "mass_kg": mass,
        "payload_kg": payload_kg,
        "traction_force_n": drive_force,
        "rolling_force_n": rolling,
        "heap_force_n": heap_force,
        "traction_power_w": traction_power,
        "brake_power_w": brake_power,
        "drive_pressure_bar": drive_bar,
        "boom_height_m": h,
        "boom_pressure_bar": boom_bar,
        "boom_lift_power_w": boom_lift_power,
        "bucket_angle_deg": phi,
        "bucket_pressure_bar": bucket_bar,
        "rolling_resistance": rolling_resistance,
    }
