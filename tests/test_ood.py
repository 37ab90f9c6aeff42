"""The input envelope and its guard (can_gateway.core.ood): fit, sidecar form, streaming verdicts."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_gateway.core.ood import (
    ENVELOPE_FORMAT,
    PRESSURE_SIGNALS,
    RANGE_SIGNALS,
    REFERENCE_QUANTILES,
    EnvelopeConfig,
    InputEnvelope,
    OodGuard,
    OodState,
    WorkingDefinition,
    fit_envelope,
    working_mask,
)
from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S
from can_gateway.sim import simulate

P = SAMPLE_PERIOD_S
PRESSURES = [INPUT_SIGNALS.index(n) for n in PRESSURE_SIGNALS]
DBC_LIMITS = np.array([400.0, 50.0, 3.0, 500.0, 400.0])  # what the bus can carry


@pytest.fixture(scope="module")
def envelope() -> InputEnvelope:
    train = simulate(12, 31)
    return InputEnvelope.from_dict(fit_envelope(train.signals, t=train.t, source="test"))


@pytest.fixture(scope="module")
def other_machine():
    """Another seed of the simulator: the machine the envelope was fitted on, other cycles."""
    return simulate(10, 32)


def scaled(signals: np.ndarray, gain: float = 1.0, offset: float = 0.0) -> np.ndarray:
    out = signals.copy()
    out[:, PRESSURES] = out[:, PRESSURES] * gain + offset
    return np.clip(out, -DBC_LIMITS, DBC_LIMITS)


def flags(envelope: InputEnvelope, t: np.ndarray, signals: np.ndarray) -> np.ndarray:
    guard = OodGuard(envelope)
    return np.array(
        [guard.step(float(ti), row.tolist()).ood for ti, row in zip(t, signals, strict=True)]
    )


def test_the_fitted_envelope_has_the_documented_layout(envelope) -> None:
    raw = envelope.raw
    assert raw["format"] == ENVELOPE_FORMAT
    assert set(raw["ranges"]) == {*PRESSURE_SIGNALS, "VehicleSpeed"}
    assert set(raw["levels"]["limit"]) == set(PRESSURE_SIGNALS)
    for name in PRESSURE_SIGNALS:
        assert raw["levels"]["limit"][name] == pytest.approx(
            raw["levels"]["margin"] * raw["levels"]["training"][name], rel=1e-3
        )
    assert "DirectionSelector" not in raw["reference"]["signals"]
    ref = raw["reference"]["signals"]["BoomCylPressureDiff"]
    assert ref == sorted(ref) and len(ref) == len(raw["reference"]["quantiles"])
    # JSON-able as stored, and parsed back to the same envelope
    assert InputEnvelope.from_dict(copy.deepcopy(raw)).level_limits == envelope.level_limits


@pytest.mark.parametrize(
    ("gain", "offset"), [(1.0, 0.0), (1.3, 0.0), (0.8, 0.0), (1.0, 5.0), (1.0, -5.0)]
)
def test_machines_inside_the_envelope_are_not_flagged(
    envelope, other_machine, gain, offset
) -> None:
    sig = scaled(other_machine.signals, gain, offset)
    assert flags(envelope, other_machine.t, sig).mean() < 0.01


def test_pressures_3x_are_flagged_on_most_working_samples(envelope, other_machine) -> None:
    working = working_mask(other_machine.signals)
    flagged = flags(envelope, other_machine.t, scaled(other_machine.signals, 3.0))
    assert flagged[working].mean() >= 0.8


def test_working_time_does_not_depend_on_the_pressure_scale(other_machine) -> None:
    base = working_mask(other_machine.signals)
    assert 0.5 < base.mean() < 1.0  # pauses and parked stretches are not working time
    # 3x (and clipped at the DBC range): the same samples, up to the clipping's edges
    assert np.mean(working_mask(scaled(other_machine.signals, 3.0)) == base) > 0.99


def test_fit_needs_enough_data() -> None:
    with pytest.raises(ValueError, match="at least 1000"):
        fit_envelope(np.zeros((500, 5)))


@pytest.mark.parametrize(
    "damage",
    [
        lambda d: d.pop("levels"),
        lambda d: d.update(format="other/9"),
        lambda d: d["ranges"].update(BoomCylPressureDiff=[10.0, -10.0]),
        lambda d: d["levels"]["limit"].update(BoomCylPressureDiff=-1.0),
        lambda d: d["reference"]["signals"].update(BoomCylPressureDiff=[1.0]),
    ],
)
def test_a_malformed_envelope_is_refused_in_one_line(envelope, damage) -> None:
    raw = copy.deepcopy(envelope.raw)
    damage(raw)
    with pytest.raises(ValueError, match="input_envelope") as info:
        InputEnvelope.from_dict(raw)
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------------- properties
def _inside(envelope: InputEnvelope) -> st.SearchStrategy[list[float]]:
    """One sample whose every value is within its range and every |pressure| within its level limit."""
    columns = []
    for name in INPUT_SIGNALS:
        if name == "DirectionSelector":
            columns.append(st.sampled_from([0.0, 1.0, 2.0]))
            continue
        lo, hi = envelope.ranges[name]
        if name in envelope.level_limits:
            limit = envelope.level_limits[name]
            lo, hi = max(lo, -limit), min(hi, limit)
        columns.append(st.floats(lo, hi, allow_nan=False))
    return st.tuples(*columns).map(list)


ENV = None


def _env() -> InputEnvelope:
    global ENV
    if ENV is None:
        train = simulate(6, 41)
        ENV = InputEnvelope.from_dict(fit_envelope(train.signals, t=train.t))
    return ENV


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_property_no_flag_inside_the_envelope(data) -> None:
    env = _env()
    samples = data.draw(st.lists(_inside(env), min_size=1, max_size=300))
    guard = OodGuard(env)
    assert not any(guard.step(k * P, s).ood for k, s in enumerate(samples))


@settings(max_examples=60, deadline=None)
@given(
    st.data(),
    st.sampled_from(PRESSURE_SIGNALS),
    st.floats(1.05, 5.0),
    st.integers(0, 200),
)
def test_property_a_pressure_beyond_its_limit_is_flagged(data, name, factor, lead) -> None:
    env = _env()
    before = data.draw(st.lists(_inside(env), min_size=lead, max_size=lead))
    guard = OodGuard(env)
    for k, s in enumerate(before):
        guard.step(k * P, s)
    sample = data.draw(_inside(env))
    sample[INPUT_SIGNALS.index(name)] = factor * env.level_limits[name]
    # the 0.2 s low-pass settles within 2 s; then enter_s of evidence
    states = [guard.step((lead + k) * P, sample) for k in range(150)]
    assert states[-1].ood and states[-1].signal is not None


@settings(max_examples=60, deadline=None)
@given(st.data(), st.integers(1, 4))
def test_property_hysteresis_no_flicker(data, spike_samples) -> None:
    env = _env()
    drawn = data.draw(st.lists(_inside(env), min_size=1, max_size=40))
    inside = [drawn[k % len(drawn)] for k in range(300 + round(env.exit_s / P))]
    name = "BoomCylPressureDiff"
    lo, hi = env.ranges[name]
    guard = OodGuard(env)
    # a spike shorter than enter_s (below the range, so the level does not keep it) never flags
    states = []
    for k, s in enumerate(inside[:200]):
        row = list(s)
        if 50 <= k < 50 + spike_samples:
            row[INPUT_SIGNALS.index(name)] = lo - 10.0
        states.append(guard.step(k * P, row).ood)
    assert not any(states)
    # flagged, it stays so for exit_s after the evidence stops, then clears
    bad = list(inside[0])
    bad[INPUT_SIGNALS.index(name)] = lo - 10.0
    t = 200 * P
    for _ in range(20):
        guard.step(t, bad)
        t += P
    assert guard.ood
    cleared_at = None
    start = t
    for s in inside[200:]:
        if not guard.step(t, s).ood and cleared_at is None:
            cleared_at = t
        if cleared_at is not None:
            assert not guard.ood  # once cleared, in-envelope samples keep it clear
        t += P
    assert cleared_at is not None
    assert cleared_at - start >= env.exit_s - 1e-6


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_property_reset_forgets_everything(data) -> None:
    env = _env()
    first = data.draw(st.lists(_inside(env), min_size=0, max_size=100))
    second = data.draw(st.lists(_inside(env), min_size=1, max_size=100))
    boom = INPUT_SIGNALS.index("BoomCylPressureDiff")
    used = OodGuard(env)
    for k, s in enumerate(first):
        s = list(s)
        s[boom] = 3 * env.level_limits["BoomCylPressureDiff"]
        used.step(1e5 + k * P, s)
    used.reset()
    fresh = OodGuard(env)
    for k, s in enumerate(second):
        assert used.step(k * P, s) == fresh.step(k * P, s)


# -- Tests added for coverage and mutation testing of the safety core: the error paths
# -- of the envelope and the guard's clock going back.


def _stored(envelope: InputEnvelope) -> dict:
    return copy.deepcopy(envelope.raw)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(format="x"), "input_envelope format 'x', expected"),
        (lambda d: d.pop("ranges"), "input_envelope is malformed: KeyError"),
        (
            lambda d: d["ranges"].update(VehicleSpeed=[5.0, 1.0]),
            "input_envelope range of 'VehicleSpeed' is not a finite lo < hi",
        ),
        (
            lambda d: d["levels"]["limit"].update(BoomCylPressureDiff=0.0),
            "input_envelope level limit of 'BoomCylPressureDiff' is not > 0",
        ),
        (lambda d: d["hysteresis"].update(enter_s=-1.0), "input_envelope enter_s must be >= 0"),
        (lambda d: d["hysteresis"].update(exit_s=float("nan")), "input_envelope exit_s must be"),
        (lambda d: d["levels"].update(tau_s=0.0), "input_envelope level tau_s must be > 0"),
        (
            lambda d: d["reference"]["signals"].update(VehicleSpeed=[1.0]),
            "input_envelope reference of 'VehicleSpeed' does not match its quantiles",
        ),
        (
            lambda d: d["reference"]["signals"].update(
                VehicleSpeed=[float("inf")] * len(d["reference"]["quantiles"])
            ),
            "input_envelope reference of 'VehicleSpeed' is not finite",
        ),
    ],
)
def test_a_malformed_envelope_is_refused_with_its_reason(envelope, edit, message) -> None:
    d = _stored(envelope)
    edit(d)
    with pytest.raises(ValueError, match="^" + message.replace("(", r"\(")):
        InputEnvelope.from_dict(d)


def test_an_envelope_that_is_not_an_object_is_refused() -> None:
    with pytest.raises(ValueError, match="^input_envelope is not an object$"):
        InputEnvelope.from_dict([1, 2])  # type: ignore[arg-type]


def test_signals_of_the_wrong_shape_are_refused() -> None:
    with pytest.raises(ValueError, match=r"^expected shape \(N, 5\), got \(3, 4\)$"):
        working_mask(np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"^expected shape \(N, 5\), got \(5,\)$"):
        fit_envelope(np.zeros(5))


def test_fitting_needs_working_samples() -> None:
    standing = np.zeros((2000, len(INPUT_SIGNALS)))
    with pytest.raises(
        ValueError, match="^fit_envelope needs at least 1000 working samples, got 0"
    ):
        fit_envelope(standing)


def test_no_valid_sample_is_working_time_and_a_flat_signal_is_not_evidence() -> None:
    x = np.zeros((50, len(INPUT_SIGNALS)))
    x[:, INPUT_SIGNALS.index("VehicleSpeed")] = 10.0
    assert not working_mask(x, np.zeros(50, dtype=bool)).any()
    assert working_mask(np.zeros((0, len(INPUT_SIGNALS)))).shape == (0,)
    # flat hydraulics (no spread): only the speed makes working time
    assert working_mask(x).all()


def test_the_guard_starts_over_when_time_goes_back(envelope) -> None:
    guard = OodGuard(envelope)
    lo, hi = envelope.ranges["VehicleSpeed"]
    outside = [0.0] * len(INPUT_SIGNALS)
    outside[INPUT_SIGNALS.index("VehicleSpeed")] = hi + 10.0
    t = 100.0
    for _ in range(10):  # 0.2 s of evidence: out of distribution
        state = guard.step(t, outside)
        t += P
    assert guard.ood and state.signal == "VehicleSpeed"
    inside = [0.0] * len(INPUT_SIGNALS)
    guard.step(t - 1.0, inside)  # the clock went back: what was learnt does not hold
    assert not guard.ood
    assert guard.step(t - 1.0, outside).ood is False  # evidence starts again, 0.1 s needed


# -- The documented rules one by one, on recordings and envelopes built by hand (exact
# -- figures, fast): the fit's ranges, levels and reference, working time, the guard's
# -- hysteresis, checks and state.

SPEED = INPUT_SIGNALS.index("VehicleSpeed")
BUCKET = INPUT_SIGNALS.index("BucketCylPressureDiff")
DRIVE = INPUT_SIGNALS.index("DriveCircuitPressureDiff")
BOOM = INPUT_SIGNALS.index("BoomCylPressureDiff")
DIRECTION = INPUT_SIGNALS.index("DirectionSelector")


def recording(n: int = 1200, seed: int = 5) -> np.ndarray:
    """A machine that keeps moving (all working time) with varied pressures."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    x = np.zeros((n, len(INPUT_SIGNALS)))
    x[:, SPEED] = 8.0 + 6.0 * np.sin(k / 90.0)
    x[:, DIRECTION] = 1.0
    x[:, BUCKET] = 40.0 + 30.0 * np.sin(k / 37.0) + rng.normal(0.0, 3.0, n)
    x[:, DRIVE] = -60.0 + 90.0 * np.sin(k / 53.0) + rng.normal(0.0, 5.0, n)
    x[:, BOOM] = 120.0 + 70.0 * np.sin(k / 71.0) + rng.normal(0.0, 4.0, n)
    return x


def hand_envelope(**edits: object) -> InputEnvelope:
    d = {
        "format": ENVELOPE_FORMAT,
        "ranges": {
            "BucketCylPressureDiff": [-100.0, 200.0],
            "DriveCircuitPressureDiff": [-300.0, 300.0],
            "BoomCylPressureDiff": [-50.0, 250.0],
            "VehicleSpeed": [-20.0, 25.0],
        },
        "levels": {
            "tau_s": 60.0,
            "prefilter_tau_s": 0.2,
            "limit": {
                "BucketCylPressureDiff": 100.0,
                "DriveCircuitPressureDiff": 200.0,
                "BoomCylPressureDiff": 100.0,
            },
        },
        "hysteresis": {"enter_s": 0.1, "exit_s": 15.0},
        "reference": {"quantiles": [0.05, 0.5, 0.95], "signals": {}},
        **edits,
    }
    return InputEnvelope.from_dict(d)


def sample(**values: float) -> list[float]:
    row = [0.0] * len(INPUT_SIGNALS)
    row[DIRECTION] = 1.0
    for name, v in values.items():
        row[INPUT_SIGNALS.index(name)] = v
    return row


def is_rounded(value: float, digits: int) -> bool:
    return round(value, digits) == value


@pytest.mark.parametrize(
    "config",
    [
        None,
        EnvelopeConfig(range_margin_share=0.0, range_margin_bar=7.0, range_margin_kmh=1.0),
        EnvelopeConfig(range_quantiles=(0.01, 0.99), range_margin_share=0.25),
    ],
)
def test_ranges_are_the_quantiles_widened_by_a_share_of_the_span_plus_an_absolute_margin(
    config,
) -> None:
    cfg = config or EnvelopeConfig()
    x = recording()
    ranges = fit_envelope(x, config=config)["ranges"]
    for name in RANGE_SIGNALS:
        lo, hi = np.quantile(x[:, INPUT_SIGNALS.index(name)], cfg.range_quantiles)
        absolute = cfg.range_margin_kmh if name == "VehicleSpeed" else cfg.range_margin_bar
        margin = cfg.range_margin_share * (hi - lo) + absolute
        stored_lo, stored_hi = ranges[name]
        assert stored_lo == pytest.approx(lo - margin, abs=5e-4)
        assert stored_hi == pytest.approx(hi + margin, abs=5e-4)
        assert is_rounded(stored_lo, 3) and is_rounded(stored_hi, 3)  # stored to 0.001


def test_the_level_of_a_steady_pressure_is_its_magnitude_and_the_limit_a_margin_above() -> None:
    x = recording()
    x[:, BUCKET], x[:, DRIVE], x[:, BOOM] = 55.5, -123.25, 210.0
    levels = fit_envelope(x)["levels"]
    assert levels["training"] == {
        "BucketCylPressureDiff": 55.5,
        "DriveCircuitPressureDiff": 123.25,
        "BoomCylPressureDiff": 210.0,
    }
    cfg = EnvelopeConfig(level_margin=1.25)
    limits = fit_envelope(x, config=cfg)["levels"]["limit"]
    assert limits == pytest.approx(
        {
            "BucketCylPressureDiff": 69.375,
            "DriveCircuitPressureDiff": 154.0625,
            "BoomCylPressureDiff": 262.5,
        },
        abs=5e-4,
    )
    assert all(is_rounded(v, 3) for v in limits.values())


def _spike() -> np.ndarray:
    x = recording()
    x[:, BUCKET] = 0.0
    x[600, BUCKET] = 100.0  # one sample
    return x


def test_the_level_statistic_low_passes_a_single_sample_spike() -> None:
    """A one-sample spike enters the level through the 0.2 s low-pass: dt / (tau + dt) of it
    (then the peak decays slowly), not the spike itself."""
    x = _spike()
    first_order = 100.0 * P / (0.2 + P)
    training = fit_envelope(x)["levels"]["training"]["BucketCylPressureDiff"]
    assert training == pytest.approx(first_order, rel=2e-3)
    assert is_rounded(training, 3)
    # the timestamps are the default spacing when none are given
    t = np.arange(len(x)) * P
    assert fit_envelope(x, t=t)["levels"] == fit_envelope(x)["levels"]
    # at 2 s spacing every sample follows a silence: the low-pass restarts from rest each
    # time, so not even the spike reaches the level
    spaced = fit_envelope(x, t=np.arange(len(x)) * 2.0)["levels"]["training"]
    assert spaced["BucketCylPressureDiff"] == 0.0


def test_a_longer_sample_spacing_weighs_each_sample_more_in_the_low_pass() -> None:
    x = _spike()
    training = fit_envelope(x, t=np.arange(len(x)) * 0.1)["levels"]["training"]
    # (the peak decays a little over the samples after it: 0.1 s each)
    assert training["BucketCylPressureDiff"] == pytest.approx(100.0 * 0.1 / 0.3, rel=1e-2)


def test_integer_signals_and_masks_give_the_same_envelope_as_floats() -> None:
    x = np.round(_spike())
    valid = np.ones(len(x), dtype=bool)
    valid[::7] = False
    as_float = fit_envelope(x, valid)
    assert fit_envelope(x.astype(np.int64), valid.astype(np.int64).tolist()) == as_float


def test_working_time_is_a_boolean_mask_whatever_the_mask_given() -> None:
    x = _standing_with_hydraulics()
    valid = np.random.default_rng(8).random(len(x)) > 0.1
    expected = working_mask(x, valid)
    assert expected.any() and not expected.all()
    for mask in (valid.astype(np.int64).tolist(), valid.astype(np.float64)):
        got = working_mask(x, mask)
        assert got.dtype == np.bool_ and np.array_equal(got, expected)


def test_invalid_and_non_finite_samples_are_left_out_of_the_fit() -> None:
    x = recording(1600)
    valid = np.ones(len(x), dtype=bool)
    valid[100:400] = False
    x[100:400, BUCKET] = 390.0  # wiring fault while invalid: must not widen anything
    x[500:520, BOOM] = np.nan  # and rows with a NaN are invalid whatever the mask says
    x[600, SPEED] = np.inf
    keep = valid & np.all(np.isfinite(x), axis=1)
    t = np.arange(len(x)) * P
    fitted = fit_envelope(x, valid, t=t)
    clean = fit_envelope(x[keep], t=t[keep])
    assert fitted["ranges"] == clean["ranges"]
    assert fitted["levels"] == clean["levels"]
    assert fitted["fitted_on"]["samples"] == int(keep.sum())


def test_working_time_of_the_fit_is_working_mask_with_the_same_mask_definition_and_period() -> None:
    x = recording(2600)
    x[:1000, SPEED] = 0.0  # standing: only the hydraulics make working time
    x[:1000:300, BOOM] += 60.0  # occasional boom moves while standing
    valid = np.ones(len(x), dtype=bool)
    valid[1500:1700] = False  # moving, but invalid: never working time
    definition = WorkingDefinition(speed_kmh=3.0, hydraulic_window_s=0.5)
    for period in (P, 0.04):
        cfg = EnvelopeConfig(working=definition)
        fitted = fit_envelope(x, valid, config=cfg, period_s=period, source="hand-made")
        expected = working_mask(x, valid, definition=definition, period_s=period)
        assert fitted["fitted_on"] == {
            "source": "hand-made",
            "samples": int(valid.sum()),
            "working_samples": int(expected.sum()),
        }
        assert fitted["working"] == definition.to_dict()
        for name in RANGE_SIGNALS:
            column = x[expected, INPUT_SIGNALS.index(name)]
            stored = fitted["reference"]["signals"][name]
            assert stored == pytest.approx(np.quantile(column, REFERENCE_QUANTILES), abs=5e-5)
            assert all(is_rounded(v, 4) for v in stored)  # stored to 0.0001
    assert fit_envelope(x)["fitted_on"]["source"] == ""  # nothing said: nothing recorded


def test_the_sidecar_says_what_its_keys_are() -> None:
    """The stored envelope explains itself to whoever opens the sidecar: these words are
    part of its format, as the shipped models/*.onnx.json carry them, like the keys."""
    raw = fit_envelope(recording(), config=EnvelopeConfig(level_quantile=0.99))
    assert raw["description"] == (
        "inputs outside this envelope give fault out_of_distribution"
        " (can_gateway/core/ood.py explains every key)"
    )
    assert raw["levels"]["statistic"] == "decaying peak of |low-passed pressure|"
    assert raw["levels"]["quantile"] == 0.99
    assert raw["reference"]["over"] == "working time"


def test_at_least_1000_valid_and_1000_working_samples_are_enough() -> None:
    x = recording(1000)
    assert fit_envelope(x)["fitted_on"] == {"source": "", "samples": 1000, "working_samples": 1000}
    with pytest.raises(ValueError, match="at least 1000 valid samples, got 999"):
        fit_envelope(x[:999])
    y = recording(1001)
    y[:2, [BUCKET, BOOM]] = y[2, [BUCKET, BOOM]]  # no pressure change at the start
    y[0, SPEED] = 0.0  # one standing sample: 1000 working samples are still enough
    assert fit_envelope(y)["fitted_on"]["working_samples"] == 1000
    y[1, SPEED] = 0.0
    with pytest.raises(ValueError, match="at least 1000 working samples, got 999"):
        fit_envelope(y)


# --------------------------------------------------------------------------- working time


def _reference_working(x: np.ndarray, valid: np.ndarray, d: WorkingDefinition, period: float):
    """The rule of the module docs, sample by sample: moving, or a pressure changed by more
    than the share of its 5-95 % spread among the valid samples of the last window."""
    n = len(x)
    out = np.zeros(n, dtype=bool)
    thresholds = {}
    for name in ("BucketCylPressureDiff", "BoomCylPressureDiff"):
        j = INPUT_SIGNALS.index(name)
        q05, q95 = np.quantile(x[valid, j], [0.05, 0.95])
        thresholds[j] = d.hydraulic_change_share * (q95 - q05)
    for i in range(n):
        if not valid[i]:
            continue
        if abs(x[i, SPEED]) >= d.speed_kmh:
            out[i] = True
            continue
        for j, threshold in thresholds.items():
            if not threshold > 0:
                continue
            window = [
                x[k, j]
                for k in range(max(0, i - 200), i + 1)
                if valid[k] and (i - k) * period < d.hydraulic_window_s - 1e-9
            ]
            if max(window) - min(window) > threshold:
                out[i] = True
    return out


@pytest.mark.parametrize(
    "definition",
    [
        WorkingDefinition(),
        WorkingDefinition(hydraulic_window_s=0.2, hydraulic_change_share=0.5),
        WorkingDefinition(speed_kmh=1.0, hydraulic_window_s=0.02),  # one sample: no change seen
    ],
)
@pytest.mark.parametrize("period", [P, 0.05])
def test_working_time_follows_the_documented_rule(definition, period) -> None:
    x = _standing_with_hydraulics()
    valid = np.random.default_rng(4).random(len(x)) > 0.1
    x[~valid, BOOM] = 1e4  # what an invalid sample says never counts
    got = working_mask(x, valid, definition=definition, period_s=period)
    assert got.tolist() == _reference_working(x, valid, definition, period).tolist()


def _standing_with_hydraulics(n: int = 400) -> np.ndarray:
    """Mostly standing, now and then creeping; pressures still, with steps now and then."""
    rng = np.random.default_rng(3)
    x = np.zeros((n, len(INPUT_SIGNALS)))
    x[:, SPEED] = np.where(np.arange(n) % 97 < 20, rng.uniform(-3.0, 3.0, n), 0.0)
    x[:, SPEED][50] = 0.5  # exactly the speed limit: moving
    x[:, SPEED][51] = -0.5
    # the bucket on a 200 bar offset: the spread is what counts, not the level
    x[:, BUCKET] = 200.0 + np.repeat(rng.choice([0.0, 4.0, 30.0], n // 25), 25)
    x[:, BOOM] = np.repeat(rng.choice([0.0, 2.0, 25.0, 60.0], n // 40), 40)
    return x


def test_a_change_of_exactly_the_threshold_is_not_working_time() -> None:
    n = 200
    x = np.zeros((n, len(INPUT_SIGNALS)))
    x[100:, BOOM] = 100.0  # one step of 100 bar, its whole 5-95 % spread
    assert not working_mask(x, definition=WorkingDefinition(hydraulic_change_share=1.0)).any()
    mask = working_mask(x, definition=WorkingDefinition(hydraulic_change_share=0.99))
    assert mask[100] and not mask[99]


def test_a_pressure_without_spread_is_no_evidence_and_does_not_hide_the_other() -> None:
    n = 300
    x = np.zeros((n, len(INPUT_SIGNALS)))
    x[::100, BUCKET] = 50.0  # rare spikes: its 5-95 % spread is 0, the check is off
    assert not working_mask(x).any()
    x[150:, BOOM] = 0.8  # a small boom move (spread 0.8, threshold 0.08) still counts
    mask = working_mask(x)
    assert mask[150] and not mask[149]


# --------------------------------------------------------------------------- the guard


def test_the_parsed_envelope_keeps_its_working_definition() -> None:
    stored = {"speed_kmh": 1.5, "hydraulic_window_s": 3.0, "hydraulic_change_share": 0.2}
    env = hand_envelope(working=stored)
    assert env.working == WorkingDefinition(**stored)
    assert hand_envelope().working == WorkingDefinition()  # not stored: the defaults


@pytest.mark.parametrize(
    ("edit", "ok"),
    [
        (lambda d: d["ranges"].update(VehicleSpeed=[3.0, 3.0]), False),  # lo < hi, not <=
        (lambda d: d["ranges"].update(VehicleSpeed=[3.0, 3.001]), True),
        (lambda d: d["levels"]["limit"].update(BoomCylPressureDiff=0.5), True),  # > 0
        (lambda d: d["levels"].update(tau_s=0.5), True),
        (lambda d: d["levels"].update(tau_s=-0.5), False),
    ],
)
def test_envelope_limits_are_checked_at_their_boundaries(edit, ok) -> None:
    d = copy.deepcopy(hand_envelope().raw)
    edit(d)
    if ok:
        InputEnvelope.from_dict(d)
    else:
        with pytest.raises(ValueError, match="input_envelope"):
            InputEnvelope.from_dict(d)


@pytest.mark.parametrize("t0", [0.0, 123.46, 1e5 + 0.01])
@pytest.mark.parametrize(("speed", "limit"), [(30.0, 25.0), (-30.0, -20.0)])
def test_the_guard_enters_after_enter_s_and_says_which_check_failed(t0, speed, limit) -> None:
    env = hand_envelope()
    guard = OodGuard(env)
    assert guard.envelope is env
    for k in range(10):
        assert guard.step(t0 + k * P, sample(VehicleSpeed=5.0)) == OodState(False)
    states = [guard.step(t0 + (10 + k) * P, sample(VehicleSpeed=speed)) for k in range(8)]
    # the sixth sample of evidence is 0.1 s after the first
    assert [s.ood for s in states] == [False] * 5 + [True] * 3
    assert states[5] == OodState(True, "VehicleSpeed", "range", speed, limit)
    assert guard.ood is True and guard.state == states[5]


def test_evidence_of_exactly_enter_s_is_enough_within_a_nanosecond() -> None:
    """Float clocks: a stretch that is enter_s long to within 1 ns counts as enter_s."""
    guard = OodGuard(hand_envelope())
    guard.step(0.0, sample(VehicleSpeed=30.0))
    assert guard.step(0.1 - 1e-9, sample(VehicleSpeed=30.0)).ood
    guard = OodGuard(hand_envelope())
    guard.step(0.0, sample(VehicleSpeed=30.0))
    assert not guard.step(0.1 - 2e-9, sample(VehicleSpeed=30.0)).ood


def test_the_guard_leaves_after_exit_s_without_evidence_and_keeps_the_last_reason() -> None:
    env = hand_envelope()
    guard = OodGuard(env)
    t = 50.0
    for _ in range(10):
        guard.step(t, sample(VehicleSpeed=-30.0))
        t += P
    assert guard.state == OodState(True, "VehicleSpeed", "range", -30.0, -20.0)
    states = []
    for _ in range(round(15.0 / P) + 3):
        states.append(guard.step(t, sample()))
        t += P
    exit_at = round(15.0 / P)  # the first sample 15 s after the first clear one
    assert all(s.ood for s in states[:exit_at])
    assert all(s == OodState(True, "VehicleSpeed", "range", -30.0, -20.0) for s in states[:exit_at])
    assert not any(s.ood for s in states[exit_at:])
    assert guard.ood is False and guard.state == OodState(False)


def test_exactly_exit_s_clear_is_enough_within_a_nanosecond() -> None:
    for clear_for, cleared in ((15.0 - 1e-9, True), (15.0 - 2e-9, False)):
        guard = OodGuard(hand_envelope())
        guard.step(-1.0, sample(VehicleSpeed=30.0))
        guard.step(-0.9, sample(VehicleSpeed=30.0))
        assert guard.ood
        guard.step(0.0, sample())  # the first clear sample
        assert guard.step(clear_for, sample()).ood is not cleared


def test_a_value_on_a_range_limit_is_inside() -> None:
    edges = [
        sample(VehicleSpeed=25.0, BoomCylPressureDiff=-50.0),
        sample(VehicleSpeed=-20.0, BucketCylPressureDiff=-100.0),
        sample(BucketCylPressureDiff=100.0),  # (and every level at most its limit)
    ]
    for edge in edges:
        guard = OodGuard(hand_envelope())
        assert not any(guard.step(k * P, edge).ood for k in range(100))


def test_levels_flag_a_lasting_pressure_over_the_limit_not_a_short_spike() -> None:
    env = hand_envelope()  # boom: range up to 250, level limit 100
    guard = OodGuard(env)
    t = 0.0
    for _ in range(50):
        assert not guard.step(t, sample()).ood
        t += P
    for _ in range(6):  # 0.12 s at twice the limit: the low-pass stays under it
        assert not guard.step(t, sample(BoomCylPressureDiff=200.0)).ood
        t += P
    for _ in range(500):
        assert not guard.step(t, sample(BoomCylPressureDiff=99.0)).ood
        t += P
    states = []
    for _ in range(200):
        states.append(guard.step(t, sample(BoomCylPressureDiff=101.0)))
        t += P
    last = states[-1]
    assert last.ood and (last.signal, last.check, last.limit) == (
        "BoomCylPressureDiff",
        "level",
        100.0,
    )
    assert 100.0 < last.value <= 101.0


def test_after_a_silence_the_low_pass_starts_from_rest() -> None:
    """Over 1 s without samples the low-pass history is stale: it restarts from 0, so a
    pressure over the limit enters it as it would from standstill (0.2 s time constant)."""
    guard = OodGuard(hand_envelope())  # boom level limit 100
    guard.step(0.0, sample())
    states = [guard.step(1.5 + k * P, sample(BoomCylPressureDiff=150.0)) for k in range(40)]
    a = P / (0.2 + P)
    filtered = [150.0 * (1.0 - (1.0 - a) ** k) for k in range(40)]  # sample 0 is the restart
    first = next(k for k, f in enumerate(filtered) if f > 100.0)
    assert first == 12
    # enter_s (0.1 s: 5 samples) after the first sample over the limit
    assert [s.ood for s in states] == [False] * (first + 5) + [True] * (40 - first - 5)
    assert states[first + 5].check == "level"
    assert states[first + 5].value == pytest.approx(filtered[first + 5], rel=1e-12)


def test_a_first_sample_far_over_a_level_limit_is_not_a_level_by_itself() -> None:
    """The guard's first sample does not set the level: a dig's peak when the gateway starts
    is not seconds of it (the low-pass starts from rest)."""
    guard = OodGuard(hand_envelope())  # boom level limit 100, range up to 250
    state = guard.step(0.0, sample(BoomCylPressureDiff=240.0))
    assert guard._tracker.level[guard._level_names.index("BoomCylPressureDiff")] == 0.0
    states = [state] + [guard.step(k * P, sample()) for k in range(1, 100)]
    assert not any(s.ood for s in states)


def test_a_repeated_timestamp_is_not_time_going_back() -> None:
    guard = OodGuard(hand_envelope())
    times = [0.0, P, 2 * P, 2 * P, 3 * P, 4 * P, 5 * P]
    states = [guard.step(t, sample(VehicleSpeed=30.0)) for t in times]
    assert [s.ood for s in states] == [False] * 6 + [True]


def test_reset_is_a_new_guard() -> None:
    env = hand_envelope()
    guard = OodGuard(env)
    for k in range(20):
        guard.step(k * P, sample(VehicleSpeed=30.0))
    assert guard.ood
    guard.reset()
    fresh = OodGuard(env)
    assert (guard.ood, guard.state) == (fresh.ood, fresh.state) == (False, OodState(False))


def test_a_pressure_steadily_at_its_level_limit_is_inside() -> None:
    guard = OodGuard(hand_envelope())  # boom level limit 100
    assert not any(guard.step(k * P, sample(BoomCylPressureDiff=100.0)).ood for k in range(300))
    # without a low-pass the level is exactly the limit from the first sample on
    d = copy.deepcopy(hand_envelope().raw)
    d["levels"]["prefilter_tau_s"] = 0.0
    guard = OodGuard(InputEnvelope.from_dict(d))
    states = [guard.step(k * P, sample(BoomCylPressureDiff=100.0)) for k in range(300)]
    assert guard._tracker.level[guard._level_names.index("BoomCylPressureDiff")] == 100.0
    assert not any(s.ood for s in states)


def test_one_second_spacing_is_still_low_passed_and_a_longer_silence_restarts_it() -> None:
    """Up to GAP_S (1 s) between samples the low-pass runs on, with dt / (tau + dt)."""
    x = _spike()
    t = np.arange(len(x)) * 1.0
    training = fit_envelope(x, t=t, config=EnvelopeConfig(level_tau_s=1e6))["levels"]["training"]
    assert training["BucketCylPressureDiff"] == pytest.approx(100.0 * 1.0 / 1.2, rel=1e-3)
    t = np.arange(len(x)) * 1.0001  # every sample after a silence: the low-pass from rest
    training = fit_envelope(x, t=t, config=EnvelopeConfig(level_tau_s=1e6))["levels"]["training"]
    assert training["BucketCylPressureDiff"] == 0.0


def test_over_a_silence_the_peak_decays_with_the_level_time_constant() -> None:
    guard = OodGuard(hand_envelope())  # tau 60 s, boom limit 100
    t = 0.0
    for _ in range(100):
        guard.step(t, sample(BoomCylPressureDiff=150.0))
        t += P
    assert guard.state.check == "level"
    # 2 s without samples, then the pressure is gone: the peak remembered, decayed over the gap
    state = guard.step(t + 2.0, sample())
    assert state.ood and state.check == "level"
    a = P / (0.2 + P)  # the low-pass from rest, 99 steps after the first sample
    peak = 150.0 * (1.0 - (1.0 - a) ** 99)
    assert state.value == pytest.approx(peak * math.exp(-(2.0 + P) / 60.0), rel=1e-9)


def test_a_repeated_timestamp_adds_nothing_to_the_low_pass() -> None:
    guard = OodGuard(hand_envelope())
    guard.step(0.0, sample())
    guard.step(P, sample())
    guard.step(P, sample(BoomCylPressureDiff=200.0))  # no time passed: the filter cannot move
    assert not any(guard.step(P * (2 + k), sample()).ood for k in range(100))


def test_a_clock_going_back_restarts_the_level_statistic_of_the_fit() -> None:
    """Two recordings joined with their own clocks: the second does not inherit the peak."""
    x = recording(2000)
    x[:1000, BUCKET] = 300.0
    x[1000:, BUCKET] = 10.0
    t = np.concatenate([np.arange(1000), np.arange(1000)]) * P
    cfg = EnvelopeConfig(level_quantile=0.25)
    training = fit_envelope(x, t=t, config=cfg)["levels"]["training"]
    assert training["BucketCylPressureDiff"] == pytest.approx(10.0)


def test_the_level_of_a_small_steady_pressure_is_its_magnitude_too() -> None:
    x = recording()
    x[:, BUCKET], x[:, DRIVE], x[:, BOOM] = 0.75, -0.5, 0.0
    assert fit_envelope(x)["levels"]["training"] == {
        "BucketCylPressureDiff": 0.75,
        "DriveCircuitPressureDiff": 0.5,
        "BoomCylPressureDiff": 0.0,
    }


def test_the_low_pass_follows_a_change_of_the_sample_spacing() -> None:
    x = _spike()  # the spike at sample 600, after the change
    t = np.concatenate([np.arange(400) * P, 400 * P + np.arange(1, len(x) - 399) * 0.1])
    training = fit_envelope(x, t=t, config=EnvelopeConfig(level_tau_s=1e6))["levels"]["training"]
    assert training["BucketCylPressureDiff"] == pytest.approx(100.0 * 0.1 / 0.3, rel=1e-3)


def test_without_a_low_pass_the_level_is_the_magnitude_and_a_repeated_timestamp_is_fine() -> None:
    d = copy.deepcopy(hand_envelope().raw)
    d["levels"]["prefilter_tau_s"] = 0.0
    guard = OodGuard(InputEnvelope.from_dict(d))
    guard.step(0.0, sample())
    guard.step(P, sample(BoomCylPressureDiff=50.0))
    guard.step(P, sample(BoomCylPressureDiff=50.0))  # same time again: dt 0, no crash
    states = [guard.step(P * (2 + k), sample(BoomCylPressureDiff=120.0)) for k in range(6)]
    assert states[-1] == OodState(True, "BoomCylPressureDiff", "level", 120.0, 100.0)


def test_between_samples_the_peak_decays_with_the_level_time_constant() -> None:
    d = copy.deepcopy(hand_envelope().raw)  # tau 60 s, boom limit 100
    d["levels"]["prefilter_tau_s"] = 0.0  # no low-pass: the first sample is the level
    guard = OodGuard(InputEnvelope.from_dict(d))
    guard.step(0.0, sample(BoomCylPressureDiff=240.0))
    k, was_ood = 0, False
    while True:
        k += 1
        state = guard.step(k * P, sample())
        was_ood |= state.ood
        if k == 500:  # 10 s on: the level is the peak, decayed
            assert state.value == pytest.approx(240.0 * math.exp(-10.0 / 60.0), rel=1e-6)
        if was_ood and not state.ood:
            break
    # evidence stops when the decayed peak is down to the limit, 60 s x ln(2.4) on, and
    # the guard leaves exit_s after that
    assert k * P == pytest.approx(60.0 * math.log(2.4) + 15.0, abs=0.05)


@pytest.mark.parametrize(
    ("signal", "value"), [("DriveCircuitPressureDiff", -250.0), ("BoomCylPressureDiff", 0.8)]
)
def test_evidence_counts_from_the_very_first_sample(signal, value) -> None:
    """Without a low-pass the first sample (or the first after a restart) is its own level,
    whatever its sign and size: here over the drive's limit (200 bar, negative) or a boom
    limit of 0.5 bar."""
    d = copy.deepcopy(hand_envelope().raw)
    d["levels"]["limit"]["BoomCylPressureDiff"] = 0.5
    d["levels"]["prefilter_tau_s"] = 0.0
    guard = OodGuard(InputEnvelope.from_dict(d))
    states = [guard.step(k * P, sample(**{signal: value})) for k in range(7)]
    assert [s.ood for s in states] == [False] * 5 + [True] * 2
    assert states[5].check == "level" and states[5].signal == signal


def test_the_level_of_a_small_steady_pressure_holds_between_samples() -> None:
    x = recording()
    x[:, BUCKET] = 0.75  # under 1 bar: still a magnitude, not decaying away
    cfg = EnvelopeConfig(level_tau_s=0.5, level_quantile=0.5)
    assert fit_envelope(x, config=cfg)["levels"]["training"]["BucketCylPressureDiff"] == 0.75


def test_a_spacing_within_a_nanosecond_of_the_last_keeps_the_low_pass_factors() -> None:
    """The factors are recomputed only when the spacing changes by more than 1 ns: after a
    repeated timestamp (spacing 0: the low-pass takes nothing) a step of exactly 1 ns
    still takes nothing, however far the new sample is from the filtered value."""
    from can_gateway.core.ood import _LevelTracker

    tracker = _LevelTracker([0], tau_s=60.0, prefilter_tau_s=0.1)
    tracker.step(0.0, [0.0])
    tracker.step(0.0, [0.0])  # spacing 0: alpha 0, decay 1
    assert tracker.step(1e-9, [1e6]) == [0.0]
    assert tracker.filtered == [0.0]
    # more than 1 ns: the factors follow the new spacing, and the sample moves the low-pass
    assert tracker.step(1e-9 + 0.02, [1e6])[0] == pytest.approx(1e6 * 0.02 / 0.12)
