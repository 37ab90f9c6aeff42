"""Y-cycle driver model: plans every sample of a truck-loading cycle and labels it.

A cycle, as the drivers here run it (Y pattern):

1. approach the heap forward (selector F), lowering the boom and levelling the
   bucket, slowing to the heap entry speed;
2. dig: push into the heap and crowd the bucket in strokes (LOADING);
3. optionally re-dig: reverse a little, drive in again, dig again;
4. reverse out of the heap (selector R), bucket rolled back to carry;
5. drive forward to the truck while lifting the boom; wait there if the boom
   is not yet up (slow hydraulics) or for the truck (pause);
6. dump into the truck and roll the bucket back (UNLOADING);
7. reverse away from the truck lowering the boom. The next cycle begins with
   its approach to the heap.

Phase labels (reproducible; `phase_clean` in the result):

- LOADING begins at the first sample where the bucket touches the heap face,
  i.e. where the driver's push into the heap starts (the heap reaction and so
  the drive pressure rise with the boom low and the bucket level) and ends
  with the last sample before the driver moves the selector out of forward
  (to reverse, sometimes through neutral) to back out, i.e. after the last
  crowd stroke (bucket fully crowded), the release of the push and the machine
  coming to rest. Throughout, the machine is at walking pace or stopped,
  selector forward, boom low, in the heap; the push lasts to the end.
  A re-dig gives a second LOADING interval; the short reverse and the drive
  back into the heap between the two are TRAVEL.
- UNLOADING begins at the first sample of the dump tilt at the truck (the
  bucket starts tilting forward from its carry angle, boom high, machine at or
  near standstill) and ends with the last sample of the bucket's return
  (roll-back) motion after dumping. Bucket pressure falls and turns negative
  while the material leaves, boom pressure drops from the loaded to the empty
  level. Drivers who start reversing during the roll-back are still UNLOADING
  until the roll-back ends.
- TRAVEL is everything else: driving, reversing, lifting and lowering the boom
  while driving, waiting at the truck with the boom high, shifting, pauses.

Every sample belongs to exactly one cycle (`cycle` index): a cycle starts with
the first sample of its approach (or of its optional pause or repositioning
before the approach) and ends with the last sample of its reverse away from
the truck. The first cycle of a run may start with a loaded bucket (the
recording begins on the way to the truck), so it does not begin with loading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from can_gateway.core.signals import SAMPLE_PERIOD_S, Direction, Phase
from can_gateway.sim.machine import GRAVITY, MachineParams

FloatArray = npt.NDArray[np.float64]
DT = SAMPLE_PERIOD_S
KMH = 1 / 3.6


@dataclass(frozen=True, slots=True)
class DriverProfile:
    """How one driver (or one machine's tuning) runs the Y cycle; times in s, speeds in km/h."""

    name: str
    forward_kmh: float
    reverse_kmh: float
    accel_mps2: float
    decel_mps2: float
    heap_entry_kmh: float
    push_share: float  # traction while digging, share of the adhesion limit
    load_s: float
    crowd_strokes: tuple[int, int]
    breakout_bar: float  # peak extra bucket pressure at breakout
    dump_s: float
    dump_portions: tuple[int, int]
    return_s: float  # bucket roll-back after dumping
    lift_mps: float  # mean boom lifting speed at the bucket pivot
    lift_while_reversing: float  # probability of starting the lift while backing out of the heap
    lift_start: float  # share of the truck run after which lifting starts
    dwell_s: float  # standstill at a change of direction
    shift_early_kmh: float  # selector moved to the next direction below this speed, before stopping
    neutral_prob: float  # selector to neutral at a stop
    pause_prob: float
    pause_s: tuple[float, float]
    redig_prob: float
    hesitate_prob: float  # stop-and-go and positioning corrections
    reverse_in_return: float  # probability of reversing while the bucket still rolls back
    oscillation: float  # untuned drive control: relative speed oscillation after accelerating
    variability: float  # per-cycle relative spread of times and speeds


PROFILES: dict[str, DriverProfile] = {
    p.name: p
    for p in (
        DriverProfile(
            name="experienced",
            forward_kmh=10.0,
            reverse_kmh=9.0,
            accel_mps2=1.0,
            decel_mps2=1.3,
            heap_entry_kmh=4.5,
            push_share=0.8,
            load_s=3.8,
            crowd_strokes=(2, 3),
            breakout_bar=165.0,
            dump_s=1.2,
            dump_portions=(1, 2),
            return_s=0.9,
            lift_mps=0.55,
            lift_while_reversing=0.3,
            lift_start=0.1,
            dwell_s=0.35,
            shift_early_kmh=1.5,
            neutral_prob=0.1,
            pause_prob=0.1,
            pause_s=(4.0, 15.0),
            redig_prob=0.12,
            hesitate_prob=0.03,
            reverse_in_return=0.3,
            oscillation=0.0,
            variability=0.08,
        ),
        DriverProfile(
            name="aggressive",
            forward_kmh=13.0,
            reverse_kmh=11.0,
            accel_mps2=1.6,
            decel_mps2=2.1,
            heap_entry_kmh=6.0,
            push_share=0.95,
            load_s=3.3,
            crowd_strokes=(2, 3),
            breakout_bar=215.0,
            dump_s=0.9,
            dump_portions=(1, 1),
            return_s=0.7,
            lift_mps=0.7,
            lift_while_reversing=0.7,
            lift_start=0.0,
            dwell_s=0.15,
            shift_early_kmh=3.5,
            neutral_prob=0.05,
            pause_prob=0.06,
            pause_s=(3.0, 10.0),
            redig_prob=0.08,
            hesitate_prob=0.0,
            reverse_in_return=0.7,
            oscillation=0.0,
            variability=0.12,
        ),
        DriverProfile(
            name="untuned",
            forward_kmh=10.0,
            reverse_kmh=9.0,
            accel_mps2=0.9,
            decel_mps2=1.1,
            heap_entry_kmh=4.5,
            push_share=0.8,
            load_s=4.1,
            crowd_strokes=(2, 4),
            breakout_bar=185.0,
            dump_s=1.4,
            dump_portions=(1, 2),
            return_s=1.1,
            lift_mps=0.3,
            lift_while_reversing=0.2,
            lift_start=0.15,
            dwell_s=0.6,
            shift_early_kmh=1.0,
            neutral_prob=0.1,
            pause_prob=0.1,
            pause_s=(4.0, 15.0),
            redig_prob=0.12,
            hesitate_prob=0.03,
            reverse_in_return=0.2,
            oscillation=0.12,
            variability=0.1,
        ),
        DriverProfile(
            name="senior",
            forward_kmh=8.5,
            reverse_kmh=7.5,
            accel_mps2=0.7,
            decel_mps2=0.9,
            heap_entry_kmh=3.5,
            push_share=0.7,
            load_s=4.3,
            crowd_strokes=(3, 4),
            breakout_bar=150.0,
            dump_s=1.6,
            dump_portions=(2, 3),
            return_s=1.1,
            lift_mps=0.45,
            lift_while_reversing=0.1,
            lift_start=0.2,
            dwell_s=0.6,
            shift_early_kmh=0.5,
            neutral_prob=0.3,
            pause_prob=0.16,
            pause_s=(5.0, 20.0),
            redig_prob=0.2,
            hesitate_prob=0.05,
            reverse_in_return=0.1,
            oscillation=0.0,
            variability=0.07,
        ),
        DriverProfile(
            name="novice",
            forward_kmh=8.0,
            reverse_kmh=7.0,
            accel_mps2=0.8,
            decel_mps2=1.3,
            heap_entry_kmh=3.5,
            push_share=0.65,
            load_s=4.8,
            crowd_strokes=(3, 5),
            breakout_bar=155.0,
            dump_s=1.7,
            dump_portions=(2, 3),
            return_s=1.3,
            lift_mps=0.4,
            lift_while_reversing=0.1,
            lift_start=0.3,
            dwell_s=0.9,
            shift_early_kmh=0.3,
            neutral_prob=0.4,
            pause_prob=0.2,
            pause_s=(5.0, 25.0),
            redig_prob=0.3,
            hesitate_prob=0.5,
            reverse_in_return=0.05,
            oscillation=0.0,
            variability=0.18,
        ),
        # Two styles beyond the paper's four drivers (issue 14): a beginner who corrects a lot
        # and crowds slowly, and a production driver who overlaps every motion.
        DriverProfile(
            name="hesitant",
            forward_kmh=7.0,
            reverse_kmh=6.0,
            accel_mps2=0.6,
            decel_mps2=1.0,
            heap_entry_kmh=3.0,
            push_share=0.55,
            load_s=5.8,
            crowd_strokes=(4, 6),
            breakout_bar=140.0,
            dump_s=2.0,
            dump_portions=(2, 4),
            return_s=1.5,
            lift_mps=0.3,
            lift_while_reversing=0.05,
            lift_start=0.4,
            dwell_s=1.1,
            shift_early_kmh=0.2,
            neutral_prob=0.5,
            pause_prob=0.2,
            pause_s=(5.0, 20.0),
            redig_prob=0.35,
            hesitate_prob=0.75,
            reverse_in_return=0.0,
            oscillation=0.0,
            variability=0.2,
        ),
        DriverProfile(
            name="smooth_fast",
            forward_kmh=14.0,
            reverse_kmh=12.0,
            accel_mps2=1.4,
            decel_mps2=1.7,
            heap_entry_kmh=5.5,
            push_share=0.9,
            load_s=3.0,
            crowd_strokes=(1, 2),
            breakout_bar=200.0,
            dump_s=0.8,
            dump_portions=(1, 1),
            return_s=0.6,
            lift_mps=0.75,
            lift_while_reversing=0.9,
            lift_start=0.0,
            dwell_s=0.1,
            shift_early_kmh=4.0,
            neutral_prob=0.02,
            pause_prob=0.04,
            pause_s=(3.0, 8.0),
            redig_prob=0.04,
            hesitate_prob=0.0,
            reverse_in_return=0.85,
            oscillation=0.0,
            variability=0.06,
        ),
    )
}
# The classic profile's drivers (the paper's four plus a novice), rotated by default by simulate().
DRIVER_PROFILES: tuple[str, ...] = ("experienced", "aggressive", "untuned", "senior", "novice")
# Every driver style; indices of the classic five are the same as in DRIVER_PROFILES.
ALL_DRIVERS: tuple[str, ...] = (*DRIVER_PROFILES, "hesitant", "smooth_fast")

_F = float(Direction.FORWARD)
_R = float(Direction.REVERSE)
_N = float(Direction.NEUTRAL)

H_GROUND = 0.15  # bucket pivot height with the bucket on the ground [m]
PHI_FLAT = 2.0  # bucket level for digging [deg]


def ease(n: int) -> FloatArray:
    """Smoothstep 0 -> 1 over n samples, ending exactly at 1 (mean slope 1/n, peak 1.5/n)."""
    if n <= 0:
        return np.zeros(0)
    tau = (np.arange(n) + 1.0) / n
    return tau * tau * (3.0 - 2.0 * tau)


def speed_profile(
    distance: float, v_start: float, v_cruise: float, v_end: float, accel: float, decel: float
) -> FloatArray:
    """Speed magnitudes [m/s] covering `distance` with smooth (jerk-limited) ramps."""
    v_c = max(v_cruise, v_start, v_end)
    d_a = (v_c**2 - v_start**2) / (2 * accel)
    d_d = (v_c**2 - v_end**2) / (2 * decel)
    if d_a + d_d > distance:
        v_c = np.sqrt(
            (distance + v_start**2 / (2 * accel) + v_end**2 / (2 * decel))
            / (1 / (2 * accel) + 1 / (2 * decel))
        )
        v_c = max(float(v_c), v_start, v_end)
        d_a = (v_c**2 - v_start**2) / (2 * accel)
        d_d = (v_c**2 - v_end**2) / (2 * decel)
    t_c = max(0.0, (distance - d_a - d_d) / v_c) if v_c > 0 else 0.0
    n_a = round((v_c - v_start) / accel / DT)
    n_c = round(t_c / DT)
    n_d = round((v_c - v_end) / decel / DT)
    parts = [
        v_start + (v_c - v_start) * ease(n_a),
        np.full(n_c, v_c),
        v_c + (v_end - v_c) * ease(n_d),
    ]
    v = np.concatenate(parts)
    return v if len(v) else np.array([v_end])


class Plan:
    """The planned channels of the whole run, appended segment by segment."""

    CHANNELS = (
        "velocity",
        "push",
        "selector",
        "height",
        "ground",
        "boom_dig",
        "angle",
        "bucket_dig",
        "payload",
        "phase",
        "drag",
    )

    def __init__(self, params: MachineParams) -> None:
        self.params = params
        self.chunks: dict[str, list[FloatArray]] = {c: [] for c in self.CHANNELS}
        self.length = 0
        self.velocity = 0.0
        self.selector = _N
        self.height = H_GROUND + 0.3
        self.ground = 0.0
        self.angle = 30.0
        self.payload = 0.0

    def add(
        self,
        n: int,
        *,
        velocity: FloatArray | float = 0.0,
        push: FloatArray | float = 0.0,
        selector: FloatArray | float | None = None,
        height: FloatArray | float | None = None,
        ground: FloatArray | float = 0.0,
        boom_dig: FloatArray | float = 0.0,
        angle: FloatArray | float | None = None,
        bucket_dig: FloatArray | float = 0.0,
        payload: FloatArray | float | None = None,
        phase: Phase = Phase.TRAVEL,
        drag: FloatArray | float = 0.0,
    ) -> None:
        if n <= 0:
            return
        values = {
            "velocity": velocity,
            "push": push,
            "selector": self.selector if selector is None else selector,
            "height": self.height if height is None else height,
            "ground": ground,
            "boom_dig": boom_dig,
            "angle": self.angle if angle is None else angle,
            "bucket_dig": bucket_dig,
            "payload": self.payload if payload is None else payload,
            "phase": float(phase),
            "drag": drag,  # extra ground resistance (a bucket dragged over the ground), as mu
        }
        for name, value in values.items():
            arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,))
            self.chunks[name].append(arr)
        self.length += n
        self.velocity = float(self.chunks["velocity"][-1][-1])
        self.selector = float(self.chunks["selector"][-1][-1])
        self.height = float(self.chunks["height"][-1][-1])
        self.ground = float(self.chunks["ground"][-1][-1])
        self.angle = float(self.chunks["angle"][-1][-1])
        self.payload = float(self.chunks["payload"][-1][-1])

    def arrays(self) -> dict[str, FloatArray]:
        return {
            c: np.concatenate(self.chunks[c]) if self.chunks[c] else np.zeros(0)
            for c in self.CHANNELS
        }


def _transition(start: float, end: float, n: int, offset: int, duration: int) -> FloatArray:
    """`start` until `offset`, an eased move to `end` over `duration` samples, then `end`.

    The move always completes inside the n samples (started earlier, or faster, if it
    would not), so a cylinder never stops abruptly at a segment boundary.
    """
    duration = min(max(duration, 1), n)
    head = min(max(offset, 0), n - duration)
    out = np.full(n, end, dtype=np.float64)
    out[:head] = start
    out[head : head + duration] = start + (end - start) * ease(duration)
    return out


@dataclass
class CycleContext:
    """Everything fixed for one cycle: who drives, where, with what."""

    profile: DriverProfile
    material: str
    rolling_resistance: float
    payload_kg: float
    heap_distance_m: float  # approach to the heap
    reverse_out_m: float
    truck_run_m: float
    reverse_truck_m: float
    speed_factor: float
    time_factor: float


class CycleDriver:
    """Appends one cycle's segments to a Plan, drawing all variation from one Generator."""

    def __init__(self, plan: Plan, rng: np.random.Generator) -> None:
        self.plan = plan
        self.rng = rng
        self.paused = False
        self.redig = False

    # --- helpers ---------------------------------------------------------------------------
    def _vary(self, ctx: CycleContext, scale: float = 1.0) -> float:
        return float(np.exp(self.rng.normal(0.0, ctx.profile.variability * scale)))

    def _n(self, seconds: float) -> int:
        return max(1, round(seconds / DT))

    def stand(self, seconds: float, selector: float | None = None) -> None:
        self.plan.add(self._n(seconds), velocity=0.0, selector=selector)

    def shift(self, ctx: CycleContext, to: float) -> None:
        """Standstill at a change of direction while the driver moves the selector.

        Drivers who moved the selector early, while still rolling, stand only briefly;
        some go through neutral first.
        """
        p = ctx.profile
        if abs(self.plan.velocity) >= 0.05:  # still moving (a flying shuttle): no standstill
            return
        dwell = p.dwell_s * self._vary(ctx, 2.0)
        if self.plan.selector == to:
            self.stand(0.5 * dwell, to)
        elif self.rng.random() < p.neutral_prob:
            self.stand(dwell * 0.6, _N)
            self.stand(dwell * 0.4, to)
        else:
            self.stand(dwell, to)

    def move(
        self,
        ctx: CycleContext,
        direction: float,
        distance: float,
        cruise_kmh: float,
        *,
        end_kmh: float = 0.0,
        height_to: float | None = None,
        lift_start: float = 0.0,
        lift_mps: float = 0.5,
        angle_to: float | None = None,
        angle_s: float = 1.0,
        ground_to: float = 0.0,
        next_selector: float | None = None,
        wait_for_boom: bool = False,
    ) -> None:
        p = ctx.profile
        speed_factor = ctx.speed_factor * (0.7 if ctx.rolling_resistance > 0.2 else 1.0)
        v_start = abs(self.plan.velocity)
        speeds = speed_profile(
            max(distance, 0.2),
            v_start,
            cruise_kmh * KMH * speed_factor,
            end_kmh * KMH,
            p.accel_mps2 * speed_factor,
            p.decel_mps2 * speed_factor,
        )
        if p.oscillation > 0:
            speeds = speeds + self._oscillation(speeds, p.oscillation)
        n = len(speeds)
        heights = np.full(n, self.plan.height)
        if height_to is not None:
            lift_n = self._n(max(abs(height_to - self.plan.height) / lift_mps, 0.8))
            start = round(lift_start * n)
            if wait_for_boom and start + lift_n > n:
                speeds = np.concatenate([speeds, np.zeros(start + lift_n - n)])
                n = len(speeds)
            heights = _transition(self.plan.height, height_to, n, start, lift_n)
        angles = np.full(n, self.plan.angle)
        if angle_to is not None:
            angles = _transition(self.plan.angle, angle_to, n, round(0.1 * n), self._n(angle_s))
        ground = _transition(self.plan.ground, ground_to, n, round(0.6 * n), max(1, round(0.4 * n)))
        sel = np.full(n, _F if direction > 0 else _R)
        if next_selector is not None and end_kmh == 0.0:
            slow = speeds < p.shift_early_kmh * KMH
            moving_fast = np.flatnonzero(~slow)
            tail_start = moving_fast[-1] + 1 if len(moving_fast) else n
            sel[tail_start:] = next_selector
        self.plan.add(
            n,
            velocity=direction * speeds,
            selector=sel,
            height=heights,
            angle=angles,
            ground=ground,
        )

    def _oscillation(self, speeds: FloatArray, share: float) -> FloatArray:
        """Untuned drive control: the speed hunts after each acceleration."""
        out = np.zeros_like(speeds)
        accel = np.diff(speeds, prepend=speeds[0])
        ends = np.flatnonzero((accel[:-1] > 1e-4) & (accel[1:] <= 1e-4)) + 1
        for end in ends:
            t = np.arange(len(speeds) - end) * DT
            out[end:] += share * speeds[end] * np.exp(-t / 1.2) * np.sin(2 * np.pi * 0.8 * t)
        # never reverse the direction of travel, and stop where the plan stops
        return np.where(speeds > 0.3, out, 0.0)

    # --- the working segments ---------------------------------------------------------------
    def dig(self, ctx: CycleContext, *, duration: float, fill: float) -> None:
        """Push into the heap and crowd the bucket (LOADING); `fill` = share of the full payload."""
        p, rng, plan = ctx.profile, self.rng, self.plan
        wet = ctx.material == "wet"
        n = self._n(duration)
        t = np.arange(n) * DT
        entry = abs(plan.velocity)
        # penetration: the heap stops the machine; crowd strokes loosen it and let it creep on
        velocity = entry * np.exp(-t / (0.45 * self._vary(ctx)))
        push_n = p.push_share * plan.params.max_traction_n * self._vary(ctx, 0.5)
        # the heap's resistance, and so the push the driver can put on, grows with the depth
        depth = np.cumsum(velocity) * DT
        build_up = np.clip(depth / rng.uniform(0.15, 0.45), 0.0, 1.0)
        throttle = 1.0 + 0.06 * np.sin(
            2 * np.pi * rng.uniform(0.6, 1.5) * t + rng.uniform(0, 2 * np.pi)
        )
        # the driver keeps at least the traction that rolling needs (a lot on soft ground)
        rolling_n = ctx.rolling_resistance * (plan.params.vehicle_mass_kg + plan.payload) * GRAVITY
        shaped = np.maximum(build_up * build_up * (3 - 2 * build_up), 0.05)
        push = np.maximum(push_n * shaped, rolling_n + 0.05 * push_n) * throttle
        strokes = int(rng.integers(p.crowd_strokes[0], p.crowd_strokes[1] + 1))
        window_start, window_end = 0.15 * n, 0.9 * n
        slot = (window_end - window_start) / strokes
        angle0, angle1 = plan.angle, plan.angle + (44.0 - plan.angle) * fill + rng.normal(0, 2.0)
        angles = np.full(n, angle0)
        bucket_dig = np.zeros(n)
        boom_dig = np.zeros(n)
        breakout = (
            p.breakout_bar
            * plan.params.dig_pressure_scale
            * (1.15 if wet else 1.0)
            * self._vary(ctx)
        )
        for j in range(strokes):
            length = max(4, round(slot * rng.uniform(0.55, 0.85)))
            start = round(window_start + j * slot + rng.uniform(0, 0.1) * slot)
            stop = min(n, start + length)
            shape = np.sin(np.pi * (np.arange(stop - start) + 0.5) / length) ** 2
            peak = breakout * (1.0 if j == 0 else rng.uniform(0.55, 0.9))
            bucket_dig[start:stop] += peak * shape
            boom_dig[start:stop] += 0.3 * peak * shape
            velocity[start:stop] += rng.uniform(0.05, 0.2) * (1.5 if j == 0 else 1.0) * shape
            push[start:stop] *= 1.0 - 0.2 * shape
            a_from = angle0 + (angle1 - angle0) * j / strokes
            a_to = angle0 + (angle1 - angle0) * (j + 1) / strokes
            angles[start:] = a_from + (a_to - a_from) * np.concatenate(
                [ease(stop - start), np.ones(n - stop)]
            )
        # release the push once the bucket is full, and come to rest before backing out
        release = self._n(rng.uniform(0.4, 0.8))
        push[-release:] *= 1.0 - 0.85 * ease(release)
        velocity[-release:] *= 1.0 - ease(release)
        velocity[-1] = 0.0
        bucket_dig += (
            plan.params.heap_reaction_bar_per_n * push
        )  # the heap's reaction to the push on the cutting edge
        progress = (angles - angle0) / max(angle1 - angle0, 1e-6)
        penetration = 1.0 - np.exp(-t / 0.8)
        fill_shape = 0.25 * penetration + 0.75 * np.clip(progress, 0.0, 1.0)
        fill_shape /= max(fill_shape[-1], 1e-6)
        payload = plan.payload + (ctx.payload_kg * fill - plan.payload) * np.clip(fill_shape, 0, 1)
        payload = np.maximum(payload, plan.payload)
        heights = _transition(
            plan.height, plan.height + rng.uniform(0.2, 0.6) * fill, n, n // 3, n // 2
        )
        ground = _transition(plan.ground, 0.0, n, 0, max(1, round(slot)))
        plan.add(
            n,
            velocity=velocity,
            push=push,
            selector=_F,
            height=heights,
            ground=ground,
            boom_dig=boom_dig,
            angle=angles,
            bucket_dig=bucket_dig,
            payload=payload,
            phase=Phase.LOADING,
        )

    def unload(self, ctx: CycleContext) -> None:
        """Dump into the truck and roll the bucket back (UNLOADING)."""
        p, rng, plan = ctx.profile, self.rng, self.plan
        wet = ctx.material == "wet"
        tf = ctx.time_factor * (1.1 if wet else 1.0)
        portions = int(rng.integers(p.dump_portions[0], p.dump_portions[1] + 1))
        angle_dump = rng.uniform(-50.0, -40.0)
        angles: list[FloatArray] = []
        current = plan.angle
        for j in range(portions):
            target = current + (angle_dump - current) / (portions - j)
            angles.append(current + (target - current) * ease(self._n(p.dump_s * tf / portions)))
            current = target
            if j < portions - 1:
                angles.append(np.full(self._n(rng.uniform(0.1, 0.3)), current))
        hold = np.full(self._n(rng.uniform(0.05, 0.3)), current)
        if (
            wet and rng.random() < 0.5
        ) or rng.random() < p.hesitate_prob:  # shake the sticky rest out
            ts = np.arange(self._n(0.6)) * DT
            hold = np.concatenate([hold, current + 4.0 * np.sin(2 * np.pi * 2.5 * ts)])
        angles.append(hold)
        dump = np.concatenate(angles)
        back_to = rng.uniform(15.0, 40.0)
        ret = current + (back_to - current) * ease(self._n(p.return_s * tf))
        angle = np.concatenate([dump, ret])
        n = len(angle)
        # material flows out between these angles (later when wet: it sticks)
        out_from, out_to = (0.0, -40.0) if wet else (10.0, -32.0)
        out = np.clip((out_from - angle) / (out_from - out_to), 0.0, 1.0)
        out = np.maximum.accumulate(out * out * (3 - 2 * out))
        payload = plan.payload * (1.0 - out)
        payload[len(dump) :] = 0.0
        # creeping up to the truck at first; some drivers back off while still rolling back
        velocity = np.zeros(n)
        if rng.random() < 0.5:
            creep_n = min(n, max(len(dump) // 2, 50))
            creep = np.sin(np.pi * (np.arange(creep_n) + 0.5) / creep_n) ** 2
            velocity[:creep_n] = rng.uniform(0.05, 0.2) * creep
        selector = np.full(n, plan.selector)
        if rng.random() < p.reverse_in_return:
            back_n = len(ret) // 2
            selector[n - back_n :] = _R
            v_back = min(
                rng.uniform(0.3, 0.6) * p.reverse_kmh * KMH, p.accel_mps2 * back_n * DT / 1.5
            )
            velocity[n - back_n :] = -v_back * ease(back_n)
        end_stop = np.zeros(n)
        stop_at = int(np.argmin(dump))
        k = min(5, n - stop_at)  # the bucket hits its dump end stop
        end_stop[stop_at : stop_at + k] = -rng.uniform(20.0, 60.0) * np.hanning(7)[1 : 1 + k]
        heights = _transition(plan.height, plan.height + rng.uniform(0.0, 0.12), n, 0, len(dump))
        plan.add(
            n,
            velocity=velocity,
            selector=selector,
            height=heights,
            angle=angle,
            bucket_dig=end_stop,
            payload=payload,
            phase=Phase.UNLOADING,
        )

    # --- one whole cycle --------------------------------------------------------------------
    def truck_run(
        self,
        ctx: CycleContext,
        *,
        wait: bool | None = None,
        cruise_factor: float = 1.0,
        lift_start: float | None = None,
    ) -> None:
        """Reverse-out end to the truck, lifting; optional wait; dump; reverse away.

        None arguments are drawn from the driver's profile (the classic behaviour);
        cycle variants (domains.py) fix them: `wait` for the truck, a carry's
        `cruise_factor` on the driver's speed and share of the run before lifting.
        """
        p, rng = ctx.profile, self.rng
        wait_for_truck = rng.random() < p.pause_prob * 0.5 if wait is None else wait
        if wait_for_truck and rng.random() < 0.6:  # most wait at the turning point, boom at carry
            self.paused, wait_for_truck = True, False
            self.stand(rng.uniform(*p.pause_s), _N if rng.random() < p.neutral_prob else None)
        self.shift(ctx, _F)
        self.move(
            ctx,
            +1,
            ctx.truck_run_m,
            p.forward_kmh * 0.9 * cruise_factor,
            height_to=rng.uniform(3.0, 3.3) * self.plan.params.height_scale,
            lift_start=p.lift_start * self._vary(ctx) if lift_start is None else lift_start,
            lift_mps=p.lift_mps * self._vary(ctx),
            angle_to=rng.uniform(42.0, 50.0),
            next_selector=_N if rng.random() < p.neutral_prob else None,
            wait_for_boom=True,
        )
        if (
            rng.random() < p.hesitate_prob
        ):  # stopped short: inch forward, maybe overshoot and back up
            self.shift(ctx, _F)
            self.move(ctx, +1, rng.uniform(0.4, 1.5), 2.5)
            if rng.random() < 0.4:
                self.shift(ctx, _R)
                self.move(ctx, -1, rng.uniform(0.2, 0.6), 2.0, next_selector=_F)
        if wait_for_truck:  # the others wait at the truck with the boom up, not for long
            self.paused = True
            self.stand(0.4 * rng.uniform(*p.pause_s), _N if rng.random() < p.neutral_prob else None)
        self.stand(rng.uniform(0.1, 0.5) * ctx.time_factor)
        self.unload(ctx)
        self.shift(ctx, _R)
        self.move(
            ctx,
            -1,
            ctx.reverse_truck_m,
            p.reverse_kmh,
            height_to=H_GROUND + rng.uniform(0.2, 0.5),
            lift_start=rng.uniform(0.05, 0.3),
            lift_mps=rng.uniform(0.5, 0.8),
            angle_to=rng.uniform(5.0, 15.0),
            angle_s=1.5,
            next_selector=_F,
        )

    def heap_run(
        self,
        ctx: CycleContext,
        *,
        wait: bool | None = None,
        redig: bool | None = None,
        lift_while_reversing: bool | None = None,
    ) -> None:
        """Approach, dig (maybe re-dig), reverse out of the heap.

        None arguments are drawn from the driver's profile (the classic behaviour);
        cycle variants fix them.
        """
        p, rng = ctx.profile, self.rng
        entry = p.heap_entry_kmh * self._vary(ctx)
        ground_to = 1.0 if rng.random() < 0.8 else 0.0
        pause = rng.random() < p.pause_prob * 0.5 if wait is None else wait
        if pause:  # waiting for the truck to come back
            self.paused = True
            self.stand(rng.uniform(*p.pause_s), _N if rng.random() < p.neutral_prob else None)
        self.shift(ctx, _F)
        distance = ctx.heap_distance_m
        if rng.random() < p.hesitate_prob:  # stop before the heap, then go in
            short = min(distance - 1.0, rng.uniform(1.5, 3.0))
            self.move(
                ctx, +1, distance - short, p.forward_kmh, height_to=H_GROUND + 0.1, lift_mps=0.6
            )
            self.stand(rng.uniform(0.3, 1.5))
            distance = short
        self.move(
            ctx,
            +1,
            distance,
            p.forward_kmh,
            end_kmh=entry,
            height_to=H_GROUND,
            lift_mps=0.6,
            angle_to=PHI_FLAT + rng.uniform(-2.0, 3.0),
            ground_to=ground_to,
        )
        load_s = p.load_s * ctx.time_factor * (1.1 if ctx.material == "wet" else 1.0)
        if rng.random() < p.redig_prob if redig is None else redig:
            self.redig = True
            first = rng.uniform(0.45, 0.7)
            self.dig(ctx, duration=load_s * rng.uniform(0.6, 0.8), fill=first)
            self.shift(ctx, _R)
            back = rng.uniform(0.8, 2.0)
            self.move(ctx, -1, back, 4.0, next_selector=_F)
            self.shift(ctx, _F)
            self.move(ctx, +1, back + 0.2, 4.0, end_kmh=entry * 0.6)
            self.dig(ctx, duration=load_s * rng.uniform(0.5, 0.7), fill=1.0)
        else:
            self.dig(ctx, duration=load_s, fill=1.0)
        self.shift(ctx, _R)
        lift_now = (
            rng.random() < p.lift_while_reversing
            if lift_while_reversing is None
            else lift_while_reversing
        )
        self.move(
            ctx,
            -1,
            ctx.reverse_out_m,
            p.reverse_kmh,
            height_to=self.plan.height
            + (rng.uniform(0.8, 1.5) if lift_now else rng.uniform(0.1, 0.3)),
            lift_start=0.3,
            lift_mps=p.lift_mps,
            angle_to=rng.uniform(42.0, 50.0),
            angle_s=0.8,
            next_selector=_F,
        )

    def reposition(self, ctx: CycleContext) -> None:
        """Drive somewhere else first (e.g. to another face of the heap): travel only."""
        p, rng = ctx.profile, self.rng
        self.shift(ctx, _F)
        self.move(ctx, +1, rng.uniform(4.0, 12.0), p.forward_kmh, next_selector=_R)
        self.shift(ctx, _R)
        self.move(ctx, -1, rng.uniform(3.0, 8.0), p.reverse_kmh, next_selector=_F)

    # --- work that is no Y cycle (cycle variants of domains.py); all of it TRAVEL -------------
    def level(self, ctx: CycleContext) -> None:
        """Level the yard: bucket flat on the ground, boom floating, forward and back passes.

        TRAVEL by the phase definitions although the selector is forward and the drive
        pressure is up (the bucket's edge drags material): no heap, no crowding, bucket
        pressure near zero. A hard negative for loading.
        """
        p, rng, plan = ctx.profile, self.rng, self.plan
        self.shift(ctx, _F)
        self.move(
            ctx,
            +1,
            rng.uniform(3.0, 8.0),
            p.forward_kmh * 0.7,
            height_to=H_GROUND,
            lift_mps=0.6,
            angle_to=rng.uniform(-8.0, 0.0),
            ground_to=rng.uniform(0.7, 1.0),
        )
        passes = int(rng.integers(2, 7))
        for j in range(passes):
            direction = +1 if j % 2 == 0 else -1
            self.shift(ctx, _F if direction > 0 else _R)
            speeds = speed_profile(
                rng.uniform(4.0, 12.0),
                abs(plan.velocity),
                rng.uniform(3.0, 7.0) * KMH,
                0.0,
                p.accel_mps2 * 0.6,
                p.decel_mps2,
            )
            n = len(speeds)
            # the edge shears the ground: extra resistance as a rolling coefficient, capped so
            # that drag and rolling together stay within the adhesion limit
            drag = min(rng.uniform(0.1, 0.3), 0.55 - ctx.rolling_resistance) * (
                1.0 + 0.15 * np.sin(2 * np.pi * rng.uniform(0.2, 0.6) * np.arange(n) * DT)
            )
            ripple = rng.uniform(1.0, 4.0) * np.sin(
                2 * np.pi * rng.uniform(0.5, 1.5) * np.arange(n) * DT + rng.uniform(0, 6.3)
            )
            plan.add(
                n,
                velocity=direction * speeds,
                selector=_F if direction > 0 else _R,
                height=H_GROUND + 0.02 * np.sin(np.linspace(0, np.pi * rng.uniform(1, 4), n)),
                ground=plan.ground,
                angle=plan.angle + rng.normal(0.0, 0.5) * np.linspace(0, 1, n),
                bucket_dig=-rng.uniform(1.0, 6.0) + ripple,  # edge pressed onto the ground
                payload=0.0,
                drag=np.maximum(drag, 0.0),
            )
        self.shift(ctx, _R)
        self.move(
            ctx,
            -1,
            rng.uniform(2.0, 6.0),
            p.reverse_kmh * 0.7,
            height_to=H_GROUND + rng.uniform(0.3, 0.6),
            lift_mps=0.5,
            angle_to=rng.uniform(5.0, 15.0),
            next_selector=_F,
        )

    def idle(self, ctx: CycleContext) -> None:
        """Standstill 10-60 s: idling in neutral, or held on the brake in gear."""
        rng = self.rng
        selector = _N if rng.random() < 0.6 else (self.plan.selector or _F)
        self.stand(rng.uniform(10.0, 60.0), selector)

    def road_travel(self, ctx: CycleContext) -> None:
        """Drive 150-600 m at road speed with the bucket carried (rolled back, boom low)."""
        p, rng = ctx.profile, self.rng
        self.shift(ctx, _F)
        self.move(
            ctx,
            +1,
            rng.uniform(150.0, 600.0),
            max(p.forward_kmh * 1.6, rng.uniform(15.0, 25.0)),
            height_to=H_GROUND + rng.uniform(0.3, 0.7) * self.plan.params.height_scale,
            lift_mps=0.4,
            angle_to=rng.uniform(42.0, 50.0),
            next_selector=_N if rng.random() < 0.5 else None,
        )
        self.stand(rng.uniform(1.0, 5.0))
