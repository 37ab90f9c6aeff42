"""Energy model: physics that a wrong model would fail (bounds, limits, monotonicity, units)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from can_gateway.core import energy
from can_gateway.core.energy import (
    GRAVITY_MPS2,
    PAPER_MACHINE,
    MachineParams,
    RegenAccount,
    energy_flows,
    recoverable_energy_of_stop,
    regen_power_limit_w,
)

CHAIN = PAPER_MACHINE.regen_chain_efficiency


def test_paper_parameters_and_chain_efficiency() -> None:
    assert PAPER_MACHINE.loaded_mass_kg == 14_000.0
    # 0.98 x 0.8 x 0.8, the paper's chain, both ways.
    assert PAPER_MACHINE.regen_chain_efficiency == pytest.approx(0.6272)
    assert PAPER_MACHINE.drive_efficiency == pytest.approx(0.6272)
    assert energy.FRICTION_CASES == (0.01, 0.05, 0.3)


def test_kinetic_energy_units() -> None:
    # 14 t at 18 km/h (5 m/s): 175 kJ.
    assert energy.kinetic_energy_j(14_000, 18 / 3.6) == pytest.approx(175_000.0)
    # Sign of the velocity does not matter (reversing).
    assert energy.kinetic_energy_j(14_000, -5.0) == pytest.approx(175_000.0)


def test_rolling_resistance_units() -> None:
    # 14 t at f = 0.05: 0.05 * 14000 * 9.81 N.
    assert energy.rolling_resistance_n(14_000, 0.05) == pytest.approx(6867.0)
    with pytest.raises(ValueError):
        energy.rolling_resistance_n(14_000, -0.1)


def test_lift_energy_units() -> None:
    # 4 t raised by 3 m: 117.72 kJ at the cylinder, / 0.8 at the engine shaft.
    assert energy.lift_energy_j(4_000, 3.0) == pytest.approx(117_720.0)
    assert energy.lift_shaft_energy_j(117_720.0) == pytest.approx(147_150.0)
    assert energy.lift_energy_j(4_000, -1.0) == 0.0


@given(
    mass=st.floats(1_000, 30_000),
    speed=st.floats(0.1, 10.0),
    decel=st.floats(0.05, 5.0),
    friction=st.floats(0.0, 0.5),
)
def test_recovered_never_exceeds_kinetic_times_chain(
    mass: float, speed: float, decel: float, friction: float
) -> None:
    stop = recoverable_energy_of_stop(mass, speed, decel, friction)
    assert 0.0 <= stop.recovered_shaft_j <= stop.recoverable_shaft_j + 1e-9
    assert stop.recoverable_shaft_j <= stop.kinetic_j * CHAIN + 1e-6
    # Energy balance of the stop: rolling loss + braking = kinetic energy.
    assert stop.rolling_loss_j + stop.braking_wheel_j == pytest.approx(stop.kinetic_j)


def test_stop_closed_form_matches_textbook() -> None:
    # 14 t, 5 m/s, 1 m/s^2, f = 0.05: braked share 1 - 0.4905 = 0.5095.
    stop = recoverable_energy_of_stop(14_000, 5.0, 1.0, 0.05)
    assert stop.kinetic_j == pytest.approx(175_000)
    assert stop.braking_wheel_j == pytest.approx(175_000 * (1 - 0.05 * GRAVITY_MPS2 / 1.0))
    assert stop.duration_s == pytest.approx(5.0)
    assert stop.recoverable_shaft_j == pytest.approx(stop.braking_wheel_j * 0.6272)


@pytest.mark.parametrize("decel", [0.5, 1.0, 2.0, 2.9])
def test_zero_when_the_machine_stops_by_itself(decel: float) -> None:
    # f = 0.3 decelerates by 2.94 m/s^2 on its own: nothing left to brake.
    stop = recoverable_energy_of_stop(14_000, 4.0, decel, 0.3)
    assert stop.braking_wheel_j == 0.0
    assert stop.recovered_shaft_j == 0.0
    assert regen_power_limit_w(4.0, decel, 14_000, 1e6, friction=0.3) == 0.0


def test_recovery_falls_monotonically_with_friction() -> None:
    frictions = np.linspace(0.0, 0.35, 36)
    recovered = [
        recoverable_energy_of_stop(14_000, 4.0, 1.2, f).recovered_shaft_j for f in frictions
    ]
    assert all(a >= b for a, b in zip(recovered, recovered[1:], strict=False))
    assert recovered[0] > 0 and recovered[-1] == 0.0
    # Frictionless: all of the kinetic energy goes through the chain (lift unbounded).
    assert recovered[0] == pytest.approx(0.5 * 14_000 * 16 * CHAIN)


def test_recovery_bounded_by_what_the_lift_needs() -> None:
    unbounded = recoverable_energy_of_stop(14_000, 5.0, 1.0, 0.01)
    bounded = recoverable_energy_of_stop(14_000, 5.0, 1.0, 0.01, lift_shaft_energy_needed_j=20_000)
    assert unbounded.recovered_shaft_j > 20_000
    assert bounded.recovered_shaft_j == pytest.approx(20_000)
    nothing = recoverable_energy_of_stop(14_000, 5.0, 1.0, 0.01, lift_shaft_energy_needed_j=0.0)
    assert nothing.recovered_shaft_j == 0.0


def test_recovery_bounded_by_lift_pump_rating() -> None:
    small_pump = MachineParams(lift_shaft_power_max_w=10_000)
    stop = recoverable_energy_of_stop(14_000, 5.0, 2.5, 0.01, params=small_pump)
    assert stop.recovered_shaft_j == pytest.approx(10_000 * stop.duration_s)


def test_power_limit_physics() -> None:
    # Now: 14 t, 4 m/s, 1.5 m/s^2 at f = 0.05 -> (1.5 - 0.4905) * 14000 * 4 * 0.6272 W.
    expected = (1.5 - 0.05 * GRAVITY_MPS2) * 14_000 * 4 * CHAIN
    assert regen_power_limit_w(4.0, 1.5, 14_000, 1e7) == pytest.approx(expected)
    # Reversing: same magnitude.
    assert regen_power_limit_w(-4.0, 1.5, 14_000, 1e7) == pytest.approx(expected)
    # More mass or more speed -> more power; capped by the boom pump.
    assert regen_power_limit_w(4.0, 1.5, 20_000, 1e7) > expected
    assert regen_power_limit_w(10.0, 4.0, 30_000, 1e9) == PAPER_MACHINE.lift_shaft_power_max_w


def test_power_limit_shrinks_when_little_lift_is_left() -> None:
    full = regen_power_limit_w(4.0, 1.5, 14_000, 1e7)
    little = regen_power_limit_w(4.0, 1.5, 14_000, 2_000)
    assert 0 < little < full
    # Spread over the rest of the stop, the limit delivers no more than the lift still needs.
    t_stop = 4.0 / 1.5
    assert 0.5 * little * t_stop == pytest.approx(energy.lift_shaft_energy_j(2_000))
    assert regen_power_limit_w(4.0, 1.5, 14_000, 0.0) == 0.0


@pytest.mark.parametrize(
    "args",
    [
        (float("nan"), 1.0, 14_000, 1e5),
        (4.0, float("inf"), 14_000, 1e5),
        (4.0, -1.0, 14_000, 1e5),  # accelerating
        (4.0, 1.0, 0.0, 1e5),
        (4.0, 1.0, 14_000, float("nan")),
    ],
)
def test_power_limit_bad_input_is_zero(args: tuple[float, float, float, float]) -> None:
    assert regen_power_limit_w(*args) == 0.0


def _stop_profile(v0: float = 4.0, decel: float = 1.0, rate_hz: float = 50.0):
    """Cruise 2 s, brake at constant deceleration to a standstill, wait 1 s."""
    t_stop = v0 / decel
    t = np.arange(0.0, 2.0 + t_stop + 1.0, 1.0 / rate_hz)
    v = np.where(t < 2.0, v0, np.clip(v0 - decel * (t - 2.0), 0.0, None))
    return t, v


def test_time_series_stop_matches_closed_form() -> None:
    t, v = _stop_profile()
    lift = np.full_like(t, 1e6)  # a lift that can take everything
    flows = energy_flows(t, v, 14_000.0, lift, friction=0.05)
    stop = recoverable_energy_of_stop(14_000, 4.0, 1.0, 0.05)
    assert flows.braking_wheel_j == pytest.approx(stop.braking_wheel_j, rel=0.02)
    assert flows.recovered_shaft_j == pytest.approx(stop.recoverable_shaft_j, rel=0.02)
    assert flows.recovered_shaft_j <= stop.kinetic_j * CHAIN


def test_time_series_recovery_needs_a_simultaneous_lift() -> None:
    t, v = _stop_profile()
    braking = t >= 2.0
    lift_while_braking = np.where(braking, 40_000.0, 0.0)
    lift_before = np.where(~braking & (t < 2.0), 40_000.0, 0.0)
    with_lift = energy_flows(t, v, 14_000.0, lift_while_braking, friction=0.01)
    wrong_time = energy_flows(t, v, 14_000.0, lift_before, friction=0.01)
    assert with_lift.recovered_shaft_j > 0
    # No accumulator: a lift that happened before the braking takes nothing.
    assert wrong_time.recovered_shaft_j == 0.0
    assert wrong_time.braking_wheel_j == pytest.approx(with_lift.braking_wheel_j)
    # Recovered power never above what the lift draws at that moment.
    assert np.all(with_lift.recovered_shaft_power_w <= with_lift.lift_shaft_power_w + 1e-9)


def test_time_series_monotonic_in_friction_and_zero_at_high_friction() -> None:
    t, v = _stop_profile(decel=1.2)
    lift = np.full_like(t, 50_000.0)
    recovered = [
        energy_flows(t, v, 14_000.0, lift, f).recovered_shaft_j for f in (0.0, 0.01, 0.05, 0.1, 0.3)
    ]
    assert all(a > b for a, b in zip(recovered[:-1], recovered[1:-1], strict=False))
    assert recovered[-1] == 0.0


def test_time_series_regen_enable_mask_and_efficiency_gain() -> None:
    t, v = _stop_profile()
    lift = np.full_like(t, 30_000.0)
    all_on = energy_flows(t, v, 14_000.0, lift, 0.01)
    off = energy_flows(t, v, 14_000.0, lift, 0.01, regen_allowed=np.zeros(len(t), bool))
    assert off.recovered_shaft_j == 0.0
    assert off.gain_pct == 0.0
    assert all_on.efficiency_with_regen > all_on.efficiency_without_regen
    expected = 100 * (all_on.input_without_regen_j / all_on.input_with_regen_j - 1)
    assert all_on.gain_pct == pytest.approx(expected)


def test_time_series_reverse_braking_counts_like_forward() -> None:
    t, v = _stop_profile()
    lift = np.full_like(t, 1e6)
    fwd = energy_flows(t, v, 14_000.0, lift, 0.05)
    rev = energy_flows(t, -v, 14_000.0, lift, 0.05)
    assert rev.recovered_shaft_j == pytest.approx(fwd.recovered_shaft_j)
    assert rev.traction_shaft_j == pytest.approx(fwd.traction_shaft_j)


def test_time_series_rejects_bad_input() -> None:
    t, v = _stop_profile()
    with pytest.raises(ValueError):
        energy_flows(t, v[:-1], 14_000.0, np.zeros_like(t), 0.05)
    bad = v.copy()
    bad[3] = math.nan
    with pytest.raises(ValueError):
        energy_flows(t, bad, 14_000.0, np.zeros_like(t), 0.05)
    with pytest.raises(ValueError):
        energy_flows(t[::-1], v, 14_000.0, np.zeros_like(t), 0.05)


def test_account_integrates_a_regenerating_stop_and_closes_cycles() -> None:
    t, v = _stop_profile(v0=4.0, decel=1.0)
    account = RegenAccount(mass_kg=14_000, friction=0.05)
    closed = []
    for ti, vi in zip(t, v, strict=True):
        out = account.update(float(ti), "travel", regen=bool(ti >= 2.0), speed_mps=float(vi))
        assert out is None
    stop = recoverable_energy_of_stop(14_000, 4.0, 1.0, 0.05)
    assert account.cycle_energy_j == pytest.approx(stop.recoverable_shaft_j, rel=0.03)
    closed.append(account.update(float(t[-1]) + 0.02, "loading", False, 0.0))
    assert closed[0] == pytest.approx(stop.recoverable_shaft_j, rel=0.03)
    assert account.cycle_energy_j == 0.0
    assert list(account.completed_cycles_j) == closed and account.completed_cycles == 1
    # Staying in loading does not close another cycle.
    assert account.update(float(t[-1]) + 0.04, "loading", False, 0.0) is None


def test_account_respects_regen_off_limit_and_gaps() -> None:
    t, v = _stop_profile()
    off = RegenAccount()
    limited = RegenAccount()
    gappy = RegenAccount()
    for i, (ti, vi) in enumerate(zip(t, v, strict=True)):
        off.update(float(ti), "travel", False, float(vi))
        limited.update(float(ti), "travel", True, float(vi), power_limit_w=5_000.0)
        if i % 50 == 0:  # one sample a second: gaps too long to integrate over
            gappy.update(float(ti), "travel", True, float(vi))
    assert off.cycle_energy_j == 0.0
    # 5 kW for the 4 s stop at most.
    assert 0 < limited.cycle_energy_j <= 5_000.0 * 4.0 + 1e-6
    assert gappy.cycle_energy_j == 0.0
    # NaN speed is skipped, not integrated.
    limited.update(float(t[-1]) + 0.02, "travel", True, float("nan"))
    assert math.isfinite(limited.cycle_energy_j)


def test_nominal_lift_energy_is_load_weight_times_height() -> None:
    # (4 t + 1.3 t) x g x 2.6 m.
    assert energy.nominal_lift_energy_j() == pytest.approx(5_300 * GRAVITY_MPS2 * 2.6)
    assert energy.nominal_lift_energy_j(payload_kg=0.0) < energy.nominal_lift_energy_j()


def test_recovered_power_is_the_smaller_flow_where_enabled() -> None:
    braking = np.array([0.0, 10_000.0, 10_000.0, 50_000.0, 50_000.0])
    lift = np.array([20_000.0, 0.0, 20_000.0, 8_000.0, 8_000.0])
    allowed = np.array([True, True, True, True, False])
    p = energy.recovered_power_w(braking, lift, allowed)
    # lift shaft power = lift / 0.8; braking x 0.6272.
    assert p.tolist() == pytest.approx([0.0, 0.0, 6_272.0, 10_000.0, 0.0])


def _cost_fixture() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(0.0, 10.0, 0.02)
    power = np.where((t >= 1.0) & (t < 3.0), 10_000.0, 0.0)  # 20 kJ event
    power = power + np.where((t >= 6.0) & (t < 7.0), 5_000.0, 0.0)  # 5 kJ event
    reference = ((t >= 1.0) & (t < 3.0)) | ((t >= 6.0) & (t < 7.0))
    return t, power, reference


def test_detection_cost_perfect_detector_costs_nothing() -> None:
    t, power, ref = _cost_fixture()
    cost = energy.detection_cost(t, power, power, ref, ref)
    assert cost.reference_j == pytest.approx(25_000, rel=1e-3)
    assert cost.achieved_j == pytest.approx(cost.reference_j)
    assert cost.missed_j == pytest.approx(0.0)
    assert cost.events == 2 and cost.events_undetected == 0 and cost.false_events == 0
    assert cost.mean_delay_s == pytest.approx(0.0)


def test_detection_cost_late_missed_dropout_and_false_events() -> None:
    t, power, ref = _cost_fixture()
    det = (t >= 1.5) & (t < 3.0)  # first event 0.5 s late, second never
    det = det & ~((t >= 2.0) & (t < 2.2))  # a 0.2 s dropout
    det = det | ((t >= 8.0) & (t < 8.5))  # a false event while braking 3 kW
    braking = power + np.where((t >= 8.0) & (t < 9.0), 3_000.0, 0.0)
    cost = energy.detection_cost(t, power, braking, ref, det)
    assert cost.missed_late_j == pytest.approx(5_000, rel=0.01)
    assert cost.missed_dropout_j == pytest.approx(2_000, rel=0.01)
    assert cost.missed_undetected_j == pytest.approx(5_000, rel=0.01)
    assert cost.missed_j == pytest.approx(cost.reference_j - cost.achieved_j + cost.extra_j)
    assert cost.events_undetected == 1
    assert cost.mean_delay_s == pytest.approx(0.5, abs=0.021)
    assert cost.false_events == 1
    assert cost.false_event_s == pytest.approx(0.5, abs=0.021)
    assert cost.false_braking_wheel_j == pytest.approx(1_500, rel=0.05)
    # Worse detection never costs less.
    worse = energy.detection_cost(t, power, braking, ref, det & (t >= 2.5))
    assert worse.missed_j > cost.missed_j


def test_account_without_speed_integrates_the_sent_limit() -> None:
    account = RegenAccount()
    for i in range(101):  # 2 s at 50 Hz, 10 kW allowed for the second half
        t = i * 0.02
        account.update(t, "travel", regen=t > 1.0, power_limit_w=10_000.0)
    assert account.cycle_energy_j == pytest.approx(10_000.0, rel=0.03)
    assert account.total_energy_j == account.cycle_energy_j


def test_account_keeps_only_the_latest_cycles_but_counts_all() -> None:
    """A service runs for months: the per-cycle list must not grow without bound."""
    from can_gateway.core.energy import COMPLETED_CYCLES_KEPT

    account = RegenAccount()
    cycles = COMPLETED_CYCLES_KEPT + 5
    t = 0.0
    for k in range(cycles + 1):  # the first loading opens cycle 1, each later one closes one
        for phase in ("loading", "travel"):
            t += 0.02
            account.update(t, phase, regen=False, speed_mps=0.0)
        account.cycle_energy_j = float(k)  # mark the cycle closed at the next loading
    assert account.completed_cycles == cycles
    assert len(account.completed_cycles_j) == COMPLETED_CYCLES_KEPT
    assert account.completed_cycles_j[-1] == float(cycles - 1)
    assert account.completed_cycles_j[0] == float(cycles - COMPLETED_CYCLES_KEPT)
