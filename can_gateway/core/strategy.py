"""Regeneration strategy: when the drive may regenerate, and with how much power.

What belongs here: the decision RegenEnable on/off and the requested power
limit for one 50 Hz sample, from the supervised phase and the vehicle state.
Pure: no I/O, no clock (time is the `t` argument). The energy physics live in
`core.energy`: the default power limit is `energy_power_limit_kw`, which calls
`core.energy.regen_power_limit_w`; `kinetic_power_limit_kw` is the simpler
upper estimate. Any other estimator can be plugged in.

Two scopes (`StrategyConfig.scope`, `[strategy] scope` in the settings). The
default, "travel_braking", is the paper's way with the engine-pump shaft as the
store: its sinks (auxiliaries, drag) and the next work take braking energy in
any direction and load, so any confirmed braking in travel counts.
"loaded_forward" is the first strategy's, from when the lift was the only use:
forward, loaded travel after a loading. RegenEnable is on only while all of
these hold (checked in this order; the first that fails is the command's
`reason`):

    inputs valid, time finite and not going back   -> else inputs_invalid / time_fault
    phase known, unchanged this sample, TRAVEL      -> else phase_unknown / phase_changed / not_travel
    loaded_forward: the cycle's last work phase was LOADING -> else not_after_loading
    supervisor reports no fault, confidence >= min  -> else phase_fault / low_confidence
    travel_braking: selector FORWARD or REVERSE, |speed| > min -> else not_forward / standing
    loaded_forward: not reversing, selector FORWARD, speed > min
                                                    -> else reversing / not_forward / standing
    loaded_forward: loaded bucket (boom >= threshold) -> else bucket_empty
    decelerating (|v| falling by >= the threshold)  -> else not_decelerating

The bus speed is signed (negative in reverse): in travel_braking the
deceleration is that of |v|, and the power estimate (for a loaded machine) is
scaled by empty / loaded mass when the bucket is empty.

The failures above bucket_empty are safety reasons: RegenEnable goes off at once.
The last two are comfort reasons (they chatter with noise near their
thresholds): RegenEnable follows them only if the previous toggle is at least
`min_toggle_interval_s` old. Switching on always needs that interval too, so
RegenEnable toggles at most once per interval, except for a safety off.

The cycle's last work phase is the last non-travel phase (UNKNOWN included)
that lasted `min_work_phase_s` without a break. A shorter excursion -- a false
unloading for a few hundred ms in the middle of the loaded travel, a brief input
fault -- neither ends the loaded travel nor starts one; a genuine loading or
unloading lasts well over a second (>= 1.5 s in the simulated cycles). This is
safe because regeneration also needs a loaded bucket: a missed short unloading
leaves the boom pressure low. With 0 every non-travel sample counts.

The engine speed request (`EngineSpeedRequest`, sent as J1939 TSC1): while
RegenEnable is on, the override is on in speed control and the requested
speed rises as far as the regeneration power beyond the shaft's own sinks
(auxiliaries, engine drag) can speed the engine-pump shaft up
(`core.energy.requested_omega_step`), within the allowed range. In every other
tick the override is off (mode 0): the engine's governor returns to its working
speed, injecting nothing while the lift and the sinks draw the stored energy.
The default power limit, `shaft_power_limit_kw`, is the braking power beyond
rolling resistance times the chain, within the pump rating: with the shaft as
the store the lift no longer bounds it (`energy_power_limit_kw`, the lift-bound
estimate of the first strategy, is kept and can be plugged in).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import Final, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from can_gateway.core import energy
from can_gateway.core.signals import Direction, Phase
from can_gateway.core.supervisor import SupervisedPhase

KMH_PER_MPS: Final = 3.6
LOADED_MASS_KG: Final = 14_000.0  # the paper's machine, 10 t, with 4 t of material
EMPTY_MASS_KG: Final = 10_000.0  # the same machine with an empty bucket
STRATEGY_SCOPES: Final = ("loaded_forward", "travel_braking")
# Wheel -> mechanical 0.98 -> motor working as a pump 0.8 -> pump working as a motor 0.8.
REGEN_CHAIN_EFFICIENCY: Final = 0.98 * 0.8 * 0.8


class RegenReason(StrEnum):
    """Why the command is what it is; the value is the `reason` string."""

    REGENERATING = "regenerating"
    HELD_ON = "held_on"  # a comfort reason says off, but the last toggle is too recent
    HELD_OFF = "held_off"  # all conditions hold, but the last toggle is too recent
    INPUTS_INVALID = "inputs_invalid"
    TIME_FAULT = "time_fault"
    PHASE_UNKNOWN = "phase_unknown"
    PHASE_CHANGED = "phase_changed"
    NOT_TRAVEL = "not_travel"
    NOT_AFTER_LOADING = "not_after_loading"
    PHASE_FAULT = "phase_fault"
    LOW_CONFIDENCE = "low_confidence"
    REVERSING = "reversing"
    NOT_FORWARD = "not_forward"
    STANDING = "standing"
    BUCKET_EMPTY = "bucket_empty"
    NOT_DECELERATING = "not_decelerating"


# Off for these only when the toggle limit allows it; every other off is immediate.
COMFORT_REASONS: Final = frozenset({RegenReason.BUCKET_EMPTY, RegenReason.NOT_DECELERATING})
SAFETY_REASONS: Final = (
    frozenset(RegenReason)
    - COMFORT_REASONS
    - {
        RegenReason.REGENERATING,
        RegenReason.HELD_ON,
        RegenReason.HELD_OFF,
    }
)


@dataclass(frozen=True)
class StrategyConfig:
    """Thresholds of the first strategy (boom pressures from the simulator: loaded travel
    >= 110 bar, empty <= 45 bar at the 1st/95th percentiles)."""

    min_speed_kmh: float = 2.0  # at or below: standing, no regeneration
    decel_threshold_mps2: float = 0.3  # decelerating when accel <= -this
    min_confidence: float = 0.7
    min_toggle_interval_s: float = 0.5  # least time between RegenEnable toggles (safety off exempt)
    min_work_phase_s: float = 1.0  # a shorter non-travel phase does not change the cycle
    loaded_boom_dp_bar: float = 80.0
    max_regen_power_kw: float = 80.0  # the boom pump's rating (core.energy.MachineParams)
    loaded_mass_kg: float = LOADED_MASS_KG
    chain_efficiency: float = REGEN_CHAIN_EFFICIENCY
    # Where RegenEnable may be on (STRATEGY_SCOPES): "travel_braking" (the default: any braking
    # in travel, forward or reverse, loaded or empty; the engine-pump shaft is the store and
    # its sinks take braking energy in any direction), or "loaded_forward", the first
    # strategy's (forward, loaded, after a loading: when the lift was the only use).
    scope: str = "travel_braking"
    empty_mass_kg: float = EMPTY_MASS_KG  # the power estimate's mass with an empty bucket

    def __post_init__(self) -> None:
        checks = {
            "min_speed_kmh": self.min_speed_kmh >= 0,
            "decel_threshold_mps2": self.decel_threshold_mps2 >= 0,
            "min_confidence": 0 <= self.min_confidence <= 1,
            "min_toggle_interval_s": self.min_toggle_interval_s >= 0,
            "min_work_phase_s": self.min_work_phase_s >= 0,
            "max_regen_power_kw": self.max_regen_power_kw >= 0,
            "loaded_mass_kg": self.loaded_mass_kg > 0,
            "chain_efficiency": 0 <= self.chain_efficiency <= 1,
            "empty_mass_kg": 0 < self.empty_mass_kg <= self.loaded_mass_kg,
        }
        for name, ok in checks.items():
            if not (ok and math.isfinite(getattr(self, name))):
                raise ValueError(f"StrategyConfig: {name}={getattr(self, name)!r} is out of range")
        if not math.isfinite(self.loaded_boom_dp_bar):
            raise ValueError("StrategyConfig: loaded_boom_dp_bar must be finite")
        if self.scope not in STRATEGY_SCOPES:
            raise ValueError(
                f"StrategyConfig: scope={self.scope!r} is not one of {', '.join(STRATEGY_SCOPES)}"
            )


class RegenCommand(NamedTuple):  # immutable and cheap to build, once per tick
    enable: bool
    power_limit_kw: float  # 0 when not enabled
    reason: str  # a RegenReason value


class RegenDemand(Protocol):
    """What the pipeline reads of a strategy's answer (RegenCommand is one)."""

    @property
    def enable(self) -> bool: ...
    @property
    def power_limit_kw(self) -> float: ...


class Strategy(Protocol):
    """What the pipeline asks of a regeneration strategy (RegenStrategy is one; the fault
    tests put one in that always asks for regeneration)."""

    def step(
        self,
        t: float,
        phase: SupervisedPhase,
        speed_kmh: float,
        accel_mps2: float,
        boom_dp_bar: float,
        direction: int,
        inputs_valid: bool,
    ) -> RegenDemand: ...


# (speed_kmh, accel_mps2) -> requested regeneration power in kW; clipped by the strategy.
PowerEstimator = Callable[[float, float], float]


def kinetic_power_limit_kw(
    speed_kmh: float,
    accel_mps2: float,
    mass_kg: float = LOADED_MASS_KG,
    chain_efficiency: float = REGEN_CHAIN_EFFICIENCY,
) -> float:
    """Rate at which the deceleration removes kinetic energy, times the regeneration chain.

    P = eta * m * v * (-a) for a < 0, else 0. Rolling resistance and what the lift
    can absorb are left to the energy model (a refinement, not a safety matter).
    """
    speed_mps = abs(speed_kmh) / KMH_PER_MPS
    deceleration = max(0.0, -accel_mps2)
    return chain_efficiency * mass_kg * speed_mps * deceleration / 1000.0


def energy_power_limit_kw(
    speed_kmh: float, accel_mps2: float, mass_kg: float = LOADED_MASS_KG
) -> float:
    """core.energy's limit: braking power beyond what rolling resistance (gravel, 0.05) takes,
    times the chain, within the boom pump's rating and a nominal truck-loading lift."""
    return (
        energy.regen_power_limit_w(
            speed_kmh / KMH_PER_MPS, -accel_mps2, mass_kg, energy.nominal_lift_energy_j()
        )
        / 1000.0
    )


def shaft_power_limit_kw(
    speed_kmh: float,
    accel_mps2: float,
    mass_kg: float = LOADED_MASS_KG,
    friction: float = energy.TYPICAL_FRICTION,
    chain_efficiency: float = REGEN_CHAIN_EFFICIENCY,
) -> float:
    """Braking power beyond what rolling resistance (gravel, 0.05) takes, times the chain.

    The engine-pump shaft takes it (auxiliaries, drag, lift, and its own speed-up);
    the strategy clips it to the pump rating.
    """
    wheel = energy.braking_wheel_power_w(mass_kg, speed_kmh / KMH_PER_MPS, -accel_mps2, friction)
    return chain_efficiency * wheel / 1000.0


class RegenStrategy:
    """RegenEnable and power limit per sample; remembers the cycle and the last toggle."""

    def __init__(
        self,
        config: StrategyConfig | None = None,
        power_estimator: PowerEstimator | None = None,
    ) -> None:
        self.config = config if config is not None else StrategyConfig()
        cfg = self.config
        self._travel_braking = cfg.scope == "travel_braking"
        # The power estimate is shaft_power_limit_kw's (core/strategy_kernel.py restates it)
        self.default_estimate = power_estimator is None
        self._estimate: PowerEstimator = power_estimator or (
            lambda v, a: shaft_power_limit_kw(v, a, cfg.loaded_mass_kg)
        )
        self.reset()

    def reset(self) -> None:
        self.enabled = False
        self._last_t: float | None = None
        self._last_toggle_t: float | None = None  # None: no toggle yet, switching on is free
        self._restart_toggle_clock = False  # after a time fault: the next good t starts it
        self._last_work_phase: Phase | None = None  # see the module docs
        self._run_phase: Phase | None = None  # current run of one non-travel phase
        self._run_start = 0.0

    def step(
        self,
        t: float,
        phase: SupervisedPhase,
        speed_kmh: float,
        accel_mps2: float,
        boom_dp_bar: float,
        direction: int,
        inputs_valid: bool,
    ) -> RegenCommand:
        reason = self._blocking_reason(
            t, phase, speed_kmh, accel_mps2, boom_dp_bar, direction, inputs_valid
        )
        if reason == RegenReason.TIME_FAULT:
            # Off at once; accept the new clock, and the toggle interval restarts on it.
            self.enabled = False
            self._restart_toggle_clock = True
            self._run_phase = None  # its start is on the old clock
            if _finite(t):
                self._last_t = t
            return RegenCommand(False, 0.0, reason)
        self._last_t = t
        if self._restart_toggle_clock:
            self._last_toggle_t = t
            self._restart_toggle_clock = False

        may_toggle = (
            self._last_toggle_t is None
            or t - self._last_toggle_t >= self.config.min_toggle_interval_s
        )
        if reason is None:
            if self.enabled or may_toggle:
                self._set(True, t)
                power = self._power_kw(speed_kmh, accel_mps2, boom_dp_bar)
                return RegenCommand(True, power, RegenReason.REGENERATING)
            return RegenCommand(False, 0.0, RegenReason.HELD_OFF)
        if reason in COMFORT_REASONS and self.enabled and not may_toggle:
            return RegenCommand(
                True, self._power_kw(speed_kmh, accel_mps2, boom_dp_bar), RegenReason.HELD_ON
            )
        self._set(False, t)
        return RegenCommand(False, 0.0, reason)

    # -- helpers -------------------------------------------------------------

    def _blocking_reason(
        self,
        t: float,
        phase: SupervisedPhase,
        speed_kmh: float,
        accel_mps2: float,
        boom_dp_bar: float,
        direction: int,
        inputs_valid: bool,
    ) -> RegenReason | None:
        """The first condition that forbids regeneration now, or None."""
        cfg = self.config
        if not _finite(t) or (self._last_t is not None and t < self._last_t):
            return RegenReason.TIME_FAULT
        current = phase.phase
        self._track_work_phase(t, current)
        if not inputs_valid or not _all_finite(
            speed_kmh, accel_mps2, boom_dp_bar, phase.confidence
        ):
            return RegenReason.INPUTS_INVALID
        if current == Phase.UNKNOWN:
            return RegenReason.PHASE_UNKNOWN
        if phase.changed:
            return RegenReason.PHASE_CHANGED
        if current != Phase.TRAVEL:
            return RegenReason.NOT_TRAVEL
        wide = self._travel_braking
        if not wide and self._last_work_phase != Phase.LOADING:
            return RegenReason.NOT_AFTER_LOADING
        if phase.fault is not None:
            return RegenReason.PHASE_FAULT
        if phase.confidence < cfg.min_confidence:
            return RegenReason.LOW_CONFIDENCE
        if wide:
            # either direction, but a selector that says which: neutral or unknown is no drive
            if direction not in (Direction.FORWARD, Direction.REVERSE):
                return RegenReason.NOT_FORWARD
            if abs(speed_kmh) <= cfg.min_speed_kmh:
                return RegenReason.STANDING
            # the bus speed is signed (negative in reverse): braking is |v| falling
            accel_mps2 = _magnitude_accel(speed_kmh, accel_mps2)
        else:
            if direction == Direction.REVERSE or speed_kmh < 0:
                return RegenReason.REVERSING
            if direction != Direction.FORWARD:
                return RegenReason.NOT_FORWARD
            if speed_kmh <= cfg.min_speed_kmh:
                return RegenReason.STANDING
            if boom_dp_bar < cfg.loaded_boom_dp_bar:
                return RegenReason.BUCKET_EMPTY
        if accel_mps2 > -cfg.decel_threshold_mps2:
            return RegenReason.NOT_DECELERATING
        return None

    def _track_work_phase(self, t: float, current: Phase) -> None:
        if current == Phase.TRAVEL:
            self._run_phase = None
            return
        if current != self._run_phase:
            self._run_phase, self._run_start = current, t
        if t - self._run_start >= self.config.min_work_phase_s:
            self._last_work_phase = current

    def _set(self, enable: bool, t: float) -> None:
        if enable == self.enabled:
            return
        self.enabled = enable
        self._last_toggle_t = t

    def _power_kw(self, speed_kmh: float, accel_mps2: float, boom_dp_bar: float) -> float:
        try:
            if self._travel_braking:
                speed_kmh, accel_mps2 = abs(speed_kmh), _magnitude_accel(speed_kmh, accel_mps2)
            power = float(self._estimate(speed_kmh, accel_mps2))
        except (ArithmeticError, ValueError):
            return 0.0
        if not math.isfinite(power):
            return 0.0
        cfg = self.config
        if self._travel_braking and boom_dp_bar < cfg.loaded_boom_dp_bar:
            # the estimate is for a loaded machine; braking power (and rolling resistance)
            # scale with the mass: an empty bucket asks for less, never more than it brakes
            power *= cfg.empty_mass_kg / cfg.loaded_mass_kg
        return min(max(power, 0.0), self.config.max_regen_power_kw)


def _magnitude_accel(speed_kmh: float, accel_mps2: float) -> float:
    """The rate of change of |v| (m/s^2) from a signed speed's acceleration."""
    return -accel_mps2 if speed_kmh < 0 else accel_mps2


def _all_finite(a: float, b: float, c: float, d: float) -> bool:
    isfinite = math.isfinite
    try:
        return isfinite(a) and isfinite(b) and isfinite(c) and isfinite(d)
    except TypeError:
        return False


def _finite(value: float) -> bool:
    try:
        return math.isfinite(value)
    except TypeError:
        return False


# ---------------------------------------------------------------- engine speed request (TSC1)


class OverrideMode(IntEnum):
    """J1939-71 SPN 695, Engine Override Control Mode (the values the gateway sends)."""

    DISABLED = 0  # the engine's own governor
    SPEED_CONTROL = 1  # the requested speed


class EngineRequest(NamedTuple):
    mode: OverrideMode
    speed_rpm: float  # requested speed; 0 when the override is off (the engine ignores it)


OVERRIDE_OFF: Final = EngineRequest(OverrideMode.DISABLED, 0.0)


class EngineSpeedRequest:
    """TSC1 content per tick: override on (speed control) exactly while RegenEnable is on.

    `step` takes the RegenEnable and power limit the gateway actually sends (after
    every fault and safe-state rule), so a fault, an unknown phase or RegenEnable 0
    give the override off in the same tick. The requested speed starts at the
    working speed when regeneration starts and follows
    `core.energy.requested_omega_step`. Pure: time is an argument.
    """

    MAX_STEP_S: Final = 0.5  # a longer gap between ticks integrates nothing

    def __init__(self, shaft: energy.ShaftParams = energy.LOADER_SHAFT) -> None:
        self.shaft = shaft
        self.reset()

    def reset(self) -> None:
        self._omega = self.shaft.working_omega
        self._last_t: float | None = None

    def step(self, t: float, regen: bool, power_limit_kw: float) -> EngineRequest:
        if not regen or not _finite(t) or not _finite(power_limit_kw):
            self.reset()
            return OVERRIDE_OFF
        dt = 0.0
        if self._last_t is not None and 0.0 < t - self._last_t <= self.MAX_STEP_S:
            dt = t - self._last_t
        self._last_t = t
        self._omega = energy.requested_omega_step(
            self._omega, power_limit_kw * 1000.0, dt, self.shaft
        )
        return EngineRequest(OverrideMode.SPEED_CONTROL, self._omega / energy.RAD_PER_RPM)


def shaft_under_strategy(
    t_s: npt.ArrayLike,
    demand_power_w: npt.ArrayLike,
    braking_shaft_power_w: npt.ArrayLike,
    regen: npt.ArrayLike,
    power_limit_w: npt.ArrayLike | None = None,
    shaft: energy.ShaftParams = energy.LOADER_SHAFT,
    *,
    raise_speed: bool = True,
) -> energy.ShaftFlows:
    """What a RegenEnable stream realises on the shaft, with the TSC1 request of this module.

    Per sample the drive offers min(braking x chain, power limit) where `regen`
    is on; the engine's reference is `EngineSpeedRequest`'s speed while the
    override is on (`raise_speed`; False: TSC1 off, the working speed always),
    and `core.energy.shaft_response` says what the shaft takes and what fuel it
    still needs. `power_limit_w` defaults to the braking power itself.
    """
    t = np.asarray(t_s, dtype=np.float64)
    braking = np.maximum(np.asarray(braking_shaft_power_w, dtype=np.float64), 0.0)
    on = np.asarray(regen, dtype=bool)
    limit = braking if power_limit_w is None else np.asarray(power_limit_w, dtype=np.float64)
    offered = np.where(on, np.minimum(braking, limit), 0.0)
    reference = None
    if raise_speed:
        request = EngineSpeedRequest(shaft)
        omega = np.full(len(t), shaft.working_omega)
        for i in np.flatnonzero(on | np.roll(on, 1)):  # on, and the first sample after
            command = request.step(float(t[i]), bool(on[i]), float(limit[i]) / 1000.0)
            if command.mode == OverrideMode.SPEED_CONTROL:
                omega[i] = command.speed_rpm * energy.RAD_PER_RPM
        reference = omega
    return energy.shaft_response(t, demand_power_w, offered, reference, shaft)
