"""The shaft model: engine, flywheel and pumps as the store (core.energy.shaft_response)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from can_gateway.core import energy
from can_gateway.core.energy import LOADER_SHAFT, RegenAccount, ShaftParams, shaft_response
from can_gateway.core.strategy import shaft_under_strategy

DT = 0.02


def test_datasheet_class_defaults_and_their_derived_figures() -> None:
    s = LOADER_SHAFT
    # J (w_max^2 - w_work^2) / 2 = 0.75 * ((2300 pi/30)^2 - (1800 pi/30)^2) = 16.86 kJ
    assert s.capacity_j == pytest.approx(16_857, rel=1e-3)
    # drag = FMEP x V_d / (4 pi) x w: 1.5 bar * 4.5 l / 4 pi * 188.5 rad/s = 10.1 kW
    assert s.drag_power_w(s.working_omega) == pytest.approx(10_125, rel=1e-3)
    assert s.drag_power_w(s.max_omega) == pytest.approx(
        1.8e5 * 4.5e-3 / (4 * math.pi) * s.max_omega
    )
    with pytest.raises(ValueError):
        ShaftParams(working_speed_rpm=2000, max_speed_rpm=1900)


def test_no_regeneration_the_fuel_does_everything_at_working_speed() -> None:
    t = np.arange(0, 10, DT)
    demand = np.full(len(t), 30e3)
    flows = shaft_response(t, demand, np.zeros(len(t)))
    assert np.allclose(flows.omega, LOADER_SHAFT.working_omega)
    sinks = LOADER_SHAFT.sink_power_w(LOADER_SHAFT.working_omega)
    assert np.allclose(flows.fuel_power_w, 30e3 + sinks)
    assert flows.regen_j == 0.0


def test_without_a_speed_request_regeneration_covers_only_the_present_demand() -> None:
    t = np.arange(0, 4, DT)
    demand = np.full(len(t), 5e3)
    flows = shaft_response(t, demand, np.full(len(t), 60e3))
    sinks = LOADER_SHAFT.sink_power_w(LOADER_SHAFT.working_omega)
    assert np.allclose(flows.regen_power_w, 5e3 + sinks)  # the rest goes to the brakes
    assert np.allclose(flows.fuel_power_w, 0.0)  # fuel cut while it does
    assert np.allclose(flows.omega, LOADER_SHAFT.working_omega)


def test_a_speed_request_stores_braking_energy_and_the_loads_draw_it_back() -> None:
    t = np.arange(0, 12, DT)
    n = len(t)
    braking = np.where(t < 2.0, 60e3, 0.0)
    demand = np.where(t >= 4.0, 20e3, 0.0)  # the lift after the stop
    regen = braking > 0
    stored = shaft_under_strategy(t, demand, braking, regen)
    plain = shaft_under_strategy(t, demand, braking, regen, raise_speed=False)
    assert stored.omega.max() > LOADER_SHAFT.working_omega + 10  # it sped up
    assert stored.omega.max() <= LOADER_SHAFT.max_omega + 1e-9
    assert stored.regen_j > plain.regen_j + 5e3  # the store took more
    # After the request ends the governor injects nothing until the speed is back down.
    above = stored.omega > LOADER_SHAFT.working_omega + 1e-9
    falling = (t > 2.1) & above & np.append(above[1:], False)  # (the step that lands refuels)
    assert falling.any() and np.allclose(stored.fuel_power_w[falling], 0.0)
    assert stored.omega[-1] == pytest.approx(LOADER_SHAFT.working_omega)
    # Energy balance: fuel + regen = demand + aux + drag + what is left in the shaft.
    lhs = stored.fuel_j + stored.regen_j
    rhs = stored.demand_j + stored.aux_j + stored.drag_j
    rhs += LOADER_SHAFT.stored_energy_j(float(stored.omega[-1]))
    assert lhs == pytest.approx(rhs, rel=2e-3)
    # Fuel saved = regeneration taken - the extra drag at the raised speed.
    base = shaft_response(t, demand, np.zeros(n))
    saved = base.fuel_j - stored.fuel_j
    assert saved == pytest.approx(stored.regen_j - (stored.drag_j - base.drag_j), rel=2e-3)
    assert base.fuel_j - plain.fuel_j < saved


def test_first_order_response_to_the_request() -> None:
    shaft = LOADER_SHAFT
    t = np.arange(0, 2, 0.001)
    reference = np.full(len(t), shaft.max_omega)
    flows = shaft_response(t, np.zeros(len(t)), np.full(len(t), 1e6), reference)
    # w(tau) - w0 = (w_ref - w0) (1 - 1/e), up to the Euler step
    i = int(round(shaft.time_constant_s / 0.001))
    rise = (flows.omega[i] - shaft.working_omega) / (shaft.max_omega - shaft.working_omega)
    assert rise == pytest.approx(1 - math.exp(-1), abs=0.01)


def test_live_account_follows_the_shaft_model() -> None:
    """Braking at 1 m/s^2 from 20 km/h with regeneration: what the shaft takes, no more."""
    account = RegenAccount()
    raised = RegenAccount()
    speed = 20 / 3.6
    t = 0.0
    for phase in ("loading", "travel"):
        account.update(t, phase, False, speed, 0.0)
        raised.update(t, phase, False, speed, 0.0)
        t += DT
    request = 1800.0
    while speed > 1.0:
        speed -= 1.0 * DT
        request = min(2300.0, request + 20.0)
        account.update(t, "travel", True, speed, 200e3)
        raised.update(t, "travel", True, speed, 200e3, request)
        t += DT
    # At working speed the shaft takes min(braking x chain, auxiliaries + drag) each step.
    sinks = LOADER_SHAFT.sink_power_w(LOADER_SHAFT.working_omega)
    v, expected, offered = 20 / 3.6, 0.0, 0.0
    while v > 1.0:
        mid = v - 0.5 * DT
        braking = energy.braking_wheel_power_w(14_000, mid, 1.0, 0.05) * 0.6272
        expected += min(braking, sinks) * DT
        offered += braking * DT
        v -= DT
    assert account.cycle_energy_j == pytest.approx(expected, rel=0.01)
    assert raised.cycle_energy_j > account.cycle_energy_j + 5e3  # the speed-up stored some
    assert raised.cycle_energy_j < offered
    assert raised.engine_speed_rpm > 1800.0


def test_shaft_under_strategy_is_the_shaft_response_to_the_offered_power_and_the_request() -> None:
    """The documented composition, built sample by sample: the drive offers
    min(braking, limit) where RegenEnable is on (nothing elsewhere, nothing for braking <= 0),
    and the engine's reference is EngineSpeedRequest stepped on every sample."""
    from can_gateway.core.strategy import EngineSpeedRequest, OverrideMode

    shaft = ShaftParams(inertia_kgm2=1.1, aux_power_w=4_000.0, max_speed_rpm=2500.0)
    t = np.arange(0, 8, DT)
    n = len(t)
    rng = np.random.default_rng(11)
    braking = rng.uniform(-5e3, 70e3, n)
    braking[(t > 1.0) & (t < 1.3)] = 0.0  # on, but nothing to regenerate
    regen = ((t > 0.5) & (t < 2.5)) | ((t > 3.0) & (t < 3.6)) | ((t > 5.0) & (t < 7.0))
    regen[200:230:2] = True  # single-sample pulses, one sample apart
    limit = np.where(t < 4.0, 25e3, 90e3)
    demand = np.where(t > 2.0, 15e3, 2e3)

    offered = np.where(regen, np.minimum(np.maximum(braking, 0.0), limit), 0.0)
    request = EngineSpeedRequest(shaft)
    reference = np.full(n, shaft.working_omega)
    for i in range(n):
        command = request.step(float(t[i]), bool(regen[i]), float(limit[i]) / 1000.0)
        if command.mode == OverrideMode.SPEED_CONTROL:
            reference[i] = command.speed_rpm * energy.RAD_PER_RPM
    expected = shaft_response(t, demand, offered, reference, shaft)
    got = shaft_under_strategy(t, demand, braking, regen, limit, shaft)
    for name in ("omega", "fuel_power_w", "regen_power_w", "drag_power_w"):
        assert np.allclose(getattr(got, name), getattr(expected, name), rtol=1e-12, atol=1e-9)
    assert got.omega.max() > shaft.working_omega + 5.0  # the request did raise the speed

    # without the speed request: the same offer at the working speed
    plain = shaft_under_strategy(t, demand, braking, regen, limit, shaft, raise_speed=False)
    expected = shaft_response(t, demand, offered, None, shaft)
    assert np.allclose(plain.regen_power_w, expected.regen_power_w, rtol=1e-12, atol=1e-9)
    # the limit defaults to the braking power itself
    unlimited = shaft_under_strategy(t, demand, braking, regen, shaft=shaft, raise_speed=False)
    offered = np.where(regen, np.maximum(braking, 0.0), 0.0)
    expected = shaft_response(t, demand, offered, None, shaft)
    assert np.allclose(unlimited.regen_power_w, expected.regen_power_w, rtol=1e-12, atol=1e-9)


def test_shaft_under_strategy_reads_regen_given_as_numbers_as_on_off() -> None:
    t = np.arange(0, 3, DT)
    braking = np.full(len(t), 40e3)
    regen = (t > 0.5) & (t < 2.0)
    demand = np.zeros(len(t))
    as_bool = shaft_under_strategy(t, demand, braking, regen)
    for numbers in (regen.astype(np.float64), regen.astype(np.int64).tolist()):
        got = shaft_under_strategy(t, demand, braking, numbers)
        assert np.array_equal(got.omega, as_bool.omega)
        assert np.array_equal(got.regen_power_w, as_bool.regen_power_w)
