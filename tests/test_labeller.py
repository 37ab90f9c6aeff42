"""core.labeller: each rule on hand-built signal sequences; agreement on held-out simulations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_gateway.core.labeller import (
    TRANSITIONS,
    Cue,
    LabellerConfig,
    State,
    label_samples,
)
from can_gateway.core.signals import SAMPLE_PERIOD_S
from can_gateway.sim.simulate import simulate

TRAVEL, LOADING, UNLOADING = 0, 1, 2
F, R, N = 1.0, 2.0, 0.0


class Recording:
    """Builds a (N, 5) signal array segment by segment (bucket, speed, selector, drive, boom)."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.marks: dict[str, int] = {}

    @property
    def n(self) -> int:
        return sum(len(r) for r in self.rows)

    def mark(self, name: str) -> None:
        self.marks[name] = self.n

    def add(self, seconds: float, *, bucket, speed, selector, drive, boom) -> None:
        k = round(seconds / SAMPLE_PERIOD_S)
        ramp = np.linspace(0.0, 1.0, k)

        def column(v: float | tuple[float, float]) -> np.ndarray:
            if isinstance(v, tuple):
                return v[0] + (v[1] - v[0]) * ramp
            return np.full(k, float(v))

        self.rows.append(
            np.column_stack(
                [column(bucket), column(speed), column(selector), column(drive), column(boom)]
            )
        )

    def signals(self) -> np.ndarray:
        return np.concatenate(self.rows)

    # -- pieces of a Y cycle (levels of the classic machine, but any scale would do) --------
    def empty_travel(self, seconds: float = 6.0, direction: float = F) -> None:
        sign = 1.0 if direction == F else -1.0
        self.add(1.0, bucket=8, speed=(0.0, sign * 10), selector=direction, drive=(0, 60), boom=30)
        self.add(seconds, bucket=8, speed=sign * 10, selector=direction, drive=10, boom=30)
        self.add(1.5, bucket=8, speed=(sign * 10, sign * 4), selector=direction, drive=-40, boom=25)

    def dig(self, seconds: float = 4.0, boom: float | tuple[float, float] = (5, 120)) -> None:
        self.mark("push")
        self.add(
            0.3,
            bucket=(10, 60),
            speed=(4, 2),
            selector=F,
            drive=(20, 300),
            boom=boom if isinstance(boom, float) else boom[0],
        )
        self.add(seconds, bucket=(60, 200), speed=(2, 0.0), selector=F, drive=300, boom=boom)
        self.add(
            0.5,
            bucket=90,
            speed=0.0,
            selector=F,
            drive=(300, 20),
            boom=boom if isinstance(boom, float) else boom[1],
        )
        self.mark("leave")  # first sample after the loading

    def loaded_travel(self, seconds: float = 8.0) -> None:
        self.add(0.5, bucket=90, speed=0.0, selector=R, drive=0, boom=150)
        self.add(seconds, bucket=90, speed=-9, selector=R, drive=10, boom=150)
        self.add(1.0, bucket=90, speed=(-9, 0), selector=R, drive=-40, boom=150)
        self.add(0.5, bucket=90, speed=0.0, selector=F, drive=0, boom=150)
        self.add(1.0, bucket=90, speed=(0.0, 10), selector=F, drive=(0, 60), boom=150)
        self.add(seconds, bucket=90, speed=10, selector=F, drive=10, boom=150)
        self.add(1.5, bucket=90, speed=(10, 0), selector=F, drive=-40, boom=150)
        self.add(1.0, bucket=90, speed=0.0, selector=F, drive=0, boom=150)

    def dump(self) -> None:
        self.mark("dump")
        self.add(1.2, bucket=(70, -25), speed=0.0, selector=F, drive=0, boom=(150, 30))
        self.add(0.3, bucket=-25, speed=0.0, selector=F, drive=0, boom=30)
        self.add(1.0, bucket=(-5, 28), speed=0.0, selector=F, drive=0, boom=30)
        self.mark("rolled_back")  # first sample after the roll-back
        self.add(1.0, bucket=10, speed=0.0, selector=F, drive=0, boom=30)

    def cycle(self) -> None:
        self.empty_travel()
        self.dig()
        self.loaded_travel()
        self.dump()
        self.add(0.5, bucket=10, speed=0.0, selector=R, drive=0, boom=30)
        self.empty_travel(direction=R)
        self.add(0.5, bucket=10, speed=0.0, selector=F, drive=0, boom=30)


def _runs(phase: np.ndarray, k: int) -> list[tuple[int, int]]:
    mask = np.concatenate([[False], phase == k, [False]])
    edges = np.flatnonzero(np.diff(mask.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _three_cycles() -> tuple[np.ndarray, list[dict[str, int]]]:
    rec = Recording()
    marks = []
    for _ in range(3):
        rec.cycle()
        marks.append(dict(rec.marks))
    return rec.signals(), marks


def test_loading_runs_from_the_push_to_the_last_sample_in_forward() -> None:
    x, marks = _three_cycles()
    phase = label_samples(x).phase
    loads = _runs(phase, LOADING)
    assert len(loads) == 3
    for (start, stop), m in zip(loads, marks, strict=True):
        assert abs(start - m["push"]) <= 2  # the drive pressure's rise begins at the touch
        # the selector leaves forward at m["leave"] (the first reverse sample): loading ends before
        assert stop == m["leave"]
        assert x[stop - 1, 2] == F and x[stop, 2] == R


def test_unloading_runs_from_the_dump_tilt_to_the_end_of_the_roll_back() -> None:
    x, marks = _three_cycles()
    phase = label_samples(x).phase
    dumps = _runs(phase, UNLOADING)
    assert len(dumps) == 3
    for (start, stop), m in zip(dumps, marks, strict=True):
        assert abs(start - m["dump"]) <= 3
        assert abs(stop - m["rolled_back"]) <= 3


def test_everything_else_is_travel_and_no_loading_touches_unloading() -> None:
    x, _ = _three_cycles()
    phase = label_samples(x).phase
    assert set(np.unique(phase)) == {TRAVEL, LOADING, UNLOADING}
    change = np.flatnonzero(np.diff(phase)) + 1
    for i in change:
        assert TRAVEL in (phase[i - 1], phase[i])


def test_starting_off_forward_is_not_a_push() -> None:
    """High drive pressure at walking pace while speeding up (a hard start on soft ground)."""
    x, _ = _three_cycles()
    rec = Recording()  # empty bucket, boom low: only the speeding up tells it from a push
    rec.add(1.0, bucket=8, speed=0.0, selector=F, drive=0, boom=25)
    rec.add(3.0, bucket=8, speed=(0.0, 6.0), selector=F, drive=290, boom=25)
    rec.add(2.0, bucket=8, speed=6.0, selector=F, drive=100, boom=25)
    y = np.concatenate([x, rec.signals()])
    phase = label_samples(y).phase
    assert (phase[len(x) :] == TRAVEL).all()
    assert len(_runs(phase, LOADING)) == 3


def test_a_redig_is_a_second_loading_interval() -> None:
    rec = Recording()
    rec.cycle()
    rec.empty_travel()
    rec.dig(2.5)
    first_leave = rec.n
    # short reverse at walking pace, in again: the boom already carries part of the load
    rec.add(2.0, bucket=60, speed=(0.0, -2.0), selector=R, drive=20, boom=110)
    rec.add(0.5, bucket=60, speed=0.0, selector=F, drive=0, boom=110)
    rec.add(1.0, bucket=60, speed=(0.0, 4.0), selector=F, drive=40, boom=110)
    rec.add(1.2, bucket=60, speed=4.0, selector=F, drive=10, boom=110)
    rec.dig(2.5, boom=(110.0, 150.0))
    second = rec.marks["push"]
    rec.loaded_travel()
    rec.dump()
    rec.cycle()
    phase = label_samples(rec.signals()).phase
    loads = _runs(phase, LOADING)
    assert len(loads) == 4  # one, two (the re-dig), one
    assert loads[1][1] == first_leave and abs(loads[2][0] - second) <= 2
    assert (phase[loads[1][1] : loads[2][0]] == TRAVEL).all()  # the reverse between is travel


def test_a_push_with_a_loaded_boom_is_a_redig_only_right_after_backing_out() -> None:
    """The same loaded-boom push, long after the last loading (after fast travel): not loading."""
    rec = Recording()
    rec.cycle()
    rec.cycle()
    rec.empty_travel()
    rec.add(1.0, bucket=60, speed=4.0, selector=F, drive=-10, boom=140)  # carrying, slowly in
    rec.mark("late")
    rec.dig(2.5, boom=(140.0, 150.0))
    rec.loaded_travel()
    rec.dump()
    rec.cycle()
    x = rec.signals()
    phase = label_samples(x).phase
    late = rec.marks["late"]
    assert (phase[late : late + 100] == TRAVEL).all()


def test_invalid_samples_are_travel_and_end_the_phase_they_cut() -> None:
    x, marks = _three_cycles()
    valid = np.ones(len(x), dtype=bool)
    cut = marks[1]["push"] + 60  # in the middle of the second loading
    valid[cut : cut + 5] = False
    x = x.copy()
    x[cut + 5, :] = np.nan  # non-finite inputs count as invalid too
    labelled = label_samples(x, valid)
    assert labelled.invalid == 6
    assert (labelled.phase[cut : cut + 6] == TRAVEL).all()
    # the rest of that loading is not resumed without a new push
    assert (labelled.phase[cut + 6 : marks[1]["leave"]] == TRAVEL).all()
    assert len(_runs(labelled.phase, LOADING)) == 3


def test_degenerate_recordings_are_all_travel() -> None:
    assert len(label_samples(np.zeros((0, 5))).phase) == 0
    nan = label_samples(np.full((30, 5), np.nan))
    assert (nan.phase == TRAVEL).all() and nan.invalid == 30
    assert (label_samples(np.zeros((2, 5))).phase == TRAVEL).all()
    with pytest.raises(ValueError, match="signals must be"):
        label_samples(np.zeros((10, 4)))


def test_a_selector_not_available_is_invalid() -> None:
    x, _ = _three_cycles()
    x = x.copy()
    x[100:110, 2] = 3.0  # DirectionSelector 'not available'
    assert label_samples(x).invalid == 10


@settings(max_examples=15, deadline=None)
@given(
    pressure=st.floats(0.3, 3.0),
    speed=st.floats(0.4, 2.5),
)
def test_labels_do_not_depend_on_the_machines_scale(pressure: float, speed: float) -> None:
    """Thresholds are relative to the recording's own quantiles: scaled signals, same labels."""
    x, _ = _three_cycles()
    y = x.copy()
    y[:, [0, 3, 4]] *= pressure
    y[:, 1] *= speed
    assert np.array_equal(label_samples(y).phase, label_samples(x).phase)


def test_every_state_can_be_left_and_invalid_always_leads_to_travel() -> None:
    for state in State:
        assert TRANSITIONS[(state, Cue.INVALID)] is State.TRAVEL
        assert any(s is state and to is not state for (s, _), to in TRANSITIONS.items()) or (
            state is State.TRAVEL
        )


# -- agreement with the simulator's truth, on recordings the rules were not tuned on ------
# (tuned on classic simulate(12, seed) for seeds 200-209 only)


def _agreement(sim, pressure_scale: float = 1.0) -> float:
    x = sim.signals.copy()
    x[:, [0, 3, 4]] *= pressure_scale
    return float(np.mean(label_samples(x).phase == sim.phase_clean))


def test_agrees_with_the_simulator_on_a_held_out_seed() -> None:
    assert _agreement(simulate(8, 4242)) >= 0.95


def test_agrees_on_a_held_out_driver_with_scaled_pressures_on_soft_ground() -> None:
    sim = simulate(6, 7, drivers=("novice",), site="soft")
    assert _agreement(sim, pressure_scale=1.5) >= 0.9


def test_a_stricter_config_changes_the_labels() -> None:
    """The config is used: a push that must last longer than any dig finds no loading."""
    sim = simulate(3, 4242)
    phase = label_samples(sim.signals, config=LabellerConfig(push_hold_s=30.0)).phase
    assert not (phase == LOADING).any()
