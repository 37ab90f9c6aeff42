"""Simulator physics and labels: checks a wrong machine or driver model would fail."""

from __future__ import annotations

import numpy as np
import pytest

from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S, Phase
from can_gateway.sim import DRIVER_PROFILES, MachineParams, SimulationResult, simulate

G = 9.81
DT = SAMPLE_PERIOD_S


@pytest.fixture(scope="module")
def run() -> SimulationResult:
    return simulate(25, seed=11)


def col(result: SimulationResult, name: str) -> np.ndarray:
    return result.signals[:, INPUT_SIGNALS.index(name)]


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2], edges[1::2], strict=True))


def test_api_shapes_types_and_clock(run: SimulationResult) -> None:
    n = len(run.t)
    assert run.signals.shape == (n, 5) and run.signals.dtype == np.float64
    assert run.phase.dtype == np.int8 and run.phase_clean.dtype == np.int8
    assert run.cycle.dtype == np.int32 and run.driver.dtype == np.int8
    np.testing.assert_array_equal(run.t, 1_700_000_000.0 + np.arange(n) * 0.02)
    assert set(np.unique(run.phase_clean)) == {0, 1, 2}
    for key in (
        "velocity_mps",
        "traction_force_n",
        "brake_power_w",
        "payload_kg",
        "boom_lift_power_w",
        "boom_height_m",
        "mass_kg",
    ):
        assert run.state[key].shape == (n,), key
    assert run.state["brake_power_w"].min() >= 0 and run.state["boom_lift_power_w"].min() >= 0
    # every sample belongs to a cycle; cycles are contiguous and in order
    assert [c.index for c in run.cycles_info] == list(range(25))
    assert run.cycles_info[0].start == 0 and run.cycles_info[-1].end == n
    for a, b in zip(run.cycles_info, run.cycles_info[1:], strict=False):
        assert a.end == b.start
    for c in run.cycles_info:
        assert np.all(run.cycle[c.start : c.end] == c.index)
        assert np.all(run.driver[c.start : c.end] == DRIVER_PROFILES.index(c.driver))
    assert len({c.driver for c in run.cycles_info}) >= 3  # drivers=None mixes the profiles


def test_same_seed_same_arrays_other_seed_differs() -> None:
    a, b, c = simulate(3, seed=5), simulate(3, seed=5), simulate(3, seed=6)
    np.testing.assert_array_equal(a.signals, b.signals)
    np.testing.assert_array_equal(a.phase, b.phase)
    assert a.cycles_info == b.cycles_info
    assert len(a.t) != len(c.t) or not np.array_equal(a.signals, c.signals)


def test_signals_are_quantised_to_the_dbc_resolution(run: SimulationResult) -> None:
    for name, step in (
        ("BucketCylPressureDiff", 0.1),
        ("VehicleSpeed", 0.01),
        ("DriveCircuitPressureDiff", 0.1),
        ("BoomCylPressureDiff", 0.1),
    ):
        raw = col(run, name) / step
        assert np.max(np.abs(raw - np.round(raw))) < 1e-6, name
    assert set(np.unique(col(run, "DirectionSelector"))) <= {0.0, 1.0, 2.0}
    assert len(np.unique(col(run, "DirectionSelector"))) == 3


def test_speeds_and_pressures_in_physical_ranges(run: SimulationResult) -> None:
    v_kmh = col(run, "VehicleSpeed")
    assert 6 < v_kmh.max() < 25 and -25 < v_kmh.min() < -5  # a wheel loader in a Y cycle
    assert np.all(np.abs(col(run, "DriveCircuitPressureDiff")) <= 450.5)  # drive relief
    assert np.all(np.abs(col(run, "BoomCylPressureDiff")) <= 300)
    assert np.all(np.abs(col(run, "BucketCylPressureDiff")) <= 320)
    accel = run.state["accel_mps2"]
    assert np.percentile(np.abs(accel), 99.5) < 4.0  # no teleporting
    mass = run.state["mass_kg"]
    assert mass.min() == pytest.approx(10_000) and 13_000 < mass.max() < 15_500  # 10 t + ~4 t
    # traction never exceeds adhesion
    assert np.all(np.abs(run.state["traction_force_n"]) <= 0.7 * mass * G + 1.0)


def test_energy_balance_of_a_deceleration(run: SimulationResult) -> None:
    """Kinetic energy lost = rolling-resistance work + braking energy (no heap, no traction)."""
    s = run.state
    v = s["velocity_mps"]
    braking = (s["brake_power_w"] > 0) & (s["heap_force_n"] == 0)
    checked = 0
    for a, b in runs(braking):
        if b - a < 40 or abs(v[a]) < 1.0 or abs(v[b - 1]) > 0.3 * abs(v[a]):
            continue
        info = run.cycles_info[int(run.cycle[a])]
        m = s["mass_kg"][a]
        assert np.all(s["mass_kg"][a:b] == m)
        kinetic = 0.5 * m * (v[a] ** 2 - v[b - 1] ** 2)
        speed = np.abs(v[a:b])
        rolling = info.rolling_resistance * m * G * np.sum((speed[1:] + speed[:-1]) / 2) * DT
        brake = s["brake_power_w"][a:b]
        braking_energy = np.sum((brake[1:] + brake[:-1]) / 2) * DT
        assert rolling + braking_energy == pytest.approx(kinetic, rel=0.04), (a, b, info.site)
        assert braking_energy > 0.3 * kinetic or info.rolling_resistance > 0.1
        checked += 1
    assert checked >= 20


def test_drive_pressure_sign_follows_the_power_flow(run: SimulationResult) -> None:
    s = run.state
    dp_true = s["drive_pressure_bar"]
    dp = col(run, "DriveCircuitPressureDiff")
    braking = s["brake_power_w"] > 30e3
    motoring = (s["traction_power_w"] > 30e3) & (np.abs(s["accel_mps2"]) > 0.3)
    assert braking.sum() > 500 and motoring.sum() > 500
    assert np.all(dp_true[braking] < 0) and np.all(dp_true[motoring] > 0)
    # the sensor (lag, noise) agrees almost always
    assert np.mean(dp[braking] < 0) > 0.97 and np.mean(dp[motoring] > 0) > 0.97
    # reversing and accelerating is motoring too (the contract's sign is the power flow's)
    reverse_accel = motoring & (s["velocity_mps"] < -0.5)
    assert reverse_accel.sum() > 100 and np.all(dp_true[reverse_accel] > 0)
    # penetration into the heap: far higher than travel (on firm ground; soft ground
    # needs a lot of traction just to roll)
    firm = s["rolling_resistance"] < 0.1
    loading = (run.phase_clean == Phase.LOADING) & (s["heap_force_n"] > 0)
    travel = run.phase_clean == Phase.TRAVEL
    assert np.median(dp[loading & firm]) > 2.5 * np.percentile(np.abs(dp[travel & firm]), 75)
    assert np.median(dp[loading]) > 1.3 * np.percentile(np.abs(dp[travel]), 90)


def test_drive_pressure_from_torque_with_the_efficiencies(run: SimulationResult) -> None:
    """Motoring needs the torque / (eta_motor eta_mech) in pressure, pumping yields torque * eta."""
    p = MachineParams()
    s = run.state
    v = s["velocity_mps"]
    moving = np.abs(v) > 0.2
    torque = s["traction_force_n"] * np.sign(v) * p.wheel_radius_m / p.drive_ratio
    ideal_bar = torque / (p.motor_displacement_m3 / (2 * np.pi)) / 1e5
    eta = p.motor_efficiency * p.mechanical_efficiency
    unclipped = np.abs(s["drive_pressure_bar"]) < p.drive_relief_bar
    motor = moving & unclipped & (ideal_bar > 5)
    pump = moving & unclipped & (ideal_bar < -5)
    np.testing.assert_allclose(s["drive_pressure_bar"][motor], ideal_bar[motor] / eta, rtol=1e-9)
    np.testing.assert_allclose(s["drive_pressure_bar"][pump], ideal_bar[pump] * eta, rtol=1e-9)


def test_boom_pressure_higher_with_payload(run: SimulationResult) -> None:
    s = run.state
    boom = col(run, "BoomCylPressureDiff")
    travel = run.phase_clean == Phase.TRAVEL
    steady = np.abs(np.gradient(s["boom_height_m"], DT)) < 0.01
    mid = (s["boom_height_m"] > 0.5) & (s["boom_height_m"] < 3.0)
    loaded = travel & steady & mid & (s["payload_kg"] > 3000)
    empty = travel & steady & mid & (s["payload_kg"] == 0)
    assert loaded.sum() > 200 and empty.sum() > 200
    assert np.median(boom[loaded]) > np.median(boom[empty]) + 60
    # 4 t of material at the bucket on two 100 mm cylinders: ~100-200 bar
    assert 90 < np.median(boom[loaded]) < 220
    # lifting takes hydraulic power ~ (m g) * lift speed
    lifting = s["boom_lift_power_w"] > 0
    h_dot = np.gradient(s["boom_height_m"], DT)
    assert np.all(h_dot[lifting] > 0)
    lifted = MachineParams().boom_share_kg + MachineParams().bucket_mass_kg + s["payload_kg"]
    fast = lifting & (h_dot > 0.3) & travel
    ratio = s["boom_lift_power_w"][fast] / (lifted[fast] * G * h_dot[fast])
    assert 0.9 < np.median(ratio) < 1.4  # gravity work plus flow losses and acceleration


def test_loading_and_unloading_are_physically_distinct(run: SimulationResult) -> None:
    s = run.state
    bucket = col(run, "BucketCylPressureDiff")
    boom_h = s["boom_height_m"]
    for a, b in runs(run.phase_clean == Phase.LOADING):
        assert boom_h[a] < 0.6 and boom_h[a:b].max() < 1.5  # bucket low, in the heap
        assert np.all(col(run, "DirectionSelector")[a:b] == 1)  # forward
        assert s["heap_force_n"][a:b].max() > 20e3  # penetration
        assert s["payload_kg"][b - 1] > s["payload_kg"][a] + 1000  # material entered
        assert bucket[a:b].max() > 100  # breakout
    for a, b in runs(run.phase_clean == Phase.UNLOADING):
        assert boom_h[a:b].min() > 2.5  # boom high at the truck
        assert np.median(np.abs(s["velocity_mps"][a:b])) < 0.3  # near standstill
        assert s["payload_kg"][a] > 2500 and s["payload_kg"][b - 1] == 0  # material left
        assert bucket[a:b].min() < bucket[a] - 20  # bucket pressure falls while dumping
        assert s["boom_pressure_bar"][b - 1] < s["boom_pressure_bar"][a] - 50  # boom unloaded
        assert np.all(s["heap_force_n"][a:b] == 0)


def test_profiles_differ(run: SimulationResult) -> None:
    fast = simulate(4, seed=3, drivers=["aggressive"])
    slow = simulate(4, seed=3, drivers=["senior"])
    v_fast = np.percentile(np.abs(fast.state["velocity_mps"]), 95)
    v_slow = np.percentile(np.abs(slow.state["velocity_mps"]), 95)
    assert v_fast > 1.2 * v_slow
    assert np.percentile(col(fast, "BucketCylPressureDiff"), 99.5) > np.percentile(
        col(slow, "BucketCylPressureDiff"), 99.5
    )
    assert fast.duration_s < slow.duration_s
    assert {c.driver for c in fast.cycles_info} == {"aggressive"}


def test_options_material_site_geometry() -> None:
    wet = simulate(6, seed=2, material="wet", site="soft", distance_m=15.0, angle_deg=50.0)
    dry = simulate(6, seed=2, material="dry", site="paved", distance_m=15.0, angle_deg=50.0)
    assert all(
        c.material == "wet" and c.site == "soft" and c.rolling_resistance == 0.3
        for c in wet.cycles_info
    )
    assert all(c.distance_m == 15.0 and c.angle_deg == 50.0 for c in wet.cycles_info)
    wet_kg = np.mean([c.payload_kg for c in wet.cycles_info])
    dry_kg = np.mean([c.payload_kg for c in dry.cycles_info])
    assert wet_kg > 1.1 * dry_kg  # denser material, same bucket
    assert 3300 < dry_kg < 4500 and 4000 < wet_kg < 5300  # ~4 t nominal
    far = simulate(6, seed=2, distance_m=30.0, angle_deg=50.0)
    assert far.duration_s > dry.duration_s


def test_pauses_redigs_and_a_cycle_not_beginning_with_loading() -> None:
    result = simulate(60, seed=4)
    assert any(c.pause for c in result.cycles_info) and any(c.redig for c in result.cycles_info)
    redig = next(c for c in result.cycles_info if c.redig)
    loading_runs = runs(result.phase_clean[redig.start : redig.end] == Phase.LOADING)
    assert len(loading_runs) == 2  # dig, short reverse (travel), dig again
    starts_loaded = [simulate(1, seed=s).cycles_info[0].start_loaded for s in range(8)]
    assert any(starts_loaded) and not all(starts_loaded)
    loaded = simulate(1, seed=starts_loaded.index(True))
    first_work = loaded.phase_clean[loaded.phase_clean != Phase.TRAVEL][0]
    assert first_work == Phase.UNLOADING


@pytest.mark.parametrize(
    "bad",
    [
        dict(cycles=0),
        dict(cycles=2.5),
        dict(seed=-1),
        dict(drivers=["nobody"]),
        dict(site="moon"),
        dict(label_noise=float("nan")),
        dict(angle_deg=200.0),
        dict(material="mud"),
        dict(label_noise=1.5),
        dict(distance_m=1.0),
    ],
)
def test_bad_arguments_raise_one_clear_value_error(bad: dict) -> None:
    args = {"cycles": 2, "seed": 0, **bad}
    with pytest.raises(ValueError):
        simulate(args.pop("cycles"), args.pop("seed"), **args)


def test_slice_keeps_arrays_and_cycles_aligned(run: SimulationResult) -> None:
    c = run.cycles_info[3]
    part = run.slice(c.start + 10, c.end + 10)
    assert len(part.t) == c.end - c.start
    assert part.t[0] == run.t[c.start + 10]
    assert [i.index for i in part.cycles_info] == [3, 4]
    assert part.cycles_info[0].start == 0 and part.cycles_info[-1].end == len(part.t)
    np.testing.assert_array_equal(
        part.state["velocity_mps"], run.state["velocity_mps"][c.start + 10 : c.end + 10]
    )


def test_label_boundaries_are_where_the_docstring_says(run: SimulationResult) -> None:
    """driver.py: loading = push into the heap .. selector leaves forward; unloading = dump tilt .. end of roll-back."""
    s = run.state
    selector = s["selector"]
    angle = s["bucket_angle_deg"]
    for a, b in runs(run.phase_clean == Phase.LOADING):
        assert s["heap_force_n"][a] > 0 and s["heap_force_n"][a - 1] == 0  # touches the heap
        assert selector[b - 1] == 1 and selector[b] != 1  # the driver leaves forward to back out
        assert abs(s["velocity_mps"][b - 1]) < 0.01  # at rest when the loading ends
    for a, b in runs(run.phase_clean == Phase.UNLOADING):
        assert angle[a] < angle[a - 1] and angle[a - 1] == angle[a - 2]  # the dump tilt starts
        assert angle[b - 1] > angle[b - 2] and np.isclose(angle[b], angle[b - 1])  # roll-back done
        assert angle[a:b].min() < -30  # tipped out
