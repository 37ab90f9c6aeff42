"""The energy account as a kernel over arrays of decisions, its state explicit.

`core.energy.RegenAccount.update` (with `shaft_step`) is the specification: this module
restates it as one function over a run of decisions in the subset of Python numba
compiles, so replay can account a whole batch in one call; interpreted it gives the
same answers bit for bit (tests/test_energy_kernel.py). `AccountKernel` packs a
RegenAccount's parameters once, carries the state, and keeps the account object's
public figures (cycle and total energy, completed cycles) as `update` would.

Encodings: phases are `Phase` values; an optional input is a value with a `given` flag
(the spec's None); NaN in the state stands for "none yet".

Pure: no I/O, no clock (time is the `t` array).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Final

import numpy as np

from can_gateway.core.energy import GRAVITY_MPS2, RAD_PER_RPM, RegenAccount, ShaftParams
from can_gateway.core.signals import Phase

LOADING: Final = int(Phase.LOADING)
NO_PHASE: Final = -1  # the state's "no phase yet"

# state slots
S_CYCLE_J, S_TOTAL_J, S_LAST_T, S_LAST_SPEED, S_LAST_PHASE, S_OMEGA = 0, 1, 2, 3, 4, 5
N_STATE: Final = 6
# params slots (the account's own)
P_MASS, P_FRICTION, P_CHAIN, P_MAX_GAP = range(4)
N_PARAMS: Final = 4
# A ShaftParams as the kernels take it (this account and strategy_kernel.engine_request):
# `pack_shaft` is the one place that lays it out.
(
    SH_INERTIA,
    SH_W_WORK,
    SH_W_MAX,
    SH_AUX,
    SH_FMEP0,
    SH_FMEP_K,
    SH_DISPLACEMENT,
    SH_TAU,
    SH_WORK_RPM,
) = range(9)
N_SHAFT: Final = 9


def pack_shaft(shaft: ShaftParams) -> np.ndarray:
    """The shaft's parameters in the SH_* slots."""
    packed = np.zeros(N_SHAFT)
    packed[SH_INERTIA] = shaft.inertia_kgm2
    packed[SH_W_WORK] = shaft.working_omega
    packed[SH_W_MAX] = shaft.max_omega
    packed[SH_AUX] = shaft.aux_power_w
    packed[SH_FMEP0] = shaft.fmep_pa_at_working
    packed[SH_FMEP_K] = shaft.fmep_pa_per_krpm
    packed[SH_DISPLACEMENT] = shaft.displacement_m3
    packed[SH_TAU] = shaft.time_constant_s
    packed[SH_WORK_RPM] = shaft.working_speed_rpm
    return packed


def account(
    params: np.ndarray,
    shaft: np.ndarray,
    state: np.ndarray,
    t_in: np.ndarray,
    phase_in: np.ndarray,
    regen_in: np.ndarray,
    speed_in: np.ndarray,
    speed_given_in: np.ndarray,
    limit_in: np.ndarray,
    limit_given_in: np.ndarray,
    rpm_in: np.ndarray,
    rpm_given_in: np.ndarray,
    cycle_j_out: np.ndarray,
    total_j_out: np.ndarray,
    finished_out: np.ndarray,
) -> None:
    """RegenAccount.update for each decision in turn: the cycle and total energy after
    it, and the finished cycle's energy where a cycle closed (NaN elsewhere)."""
    mass = params[P_MASS]
    friction = params[P_FRICTION]
    chain = params[P_CHAIN]
    max_gap = params[P_MAX_GAP]
    j = shaft[SH_INERTIA]
    w_work = shaft[SH_W_WORK]
    w_max = shaft[SH_W_MAX]
    aux = shaft[SH_AUX]
    fmep0 = shaft[SH_FMEP0]
    fmep_k = shaft[SH_FMEP_K]
    displacement = shaft[SH_DISPLACEMENT]
    tau = shaft[SH_TAU]
    work_rpm = shaft[SH_WORK_RPM]

    cycle_j = state[S_CYCLE_J]
    total_j = state[S_TOTAL_J]
    last_t = state[S_LAST_T]
    last_speed = state[S_LAST_SPEED]
    last_phase = int(state[S_LAST_PHASE])
    omega_state = state[S_OMEGA]
    for i in range(t_in.shape[0]):
        t = t_in[i]
        phase = phase_in[i]
        finished_out[i] = math.nan
        if phase == LOADING and last_phase != NO_PHASE and last_phase != LOADING:
            finished_out[i] = cycle_j
            cycle_j = 0.0
        last_phase = phase
        if not math.isfinite(t):
            cycle_j_out[i] = cycle_j
            total_j_out[i] = total_j
            continue
        regen = regen_in[i] != 0
        speed_given = speed_given_in[i] != 0
        has_speed = speed_given and math.isfinite(speed_in[i])
        speed = speed_in[i]
        has_limit = limit_given_in[i] != 0 and math.isfinite(limit_in[i])
        limit = max(0.0, limit_in[i]) if has_limit else 0.0
        dt = t - last_t if not math.isnan(last_t) else 0.0
        if 0.0 < dt <= max_gap:
            offered = 0.0
            if not regen:
                pass
            elif has_speed and not math.isnan(last_speed):
                deceleration = (abs(last_speed) - abs(speed)) / dt
                mid_speed = 0.5 * (abs(last_speed) + abs(speed))
                # braking_wheel_power_w
                excess = deceleration - friction * GRAVITY_MPS2
                wheel = 0.0 if excess <= 0.0 or mass <= 0.0 else mass * excess * abs(mid_speed)
                offered = wheel * chain
                if has_limit:
                    offered = min(offered, limit)
            elif not speed_given and has_limit:
                offered = limit
            has_reference = regen and rpm_given_in[i] != 0 and math.isfinite(rpm_in[i])
            # _shaft_takes: one step of shaft_step with the sinks as the load
            omega = omega_state if not math.isnan(omega_state) else w_work
            reference = rpm_in[i] * RAD_PER_RPM if has_reference else w_work
            reference = min(max(reference, w_work), w_max)
            rpm = omega / RAD_PER_RPM
            fmep = fmep0 + fmep_k * (rpm - work_rpm) / 1e3
            load = aux + max(0.0, fmep) * displacement / (4.0 * math.pi) * omega
            step_dt = max(0.0, dt)
            if omega > reference:
                taken = min(max(0.0, offered), load)
                fuel = 0.0
                above = 0.5 * j * (omega * omega - reference * reference)
                deficit = (load - taken) * step_dt
                if deficit > above and step_dt > 0:
                    omega_state = reference
                else:
                    squared = omega * omega + 2.0 * (fuel + taken - load) * step_dt / j
                    omega_state = min(max(math.sqrt(max(squared, 0.0)), w_work), w_max)
            else:
                wanted = j * omega * (reference - omega) / tau + load
                taken = min(max(0.0, offered), max(0.0, wanted))
                fuel = max(0.0, wanted - taken)
                squared = omega * omega + 2.0 * (fuel + taken - load) * step_dt / j
                omega_state = min(max(math.sqrt(max(squared, 0.0)), w_work), w_max)
            cycle_j += taken * dt
            total_j += taken * dt
        if not speed_given or has_speed:
            last_t = t
            last_speed = speed if has_speed else math.nan
        cycle_j_out[i] = cycle_j
        total_j_out[i] = total_j
    state[S_CYCLE_J] = cycle_j
    state[S_TOTAL_J] = total_j
    state[S_LAST_T] = last_t
    state[S_LAST_SPEED] = last_speed
    state[S_LAST_PHASE] = last_phase
    state[S_OMEGA] = omega_state


AccountKernelFunction = Callable[..., None]


class AccountKernel:
    """RegenAccount.update over runs of decisions for `target` (a fresh RegenAccount whose
    parameters it packs once): the kernel's state carried between calls, and the
    account's public figures (cycle_energy_j, total_energy_j, completed cycles and their
    times, cycle_start_t) kept as update keeps them."""

    def __init__(self, target: RegenAccount, kernel: AccountKernelFunction = account) -> None:
        self.target = target
        self.kernel = kernel
        params = np.zeros(N_PARAMS)
        params[P_MASS] = target.mass_kg
        params[P_FRICTION] = target.friction
        params[P_CHAIN] = target.params.regen_chain_efficiency
        params[P_MAX_GAP] = target.max_gap_s
        # braking_wheel_power_w refuses a bad friction at the first regenerating sample;
        # the kernel cannot raise: refuse it here, as early
        if not (target.friction >= 0.0 and math.isfinite(target.friction)):
            raise ValueError(
                f"rolling friction must be a finite number >= 0, got {target.friction}"
            )
        self._params = params
        self._shaft = pack_shaft(target.shaft)
        self._state = np.array([0.0, 0.0, math.nan, math.nan, float(NO_PHASE), math.nan])

    def run(
        self,
        t: np.ndarray,
        phase: np.ndarray,
        regen: np.ndarray,
        speed: np.ndarray,
        speed_given: np.ndarray,
        limit: np.ndarray,
        limit_given: np.ndarray,
        rpm: np.ndarray,
        rpm_given: np.ndarray,
    ) -> tuple[list[float], list[float]]:
        """Account each decision in turn; (cycle J, total J) after each, as Python floats."""
        n = len(t)
        cycle_j = np.empty(n)
        total_j = np.empty(n)
        finished = np.empty(n)
        self.kernel(
            self._params,
            self._shaft,
            self._state,
            t,
            phase,
            regen,
            speed,
            speed_given,
            limit,
            limit_given,
            rpm,
            rpm_given,
            cycle_j,
            total_j,
            finished,
        )
        target = self.target
        closed = np.flatnonzero(~np.isnan(finished))
        for i in closed.tolist():  # a cycle closed: the account's books as update keeps them
            energy = float(finished[i])
            at = float(t[i])
            target.completed_cycles_j.append(energy)
            target.completed_cycles_t.append((target.cycle_start_t, at))
            target.completed_cycles += 1
            target.cycle_start_t = at
        cycles, totals = cycle_j.tolist(), total_j.tolist()
        if n:
            target.cycle_energy_j = cycles[-1]
            target.total_energy_j = totals[-1]
        return cycles, totals
