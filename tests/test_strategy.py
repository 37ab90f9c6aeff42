"""Example tests of the regeneration strategy: scripted cycles, no bus, no clock."""

from __future__ import annotations

import math

import pytest

from can_gateway.core.contracts import FaultCode
from can_gateway.core.signals import SAMPLE_PERIOD_S, Direction, Phase
from can_gateway.core.strategy import (
    COMFORT_REASONS,
    LOADED_MASS_KG,
    REGEN_CHAIN_EFFICIENCY,
    SAFETY_REASONS,
    PowerEstimator,
    RegenCommand,
    RegenReason,
    RegenStrategy,
    StrategyConfig,
    kinetic_power_limit_kw,
)
from can_gateway.core.supervisor import SupervisedPhase

DT = SAMPLE_PERIOD_S
T, L, U, X = Phase.TRAVEL, Phase.LOADING, Phase.UNLOADING, Phase.UNKNOWN
FWD, REV, NEU = Direction.FORWARD, Direction.REVERSE, Direction.NEUTRAL

# These examples script the first strategy's scope ("loaded_forward"); the default scope,
# "travel_braking", is tests/test_strategy_scope.py's.
FIRST = StrategyConfig(scope="loaded_forward")

# A loaded machine braking towards the truck: every condition for regeneration holds.
BRAKING = {"speed_kmh": 10.0, "accel_mps2": -1.0, "boom_dp_bar": 150.0, "direction": FWD}


class Drive:
    """Feeds a strategy sample by sample, with `changed` derived from the phase sequence."""

    def __init__(self, strategy: RegenStrategy | None = None) -> None:
        self.strategy = strategy or RegenStrategy(FIRST)
        self.t = 0.0
        self.phase = X

    def step(
        self,
        phase: Phase = T,
        confidence: float = 0.95,
        fault: FaultCode | None = None,
        inputs_valid: bool = True,
        dt: float = DT,
        **vehicle: float,
    ) -> RegenCommand:
        values = {**BRAKING, **vehicle}
        sup = SupervisedPhase(
            t=self.t,
            phase=phase,
            raw_phase=phase,
            confidence=confidence if phase != X else 0.0,
            fault=fault if phase != X or fault is not None else FaultCode.LOW_CONFIDENCE,
            changed=phase != self.phase,
        )
        self.phase = phase
        cmd = self.strategy.step(
            self.t,
            sup,
            values["speed_kmh"],
            values["accel_mps2"],
            values["boom_dp_bar"],
            int(values["direction"]),
            inputs_valid,
        )
        self.t += dt
        return cmd

    def steps(self, n: int, **kwargs: object) -> list[RegenCommand]:
        return [self.step(**kwargs) for _ in range(n)]  # type: ignore[arg-type]


def after_loading() -> Drive:
    """Loading for 2 s, then the first travel sample (phase changed: off)."""
    d = Drive()
    d.steps(100, phase=L, speed_kmh=0.0)
    cmd = d.step(phase=T)
    assert (cmd.enable, cmd.reason) == (False, RegenReason.PHASE_CHANGED)
    return d


def regenerating() -> Drive:
    d = after_loading()
    cmd = d.step()
    assert cmd.enable and cmd.reason == RegenReason.REGENERATING
    return d


def test_regenerates_braking_forward_after_loading_with_a_loaded_bucket() -> None:
    d = after_loading()
    cmds = d.steps(50)
    assert all(c.enable and c.reason == "regenerating" for c in cmds)
    # Default (core.energy): P = 0.8 * 0.8 * 0.98 * 14 t * (10 / 3.6) m/s * (1 - 0.05 g) m/s^2,
    # the deceleration beyond what rolling resistance on gravel does by itself.
    expected_kw = 0.6272 * 14_000 * (10 / 3.6) * (1.0 - 0.05 * 9.81) / 1000
    assert cmds[0].power_limit_kw == pytest.approx(expected_kw)
    assert expected_kw == pytest.approx(12.43, abs=0.01)
    # The kinetic upper estimate: all of the deceleration, P = 0.6272 * 14 t * v * a.
    assert kinetic_power_limit_kw(10.0, -1.0) == pytest.approx(24.39, abs=0.01)


def test_power_limit_is_clipped_and_zero_when_off() -> None:
    d = regenerating()
    cmd = d.step(speed_kmh=30.0, accel_mps2=-5.0)  # 0.627 * 14 t * 8.3 * 5 = 366 kW
    assert cmd.enable and cmd.power_limit_kw == StrategyConfig().max_regen_power_kw
    cmd = d.step(speed_kmh=-4.0)
    assert not cmd.enable and cmd.power_limit_kw == 0.0
    assert kinetic_power_limit_kw(10.0, 0.5) == 0.0  # accelerating: nothing to recover
    assert pytest.approx(0.6272) == REGEN_CHAIN_EFFICIENCY


def test_no_regeneration_after_unloading_or_a_broken_cycle() -> None:
    d = Drive()
    d.steps(100, phase=U, speed_kmh=0.0)
    cmds = d.steps(50, phase=T)
    assert not any(c.enable for c in cmds)
    assert cmds[-1].reason == RegenReason.NOT_AFTER_LOADING
    # Loading -> UNKNOWN for min_work_phase_s -> travel: no longer known to be loaded.
    n_work = round(StrategyConfig().min_work_phase_s / DT)
    d = Drive()
    d.steps(100, phase=L, speed_kmh=0.0)
    d.steps(n_work + 1, phase=X)
    cmds = d.steps(50, phase=T)
    assert not any(c.enable for c in cmds)
    assert cmds[-1].reason == RegenReason.NOT_AFTER_LOADING
    # A loading too short to count does not start a loaded travel either.
    d = Drive()
    d.steps(100, phase=U, speed_kmh=0.0)
    d.steps(n_work - 1, phase=L, speed_kmh=0.0)
    cmds = d.steps(50, phase=T)
    assert not any(c.enable for c in cmds)


@pytest.mark.parametrize("excursion", [X, U, L])
def test_a_short_excursion_does_not_end_the_loaded_travel(excursion: Phase) -> None:
    n_work = round(StrategyConfig().min_work_phase_s / DT)
    d = regenerating()
    cmds = d.steps(n_work - 1, phase=excursion)  # e.g. a false unloading, a brief fault
    assert not any(c.enable for c in cmds)  # off at once while it lasts
    cmds = d.steps(50)
    assert cmds[0].reason == RegenReason.PHASE_CHANGED
    assert cmds[-1].enable  # back on after the toggle interval
    # The same excursion lasting min_work_phase_s does end it (or, for loading, restarts it).
    d = regenerating()
    d.steps(n_work + 1, phase=excursion, speed_kmh=0.0)
    cmds = d.steps(50)
    assert cmds[-1].enable == (excursion == L)


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"inputs_valid": False}, RegenReason.INPUTS_INVALID),
        ({"speed_kmh": math.nan}, RegenReason.INPUTS_INVALID),
        ({"accel_mps2": math.inf}, RegenReason.INPUTS_INVALID),
        ({"boom_dp_bar": math.nan}, RegenReason.INPUTS_INVALID),
        ({"phase": X}, RegenReason.PHASE_UNKNOWN),
        ({"phase": L}, RegenReason.PHASE_CHANGED),
        ({"fault": FaultCode.LOW_CONFIDENCE}, RegenReason.PHASE_FAULT),
        ({"confidence": 0.5}, RegenReason.LOW_CONFIDENCE),
        ({"direction": REV}, RegenReason.REVERSING),
        ({"speed_kmh": -3.0}, RegenReason.REVERSING),
        ({"direction": NEU}, RegenReason.NOT_FORWARD),
        ({"direction": Direction.NOT_AVAILABLE}, RegenReason.NOT_FORWARD),
        ({"speed_kmh": 2.0}, RegenReason.STANDING),
        ({"speed_kmh": 0.0}, RegenReason.STANDING),
    ],
)
def test_safety_off_is_immediate_even_right_after_switching_on(
    kwargs: dict[str, object], reason: RegenReason
) -> None:
    d = regenerating()  # switched on one sample ago: well inside the toggle interval
    cmd = d.step(**kwargs)  # type: ignore[arg-type]
    assert (cmd.enable, cmd.power_limit_kw, cmd.reason) == (False, 0.0, reason)
    assert reason in SAFETY_REASONS


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"accel_mps2": 0.2}, RegenReason.NOT_DECELERATING),
        ({"accel_mps2": -0.29}, RegenReason.NOT_DECELERATING),
        ({"boom_dp_bar": 40.0}, RegenReason.BUCKET_EMPTY),
    ],
)
def test_comfort_off_waits_for_the_toggle_interval(
    kwargs: dict[str, object], reason: RegenReason
) -> None:
    cfg = FIRST
    d = regenerating()
    on_t = d.t - DT
    cmds = d.steps(60, **kwargs)
    held = [c for c in cmds if c.enable]
    assert all(c.reason == RegenReason.HELD_ON for c in held)
    off = cmds[len(held)]
    assert (off.enable, off.reason) == (False, reason) and reason in COMFORT_REASONS
    # Held for exactly the interval: off on the first sample at least min_toggle_interval_s later.
    off_t = on_t + (len(held) + 1) * DT
    assert off_t - on_t >= cfg.min_toggle_interval_s - 1e-9
    assert off_t - on_t < cfg.min_toggle_interval_s + DT
    assert not any(c.enable for c in cmds[len(held) :])


def test_switching_back_on_waits_for_the_toggle_interval() -> None:
    cfg = FIRST
    d = regenerating()
    while d.step(accel_mps2=0.0).enable:  # held on, then off after the interval
        pass
    off_t = d.t - DT
    cmds = d.steps(40)  # braking again at once
    first_on = next(i for i, c in enumerate(cmds) if c.enable)
    assert all(c.reason == RegenReason.HELD_OFF for c in cmds[:first_on])
    on_t = off_t + (first_on + 1) * DT
    assert on_t - off_t >= cfg.min_toggle_interval_s - 1e-9
    assert all(c.enable for c in cmds[first_on:])


def test_chattering_deceleration_toggles_at_most_once_per_interval() -> None:
    cfg = FIRST
    d = regenerating()
    toggles = []
    enabled = True
    for i in range(500):  # deceleration crossing the threshold every sample for 10 s
        cmd = d.step(accel_mps2=-1.0 if i % 2 else 0.0)
        if cmd.enable != enabled:
            toggles.append(d.t - DT)
            enabled = cmd.enable
    gaps = [b - a for a, b in zip(toggles, toggles[1:], strict=False)]
    assert toggles and min(gaps) >= cfg.min_toggle_interval_s - 1e-9
    assert len(toggles) <= 10 / cfg.min_toggle_interval_s + 1


def test_time_going_backwards_is_off_and_restarts_the_interval() -> None:
    d = regenerating()
    d.t -= 10.0
    cmd = d.step()
    assert (cmd.enable, cmd.reason) == (False, RegenReason.TIME_FAULT)
    cmds = d.steps(40)  # the new clock is accepted; switching on waits a fresh interval
    first_on = next(i for i, c in enumerate(cmds) if c.enable)
    assert first_on * DT >= StrategyConfig().min_toggle_interval_s - 1e-9
    for bad_t in (math.nan, math.inf):
        d.t = bad_t
        cmd = d.step()
        assert (cmd.enable, cmd.reason) == (False, RegenReason.TIME_FAULT)


def constant(value: float) -> PowerEstimator:
    return lambda speed_kmh, accel_mps2: value


def test_power_estimator_is_pluggable_and_sanitised() -> None:
    def estimate(speed_kmh: float, accel_mps2: float) -> float:
        return speed_kmh * 2.0

    d = Drive(RegenStrategy(FIRST, power_estimator=estimate))
    d.steps(100, phase=L, speed_kmh=0.0)
    d.step(phase=T)
    assert d.step(speed_kmh=12.0).power_limit_kw == 24.0
    for bad, expected in ((math.nan, 0.0), (-5.0, 0.0), (1e9, 80.0)):
        d = Drive(RegenStrategy(FIRST, power_estimator=constant(bad)))
        d.steps(100, phase=L, speed_kmh=0.0)
        d.step(phase=T)
        cmd = d.step()
        assert cmd.enable and cmd.power_limit_kw == expected

    def broken(speed_kmh: float, accel_mps2: float) -> float:
        raise ZeroDivisionError

    d = Drive(RegenStrategy(FIRST, power_estimator=broken))
    d.steps(100, phase=L, speed_kmh=0.0)
    d.step(phase=T)
    assert d.step().power_limit_kw == 0.0


def test_reset_forgets_the_cycle() -> None:
    d = regenerating()
    d.strategy.reset()
    cmd = d.step()
    assert (cmd.enable, cmd.reason) == (False, RegenReason.NOT_AFTER_LOADING)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"min_speed_kmh": -1.0},
        {"min_confidence": 1.5},
        {"min_toggle_interval_s": math.nan},
        {"max_regen_power_kw": -1.0},
        {"loaded_mass_kg": 0.0},
        {"chain_efficiency": 2.0},
        {"loaded_boom_dp_bar": math.inf},
    ],
)
def test_bad_config_is_one_clear_error(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="StrategyConfig: "):
        StrategyConfig(**kwargs)


# -- Tests added for coverage and mutation testing of the safety core.


@pytest.mark.parametrize("bad", [None, "10"])
def test_a_value_that_is_not_a_number_is_invalid_inputs_not_a_crash(bad) -> None:
    drive = regenerating()
    cmd = drive.step(speed_kmh=bad)  # type: ignore[arg-type]
    assert not cmd.enable and cmd.reason == RegenReason.INPUTS_INVALID
    cmd = drive.strategy.step(bad, drive_phase(), 10.0, -1.0, 150.0, int(FWD), True)  # type: ignore[arg-type]
    assert not cmd.enable and cmd.reason == RegenReason.TIME_FAULT


def drive_phase() -> SupervisedPhase:
    return SupervisedPhase(t=0.0, phase=T, raw_phase=T, confidence=0.95, fault=None, changed=False)


def test_the_energy_power_limit_is_core_energys_in_kw() -> None:
    from can_gateway.core import energy
    from can_gateway.core.strategy import KMH_PER_MPS, LOADED_MASS_KG, energy_power_limit_kw

    for v, a in [(10.0, -1.0), (20.0, -0.3), (5.0, 0.5)]:
        expected = (
            energy.regen_power_limit_w(
                v / KMH_PER_MPS, -a, LOADED_MASS_KG, energy.nominal_lift_energy_j()
            )
            / 1000.0
        )
        assert energy_power_limit_kw(v, a) == expected
    assert energy_power_limit_kw(10.0, -1.0) > 0.0
    assert energy_power_limit_kw(10.0, -1.0, 5000.0) < energy_power_limit_kw(10.0, -1.0)


# -- The documented limits at their boundaries, the toggle clock after a time fault, the
# -- empty-bucket scaling at its threshold, and the engine speed request's own rules.


@pytest.mark.parametrize(
    "kwargs",
    [
        {"min_speed_kmh": 0.0},
        {"decel_threshold_mps2": 0.0},
        {"min_confidence": 0.0},
        {"min_confidence": 1.0},
        {"min_toggle_interval_s": 0.0},
        {"min_work_phase_s": 0.0},
        {"min_work_phase_s": 0.5},
        {"min_speed_kmh": 0.5},
        {"max_regen_power_kw": 0.0},
        {"max_regen_power_kw": 0.5},
        {"loaded_mass_kg": 0.5, "empty_mass_kg": 0.5},
        {"chain_efficiency": 0.0},
        {"chain_efficiency": 1.0},
        {"empty_mass_kg": LOADED_MASS_KG},  # at most the loaded machine
        {"empty_mass_kg": 0.5},
    ],
)
def test_config_values_on_their_limits_are_accepted(kwargs: dict[str, float]) -> None:
    config = StrategyConfig(**kwargs)
    for name, value in kwargs.items():
        assert getattr(config, name) == value


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"empty_mass_kg": 0.0}, "empty_mass_kg=0.0 is out of range"),
        ({"empty_mass_kg": LOADED_MASS_KG + 1.0}, "empty_mass_kg=14001.0 is out of range"),
        ({"loaded_mass_kg": 0.0}, "loaded_mass_kg=0.0 is out of range"),
        ({"decel_threshold_mps2": -0.1}, "decel_threshold_mps2=-0.1 is out of range"),
        ({"min_work_phase_s": -0.1}, "min_work_phase_s=-0.1 is out of range"),
        ({"loaded_boom_dp_bar": math.nan}, "loaded_boom_dp_bar must be finite"),
        ({"scope": "all"}, "scope='all' is not one of loaded_forward, travel_braking"),
    ],
)
def test_a_config_value_off_its_limits_is_refused_saying_which(kwargs, message) -> None:
    with pytest.raises(ValueError, match=f"^StrategyConfig: {message}$"):
        StrategyConfig(**kwargs)


@pytest.mark.parametrize(
    ("speed", "accel", "direction", "braking"),
    [
        (0.8, -1.0, FWD, True),  # |v| falls
        (0.8, 1.0, FWD, False),
        (-0.8, 1.0, REV, True),  # the bus speed is negative in reverse: |v| falls
        (-0.8, -1.0, REV, False),
    ],
)
def test_slow_braking_just_above_a_low_speed_limit_is_braking(
    speed, accel, direction, braking
) -> None:
    """At 0.8 km/h, with the limit at 0.5 km/h: braking is |v| falling, either way."""
    drive = Drive(RegenStrategy(StrategyConfig(min_speed_kmh=0.5)))
    drive.steps(60, phase=L)
    out = drive.steps(40, speed_kmh=speed, accel_mps2=accel, direction=direction)
    expected = RegenReason.REGENERATING if braking else RegenReason.NOT_DECELERATING
    assert (out[-1].enable, out[-1].reason) == (braking, expected)


def test_a_boom_pressure_at_the_loaded_threshold_asks_for_the_loaded_machines_power() -> None:
    cfg = StrategyConfig()  # travel_braking: the estimate scales with the mass when empty
    loaded = settled_power(cfg, cfg.loaded_boom_dp_bar)
    below = settled_power(cfg, cfg.loaded_boom_dp_bar - 0.1)
    assert below == pytest.approx(loaded * cfg.empty_mass_kg / cfg.loaded_mass_kg, abs=1e-9)
    assert loaded > below > 0.0


def settled_power(cfg: StrategyConfig, boom: float) -> float:
    """The power asked for, braking steadily after a loading with `boom` bar on the boom."""
    drive = Drive(RegenStrategy(cfg))
    drive.steps(60, phase=L)
    cmd = drive.steps(40, boom_dp_bar=boom)[-1]
    assert cmd.enable
    return cmd.power_limit_kw


def test_after_a_time_fault_the_toggle_interval_runs_from_the_first_good_sample() -> None:
    cfg = StrategyConfig()
    strategy = RegenStrategy(cfg)
    sup = SupervisedPhase(t=0.0, phase=T, raw_phase=T, confidence=0.95, fault=None, changed=False)
    braking = (10.0, -1.0, 150.0, int(FWD))
    assert strategy.step(10.0, sup, *braking, True).enable
    assert strategy.step(5.0, sup, *braking, True).reason == RegenReason.TIME_FAULT
    assert strategy.enabled is False
    # the first good sample (5.02) starts the interval; an off sample after it changes nothing
    first = strategy.step(5.02, sup, *braking, True)
    assert (first.enable, first.reason) == (False, RegenReason.HELD_OFF)
    assert strategy.step(5.04, sup, *braking, False).reason == RegenReason.INPUTS_INVALID
    held = strategy.step(5.5, sup, *braking, True)
    assert (held.enable, held.reason) == (False, RegenReason.HELD_OFF)
    on = strategy.step(5.52, sup, *braking, True)
    assert (on.enable, on.reason) == (True, RegenReason.REGENERATING)


def test_after_a_time_fault_the_new_clock_is_the_one_checked() -> None:
    strategy = RegenStrategy(StrategyConfig())
    sup = SupervisedPhase(t=0.0, phase=T, raw_phase=T, confidence=0.95, fault=None, changed=False)
    braking = (10.0, -1.0, 150.0, int(FWD))
    strategy.step(10.0, sup, *braking, True)
    assert strategy.step(5.0, sup, *braking, True).reason == RegenReason.TIME_FAULT
    # back again on the new clock: a fault too, not a fresh start
    assert strategy.step(3.0, sup, *braking, True).reason == RegenReason.TIME_FAULT
    assert strategy.step(3.02, sup, *braking, True).reason == RegenReason.HELD_OFF


def test_a_toggle_exactly_one_interval_after_the_last_is_allowed() -> None:
    cfg = StrategyConfig()  # 0.5 s
    strategy = RegenStrategy(cfg)
    sup = SupervisedPhase(t=0.0, phase=T, raw_phase=T, confidence=0.95, fault=None, changed=False)
    assert strategy.step(1.0, sup, 10.0, -1.0, 150.0, int(FWD), True).enable  # on at 1.0
    held = strategy.step(1.25, sup, 10.0, 0.0, 150.0, int(FWD), True)  # comfort off: held
    assert (held.enable, held.reason) == (True, RegenReason.HELD_ON)
    off = strategy.step(1.5, sup, 10.0, 0.0, 150.0, int(FWD), True)
    assert (off.enable, off.reason) == (False, RegenReason.NOT_DECELERATING)


def test_the_default_power_limit_is_the_shaft_estimate_for_the_configured_mass() -> None:
    from can_gateway.core.strategy import shaft_power_limit_kw

    cfg = StrategyConfig(loaded_mass_kg=20_000.0, empty_mass_kg=12_000.0)
    power = settled_power(cfg, 150.0)  # braking at 10 km/h, -1 m/s^2, loaded
    assert power == pytest.approx(shaft_power_limit_kw(10.0, -1.0, 20_000.0), rel=1e-12)
    assert power > settled_power(StrategyConfig(), 150.0)


def test_a_boom_pressure_at_the_threshold_is_a_loaded_bucket_in_the_first_scope() -> None:
    d = after_loading()
    cmd = d.steps(30, boom_dp_bar=FIRST.loaded_boom_dp_bar)[-1]
    assert (cmd.enable, cmd.reason) == (True, RegenReason.REGENERATING)
    d = after_loading()
    cmd = d.steps(30, boom_dp_bar=FIRST.loaded_boom_dp_bar - 0.01)[-1]
    assert (cmd.enable, cmd.reason) == (False, RegenReason.BUCKET_EMPTY)


@pytest.mark.parametrize(("samples", "counts"), [(51, True), (50, False)])
def test_a_work_phase_of_exactly_min_work_phase_s_counts(samples: int, counts: bool) -> None:
    """Loading from t = 0 to t = 1.0 s (51 samples) lasted min_work_phase_s: it counts."""
    strategy = RegenStrategy(FIRST)

    def sup(phase: Phase, changed: bool) -> SupervisedPhase:
        return SupervisedPhase(0.0, phase, phase, 0.95, None, changed)

    for k in range(samples):
        strategy.step(k * DT, sup(L, k == 0), 0.0, 0.0, 150.0, int(FWD), True)
    k = samples
    strategy.step(k * DT, sup(T, True), 10.0, -1.0, 150.0, int(FWD), True)
    cmd = strategy.step((k + 1) * DT, sup(T, False), 10.0, -1.0, 150.0, int(FWD), True)
    expected = RegenReason.REGENERATING if counts else RegenReason.NOT_AFTER_LOADING
    assert (cmd.enable, cmd.reason) == (counts, expected)
