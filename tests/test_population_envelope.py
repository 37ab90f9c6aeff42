"""The documented population the shipped guard is fitted on (can_gateway/train/population.py)."""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest

from can_gateway.core.ood import SIDECAR_KEY, InputEnvelope, OodGuard, working_mask
from can_gateway.core.signals import INPUT_SIGNALS
from can_gateway.paths import default_model
from can_gateway.sim.domains import (
    MACHINE_CLASSES,
    PAYLOAD_SHARE,
    PRESSURE_SPREAD,
    RATED_DENSITY,
    SENSOR_SETUPS,
    Domain,
)
from can_gateway.train.leave_out import study_seeds, study_test_runs
from can_gateway.train.population import (
    CONFIRM_STREAM,
    DOCUMENTED_POPULATION_ENVELOPE,
    FIT_STREAM,
    NEAR_SHARE,
    TEST_STREAM,
    PopulationRun,
    as_decoded,
    corner_draws,
    corner_stress_runs,
    fit_runs,
    guard_test_sets,
    population_envelope,
    seeds_of,
    seeds_tests_avoid,
)

SIM = importlib.import_module("can_gateway.sim.simulate")
PRESSURES = [
    INPUT_SIGNALS.index(s)
    for s in ("BucketCylPressureDiff", "DriveCircuitPressureDiff", "BoomCylPressureDiff")
]


def _draw(side: str, machine_class: str = "medium", setup: str = "typical"):
    rng = np.random.default_rng(5)
    with corner_draws(side):
        return SIM.draw_machine(machine_class, rng), SIM.draw_sensors(setup, rng)


@pytest.mark.parametrize("machine_class", list(MACHINE_CLASSES))
def test_the_hi_corner_is_the_top_of_every_documented_range(machine_class) -> None:
    machine, sensors = _draw("hi", machine_class, "poor")
    c = MACHINE_CLASSES[machine_class]
    assert machine.vehicle_mass_kg == pytest.approx(c.mass_t[1] * 1000.0)
    assert machine.nominal_payload_kg == pytest.approx(machine.vehicle_mass_kg * PAYLOAD_SHARE[1])
    # the bucket sized for the lowest rated density: the biggest for that payload
    assert machine.bucket_volume_m3 == pytest.approx(machine.nominal_payload_kg / RATED_DENSITY[0])
    assert machine.dig_pressure_scale == pytest.approx(c.pressure_level * PRESSURE_SPREAD[1])
    poor = SENSOR_SETUPS["poor"].pressure
    channel = sensors.channels["BoomCylPressureDiff"]
    assert (channel.gain, channel.offset) == pytest.approx((poor.gain[1], poor.offset[1]))


def test_the_lo_corner_is_the_bottom_and_near_corners_stay_within_a_tenth() -> None:
    machine, sensors = _draw("lo")
    assert machine.vehicle_mass_kg == pytest.approx(9000.0)
    assert machine.bucket_volume_m3 == pytest.approx(machine.nominal_payload_kg / RATED_DENSITY[1])
    assert sensors.channels["BucketCylPressureDiff"].gain == pytest.approx(0.92)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        with corner_draws("near-hi"):
            near = SIM.draw_machine("medium", rng)
        top = 14000.0 - NEAR_SHARE * 5000.0
        assert top <= near.vehicle_mass_kg <= 14000.0
        with corner_draws("near-lo"):
            near = SIM.draw_machine("medium", rng)
        assert 9000.0 <= near.vehicle_mass_kg <= 9000.0 + NEAR_SHARE * 5000.0


def test_corner_draws_leave_the_simulator_as_it_was() -> None:
    machine, sensors = SIM.draw_machine, SIM.draw_sensors
    with pytest.raises(RuntimeError), corner_draws("hi"):
        assert SIM.draw_machine is not machine
        raise RuntimeError("inside")
    assert (SIM.draw_machine, SIM.draw_sensors) == (machine, sensors)
    with (
        pytest.raises(ValueError, match="^corner side must be one of hi, lo, near-hi, near-lo"),
        corner_draws("top"),
    ):
        pass


def test_fit_and_test_runs_share_no_seed_with_each_other_or_the_study() -> None:
    study = study_seeds()
    fits = fit_runs(study)
    fit_seeds = [r.seed for r in fits]
    assert len(set(fit_seeds)) == len(fit_seeds) == len(fits)
    assert not set(fit_seeds) & study
    sets = guard_test_sets(study | set(fit_seeds), study_test_runs())
    assert study | set(fit_seeds) == seeds_tests_avoid(study)
    test_seeds = {r.seed for _, runs in sets.values() for r in runs if r.kind != "study"}
    assert not test_seeds & (study | set(fit_seeds))
    # the study's own test runs are the study's seeds, nothing else
    assert {r.seed for r in sets["leave-domains-out test runs"][1]} <= study
    # every class x sensors x site has a 'hi' corner in the fit
    corners = {(r.domain.machine_class, r.domain.sensors, r.domain.site) for r in fits if r.corner}
    assert len(corners) == 48 and all(r.corner == "hi" for r in fits if r.kind == "corner")
    assert seeds_of(FIT_STREAM, 3, set()) != seeds_of(TEST_STREAM, 3, set())
    # the confirmation draw shares no seed with the first test draw either
    confirm = guard_test_sets(study | set(fit_seeds), study_test_runs(), CONFIRM_STREAM)
    confirm_seeds = {r.seed for _, runs in confirm.values() for r in runs if r.kind != "study"}
    assert len(confirm_seeds) == len(test_seeds) and not confirm_seeds & (test_seeds | study)


def test_the_stress_runs_take_the_sites_in_turn() -> None:
    runs = corner_stress_runs(seeds_tests_avoid(study_seeds()), study_test_runs(), 12)
    assert len(runs) == 12 and all(r.corner == "hi" for r in runs)
    assert {r.domain.site for r in runs} == {"paved", "gravel", "loose", "soft"}
    assert {r.domain.machine_class for r in runs} == set(MACHINE_CLASSES)


def test_decoded_signals_are_clipped_to_the_dbc_and_rounded_to_its_resolution() -> None:
    x = np.zeros((3, len(INPUT_SIGNALS)))
    x[:, INPUT_SIGNALS.index("BoomCylPressureDiff")] = [512.0, -401.0, 123.456]
    x[:, INPUT_SIGNALS.index("DriveCircuitPressureDiff")] = [600.0, 0.04, -0.06]
    x[:, INPUT_SIGNALS.index("VehicleSpeed")] = [1.234, -60.0, 0.0]
    out = as_decoded(x)
    assert out[:, INPUT_SIGNALS.index("BoomCylPressureDiff")] == pytest.approx(
        [400.0, -400.0, 123.5]
    )
    assert out[:, INPUT_SIGNALS.index("DriveCircuitPressureDiff")] == pytest.approx(
        [500.0, 0.0, -0.1]
    )
    assert out[:, INPUT_SIGNALS.index("VehicleSpeed")] == pytest.approx([1.23, -50.0, 0.0])
    assert x[0, INPUT_SIGNALS.index("BoomCylPressureDiff")] == 512.0  # the input untouched


def test_the_population_envelope_says_how_it_was_fitted() -> None:
    runs = [
        PopulationRun("random", Domain(), 11, cycles=4),
        PopulationRun("corner", Domain(machine_class="large"), 12, "hi", cycles=4),
    ]
    env = population_envelope(runs)
    cfg = DOCUMENTED_POPULATION_ENVELOPE
    assert env["levels"]["tau_s"] == cfg.level_tau_s == 600.0
    assert env["levels"]["prefilter_tau_s"] == cfg.level_prefilter_tau_s == 5.0
    assert (env["levels"]["quantile"], env["levels"]["margin"]) == (1.0, 1.05)
    assert "1 random-domain runs" in env["fitted_on"]["source"]
    assert "1 'hi' corners" in env["fitted_on"]["source"]
    # quantile 1: the limit is the margin over the highest level of the runs
    for name, limit in env["levels"]["limit"].items():
        assert limit == pytest.approx(1.05 * env["levels"]["training"][name], abs=1e-3)


def _shipped_guard() -> InputEnvelope:
    sidecar = json.loads(default_model().with_suffix(".onnx.json").read_text())
    return InputEnvelope.from_dict(sidecar[SIDECAR_KEY])


def test_the_shipped_envelope_is_the_documented_populations() -> None:
    env = _shipped_guard()
    assert env.raw["fitted_on"]["source"].startswith("documented population")
    assert env.level_tau_s == DOCUMENTED_POPULATION_ENVELOPE.level_tau_s
    assert env.level_prefilter_tau_s == DOCUMENTED_POPULATION_ENVELOPE.level_prefilter_tau_s


def _share(env: InputEnvelope, x: np.ndarray, t: np.ndarray) -> float:
    guard = OodGuard(env)
    ood = np.array(
        [guard.step(ti, row).ood for ti, row in zip(t.tolist(), x.tolist(), strict=True)]
    )
    return float(ood[working_mask(x)].mean())


def test_the_shipped_guard_passes_a_hi_corner_machine_and_flags_it_read_3x() -> None:
    """A 14 t machine with series sensors at the top of every documented range (the kind of
    machine the envelope of the 38 training runs called foreign) is inside; x3 it is not."""
    run = PopulationRun(
        "corner",
        Domain(
            machine_class="medium",
            sensors="typical",
            site="gravel",
            drivers=("aggressive", "smooth_fast"),
            variants=("y", "long_carry"),
        ),
        seeds_of(TEST_STREAM, 1, study_seeds())[0],
        "hi",
        cycles=8,
    )
    sim = run.simulate()
    env = _shipped_guard()
    assert _share(env, as_decoded(sim.signals), sim.t) <= 0.005
    x = np.array(sim.signals)
    x[:, PRESSURES] *= 3.0
    assert _share(env, as_decoded(x), sim.t) >= 0.8
