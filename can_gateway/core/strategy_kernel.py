"""The regeneration strategy and the TSC1 request as kernels over arrays of ticks, their
state explicit.

`core.strategy.RegenStrategy.step` with its own power estimate
(`shaft_power_limit_kw`) is the specification: this module restates its rules (the
blocking conditions in their order, the toggle interval, holding on through a comfort
reason, the work phase before travel) as one function over a run of ticks, in the
subset of Python numba compiles; interpreted it gives the same answers bit for bit
(tests/test_strategy_kernel.py). Only RegenEnable and the power limit come out: the
pipeline reads nothing else of a RegenCommand. `engine_request` restates
`EngineSpeedRequest.step` (with `core.energy.requested_omega_step`) the same way.

`StrategyKernel.for_strategy` packs a RegenStrategy built with the default estimator;
any other strategy (a power estimator of its own, another Strategy) has no kernel and
runs as it is.

Pure: no I/O, no clock (time is the `t` array).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Final

import numpy as np

from can_gateway.core.energy import GRAVITY_MPS2, RAD_PER_RPM, TYPICAL_FRICTION
from can_gateway.core.energy_kernel import (
    SH_AUX,
    SH_DISPLACEMENT,
    SH_FMEP0,
    SH_FMEP_K,
    SH_INERTIA,
    SH_W_MAX,
    SH_W_WORK,
    SH_WORK_RPM,
    pack_shaft,
)
from can_gateway.core.signals import Direction, Phase
from can_gateway.core.strategy import (
    KMH_PER_MPS,
    OVERRIDE_OFF,
    REGEN_CHAIN_EFFICIENCY,
    EngineRequest,
    EngineSpeedRequest,
    OverrideMode,
    RegenStrategy,
)

TRAVEL: Final = int(Phase.TRAVEL)
LOADING: Final = int(Phase.LOADING)
UNKNOWN: Final = int(Phase.UNKNOWN)
FORWARD: Final = int(Direction.FORWARD)
REVERSE: Final = int(Direction.REVERSE)
NONE: Final = -1  # the state's "no phase"

# params slots
(
    P_WIDE,
    P_MIN_SPEED,
    P_DECEL,
    P_MIN_CONF,
    P_MIN_TOGGLE,
    P_MIN_WORK,
    P_LOADED_BOOM,
    P_MAX_POWER,
    P_LOADED_MASS,
    P_EMPTY_MASS,
) = range(10)
N_PARAMS: Final = 10
# state slots (floats; NaN: none yet)
S_ENABLED, S_LAST_T, S_LAST_TOGGLE_T, S_RESTART, S_LAST_WORK, S_RUN_PHASE, S_RUN_START = range(7)
N_STATE: Final = 7

# The blocking conditions that hold RegenEnable on within the toggle interval
# (core.strategy.COMFORT_REASONS); every other one switches it off at once.
NOT_BLOCKED, BLOCKED, COMFORT, TIME_FAULT = 0, 1, 2, 3


def strategy(
    params: np.ndarray,
    state: np.ndarray,
    t_in: np.ndarray,
    phase_in: np.ndarray,
    confidence_in: np.ndarray,
    phase_fault_in: np.ndarray,
    changed_in: np.ndarray,
    speed_in: np.ndarray,
    accel_in: np.ndarray,
    boom_in: np.ndarray,
    direction_in: np.ndarray,
    valid_in: np.ndarray,
    enable_out: np.ndarray,
    power_out: np.ndarray,
) -> None:
    """RegenStrategy.step for each tick in turn: RegenEnable and the power limit (kW)."""
    wide = params[P_WIDE] != 0.0
    min_speed = params[P_MIN_SPEED]
    decel_threshold = params[P_DECEL]
    min_conf = params[P_MIN_CONF]
    min_toggle = params[P_MIN_TOGGLE]
    min_work = params[P_MIN_WORK]
    loaded_boom = params[P_LOADED_BOOM]
    max_power = params[P_MAX_POWER]
    loaded_mass = params[P_LOADED_MASS]
    empty_mass = params[P_EMPTY_MASS]

    enabled = state[S_ENABLED] != 0.0
    last_t = state[S_LAST_T]
    last_toggle_t = state[S_LAST_TOGGLE_T]
    restart = state[S_RESTART] != 0.0
    last_work = int(state[S_LAST_WORK])
    run_phase = int(state[S_RUN_PHASE])
    run_start = state[S_RUN_START]
    for i in range(t_in.shape[0]):
        t = t_in[i]
        phase = phase_in[i]
        speed = speed_in[i]
        accel = accel_in[i]
        boom = boom_in[i]
        confidence = confidence_in[i]
        direction = direction_in[i]
        # ---- the first blocking condition (RegenStrategy._blocking_reason)
        if not math.isfinite(t) or (not math.isnan(last_t) and t < last_t):
            verdict = TIME_FAULT
        else:
            if phase == TRAVEL:  # _track_work_phase
                run_phase = NONE
            else:
                if phase != run_phase:
                    run_phase = phase
                    run_start = t
                if t - run_start >= min_work:
                    last_work = phase
            verdict = NOT_BLOCKED
            if valid_in[i] == 0 or not (
                math.isfinite(speed)
                and math.isfinite(accel)
                and math.isfinite(boom)
                and math.isfinite(confidence)
            ):
                verdict = BLOCKED
            elif phase == UNKNOWN or changed_in[i] != 0 or phase != TRAVEL:
                verdict = BLOCKED
            elif not wide and last_work != LOADING:
                verdict = BLOCKED
            elif phase_fault_in[i] != 0 or confidence < min_conf:
                verdict = BLOCKED
            elif wide:
                if direction != FORWARD and direction != REVERSE:
                    verdict = BLOCKED
                elif abs(speed) <= min_speed:
                    verdict = BLOCKED
                else:
                    magnitude = -accel if speed < 0 else accel
                    if magnitude > -decel_threshold:
                        verdict = COMFORT
            elif direction == REVERSE or speed < 0 or direction != FORWARD:
                verdict = BLOCKED
            elif speed <= min_speed:
                verdict = BLOCKED
            elif boom < loaded_boom or accel > -decel_threshold:
                verdict = COMFORT
        # ---- RegenStrategy.step
        if verdict == TIME_FAULT:
            enabled = False
            restart = True
            run_phase = NONE
            if math.isfinite(t):
                last_t = t
            enable_out[i] = False
            power_out[i] = 0.0
            continue
        last_t = t
        if restart:
            last_toggle_t = t
            restart = False
        may_toggle = math.isnan(last_toggle_t) or t - last_toggle_t >= min_toggle
        on = False
        if verdict == NOT_BLOCKED:
            if enabled or may_toggle:
                if not enabled:
                    enabled = True
                    last_toggle_t = t
                on = True
        elif verdict == COMFORT and enabled and not may_toggle:
            on = True
        elif enabled:
            enabled = False
            last_toggle_t = t
        power = 0.0
        if on:  # RegenStrategy._power_kw with shaft_power_limit_kw
            v = abs(speed) if wide else speed
            a = (-accel if speed < 0 else accel) if wide else accel
            excess = -a - TYPICAL_FRICTION * GRAVITY_MPS2
            if excess <= 0.0 or loaded_mass <= 0.0:
                wheel = 0.0
            else:
                wheel = loaded_mass * excess * abs(v / KMH_PER_MPS)
            power = REGEN_CHAIN_EFFICIENCY * wheel / 1000.0
            if not math.isfinite(power):
                power = 0.0
            if wide and boom < loaded_boom:
                power *= empty_mass / loaded_mass
            power = min(max(power, 0.0), max_power)
        enable_out[i] = on
        power_out[i] = power
    state[S_ENABLED] = 1.0 if enabled else 0.0
    state[S_LAST_T] = last_t
    state[S_LAST_TOGGLE_T] = last_toggle_t
    state[S_RESTART] = 1.0 if restart else 0.0
    state[S_LAST_WORK] = last_work
    state[S_RUN_PHASE] = run_phase
    state[S_RUN_START] = run_start


StrategyKernelFunction = Callable[..., None]


class StrategyKernel:
    """RegenStrategy.step over runs of ticks: its configuration packed once, the state
    carried between calls. Build it with `for_strategy` (None when the strategy has no
    kernel)."""

    def __init__(self, spec: RegenStrategy, kernel: StrategyKernelFunction = strategy) -> None:
        cfg = spec.config
        self.kernel = kernel
        params = np.zeros(N_PARAMS)
        params[P_WIDE] = 1.0 if cfg.scope == "travel_braking" else 0.0
        params[P_MIN_SPEED] = cfg.min_speed_kmh
        params[P_DECEL] = cfg.decel_threshold_mps2
        params[P_MIN_CONF] = cfg.min_confidence
        params[P_MIN_TOGGLE] = cfg.min_toggle_interval_s
        params[P_MIN_WORK] = cfg.min_work_phase_s
        params[P_LOADED_BOOM] = cfg.loaded_boom_dp_bar
        params[P_MAX_POWER] = cfg.max_regen_power_kw
        params[P_LOADED_MASS] = cfg.loaded_mass_kg
        params[P_EMPTY_MASS] = cfg.empty_mass_kg
        self._params = params
        self._state = np.array([0.0, math.nan, math.nan, 0.0, NONE, NONE, 0.0])

    @classmethod
    def for_strategy(
        cls, spec: object, kernel: StrategyKernelFunction = strategy
    ) -> StrategyKernel | None:
        """A kernel for a fresh RegenStrategy with its own estimate; None for anything else."""
        if type(spec) is not RegenStrategy or not spec.default_estimate:
            return None
        return cls(spec, kernel)

    def run(
        self,
        t: np.ndarray,
        phase: np.ndarray,
        confidence: np.ndarray,
        phase_fault: np.ndarray,
        changed: np.ndarray,
        speed_kmh: np.ndarray,
        accel_mps2: np.ndarray,
        boom_dp_bar: np.ndarray,
        direction: np.ndarray,
        inputs_valid: np.ndarray,
    ) -> tuple[list[bool], list[float]]:
        """(RegenEnable, power limit kW) for each tick, as Python values."""
        n = len(t)
        enable = np.empty(n, dtype=np.bool_)
        power = np.empty(n)
        self.kernel(
            self._params,
            self._state,
            t,
            phase,
            confidence,
            phase_fault,
            changed,
            speed_kmh,
            accel_mps2,
            boom_dp_bar,
            direction,
            inputs_valid,
            enable,
            power,
        )
        return enable.tolist(), power.tolist()


# ---------------------------------------------------------------- TSC1 (EngineSpeedRequest)
def engine_request(
    max_step: float,
    shaft: np.ndarray,
    state: np.ndarray,
    t_in: np.ndarray,
    regen_in: np.ndarray,
    power_in: np.ndarray,
    on_out: np.ndarray,
    speed_out: np.ndarray,
) -> None:
    """EngineSpeedRequest.step for each tick in turn: override on, and the requested
    speed (rpm); `shaft` as energy_kernel.pack_shaft lays it out; state [omega request,
    last t (NaN: none)]."""
    w_work = shaft[SH_W_WORK]
    w_max = shaft[SH_W_MAX]
    inertia = shaft[SH_INERTIA]
    aux = shaft[SH_AUX]
    fmep0 = shaft[SH_FMEP0]
    fmep_k = shaft[SH_FMEP_K]
    displacement = shaft[SH_DISPLACEMENT]
    work_rpm = shaft[SH_WORK_RPM]
    omega_request = state[0]
    last_t = state[1]
    for i in range(t_in.shape[0]):
        t = t_in[i]
        power_kw = power_in[i]
        if regen_in[i] == 0 or not math.isfinite(t) or not math.isfinite(power_kw):
            omega_request = w_work  # reset
            last_t = math.nan
            on_out[i] = False
            speed_out[i] = 0.0
            continue
        dt = 0.0
        if not math.isnan(last_t) and 0.0 < t - last_t <= max_step:
            dt = t - last_t
        last_t = t
        regen_power_w = power_kw * 1000.0
        # core.energy.requested_omega_step
        if not (
            math.isfinite(omega_request) and math.isfinite(regen_power_w) and math.isfinite(dt)
        ):
            omega_request = w_work
        else:
            omega = min(max(omega_request, w_work), w_max)
            rpm = omega / RAD_PER_RPM
            fmep = fmep0 + fmep_k * (rpm - work_rpm) / 1e3
            sink = aux + max(0.0, fmep) * displacement / (4.0 * math.pi) * omega
            surplus = max(0.0, regen_power_w) - sink
            squared = omega * omega + 2.0 * surplus * max(0.0, dt) / inertia
            omega_request = min(max(math.sqrt(max(squared, 0.0)), w_work), w_max)
        on_out[i] = True
        speed_out[i] = omega_request / RAD_PER_RPM
    state[0] = omega_request
    state[1] = last_t


EngineRequestKernelFunction = Callable[..., None]


class EngineRequestKernel:
    """EngineSpeedRequest.step over runs of ticks, the shaft packed once, the state
    carried between calls."""

    def __init__(
        self, spec: EngineSpeedRequest, kernel: EngineRequestKernelFunction = engine_request
    ) -> None:
        self.kernel = kernel
        self._max_step = spec.MAX_STEP_S
        self._shaft = pack_shaft(spec.shaft)
        self._state = np.array([spec.shaft.working_omega, math.nan])

    def run(self, t: np.ndarray, regen: np.ndarray, power_kw: np.ndarray) -> list[EngineRequest]:
        """The TSC1 content of each tick, as EngineSpeedRequest.step gives it."""
        n = len(t)
        on = np.empty(n, dtype=np.bool_)
        speed = np.empty(n)
        self.kernel(self._max_step, self._shaft, self._state, t, regen, power_kw, on, speed)
        control = OverrideMode.SPEED_CONTROL
        return [
            EngineRequest(control, s) if o else OVERRIDE_OFF
            for o, s in zip(on.tolist(), speed.tolist(), strict=True)
        ]
