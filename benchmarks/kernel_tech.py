"""Which technology for the per-sample kernels: one real kernel, measured every way.

    .venv/bin/python benchmarks/kernel_tech.py [--samples 180000] [--runs 5]

The kernel is the energy account (core/energy.RegenAccount.update with its shaft model,
core/energy.shaft_step): a sequential state machine over samples with floats, branches,
a square root, optional values and an event (a cycle closing), the shape of most of the
per-sample core (monitor, guard hysteresis, supervisor, strategy). It is written once
more here as a kernel over arrays with its state explicit, in plain Python, and run:

- spec: RegenAccount.update, one call a sample (what the pipeline does today);
- kernel, pure Python: the array kernel, interpreted, on numpy arrays and on lists;
- kernel, numba: the same function under numba.njit (needs `pip install numba`), over all
  samples in one call (replay) and one sample a call (live: the dispatch overhead);

with its answers checked against the spec bit for bit, and the costs a service pays for
numba: the import, the first compilation, the cached load in a fresh process, the RSS.
Each figure is a median of --runs in this run; ratios are against the spec in this run.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from can_gateway.core.energy import (  # noqa: E402
    GRAVITY_MPS2,
    LOADER_SHAFT,
    PAPER_MACHINE,
    RAD_PER_RPM,
    TYPICAL_FRICTION,
    RegenAccount,
)

PHASES = ("travel", "loading", "unloading", "unknown")

# The kernel: state in, state out, one row per sample. NaN stands for "none yet" in the
# state; the optional inputs carry their own `given` flags (None and NaN differ in the spec).
KERNEL = """
def account(t, phase, regen, speed, speed_given, limit, limit_given, rpm, rpm_given,
            state, params, cycle_kj_out, finished_out):
    (cycle_j, total_j, last_t, last_speed, last_phase, omega, cycle_start) = (
        state[0], state[1], state[2], state[3], state[4], state[5], state[6])
    (mass, friction, chain, max_gap, j, w_work, w_max, aux, fmep0, fmep_k, disp, tau,
     g, rad_per_rpm, work_rpm) = (
        params[0], params[1], params[2], params[3], params[4], params[5], params[6],
        params[7], params[8], params[9], params[10], params[11], params[12], params[13],
        params[14])
    for i in range(len(t)):
        ti = t[i]
        ph = phase[i]
        finished_out[i] = math.nan
        if ph == 1 and last_phase == last_phase and last_phase != 1.0:
            finished_out[i] = cycle_j
            cycle_j = 0.0
            cycle_start = ti
        last_phase = float(ph)
        if not math.isfinite(ti):
            cycle_kj_out[i] = cycle_j
            continue
        sp = speed[i]
        has_speed = speed_given[i] and math.isfinite(sp)
        lim = limit[i]
        has_limit = limit_given[i] and math.isfinite(lim)
        if has_limit:
            lim = max(0.0, lim)
        dt = ti - last_t if last_t == last_t else 0.0
        if 0.0 < dt <= max_gap:
            offered = 0.0
            if not regen[i]:
                pass
            elif has_speed and last_speed == last_speed:
                decel = (abs(last_speed) - abs(sp)) / dt
                mid = 0.5 * (abs(last_speed) + abs(sp))
                # braking_wheel_power_w: what braking takes beyond rolling resistance
                excess = decel - friction * g
                wheel = 0.0 if excess <= 0.0 or mass <= 0.0 else mass * excess * abs(mid)
                offered = wheel * chain
                if has_limit:
                    offered = min(offered, lim)
            elif not speed_given[i] and has_limit:
                offered = lim
            w = omega if omega == omega else w_work
            if regen[i] and rpm_given[i] and math.isfinite(rpm[i]):
                ref = rpm[i] * rad_per_rpm
            else:
                ref = w_work
            ref = min(max(ref, w_work), w_max)
            r = w / rad_per_rpm
            fmep = fmep0 + fmep_k * (r - work_rpm) / 1e3
            load = aux + max(0.0, fmep) * disp / (4.0 * math.pi) * w
            dts = max(0.0, dt)
            done = False
            if w > ref:
                taken = min(max(0.0, offered), load)
                fuel = 0.0
                above = 0.5 * j * (w * w - ref * ref)
                deficit = (load - taken) * dts
                if deficit > above and dts > 0:
                    omega = ref
                    done = True
            else:
                wanted = j * w * (ref - w) / tau + load
                taken = min(max(0.0, offered), max(0.0, wanted))
                fuel = max(0.0, wanted - taken)
            if not done:
                sq = w * w + 2.0 * (fuel + taken - load) * dts / j
                omega = min(max(math.sqrt(max(sq, 0.0)), w_work), w_max)
            cycle_j += taken * dt
            total_j += taken * dt
        if not speed_given[i] or has_speed:
            last_t = ti
            last_speed = sp if has_speed else math.nan
        cycle_kj_out[i] = cycle_j
    state[0] = cycle_j
    state[1] = total_j
    state[2] = last_t
    state[3] = last_speed
    state[4] = last_phase
    state[5] = omega
    state[6] = cycle_start
"""


INPUTS = ("t", "phase", "regen", "speed", "speed_given", "limit", "limit_given", "rpm", "rpm_given")


def kernel_params() -> np.ndarray:
    s = LOADER_SHAFT
    p = PAPER_MACHINE
    return np.array(
        [
            p.loaded_mass_kg,
            TYPICAL_FRICTION,
            p.regen_chain_efficiency,
            0.5,
            s.inertia_kgm2,
            s.working_omega,
            s.max_omega,
            s.aux_power_w,
            s.fmep_pa_at_working,
            s.fmep_pa_per_krpm,
            s.displacement_m3,
            s.time_constant_s,
            GRAVITY_MPS2,
            RAD_PER_RPM,
            s.working_speed_rpm,
        ]
    )


def new_state() -> np.ndarray:
    return np.array([0.0, 0.0, math.nan, math.nan, math.nan, math.nan, math.nan])


def inputs(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A plausible decisions stream: 38 s Y cycles, speed swings, regen in bursts, gaps."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.02 + 1.0e6
    t[rng.random(n) < 0.001] += 0.7  # a few gaps beyond max_gap
    t = np.maximum.accumulate(t)
    cycle = (np.arange(n) * 0.02) % 38.0
    phase = np.select([cycle < 12, cycle < 20, cycle < 30], [1, 0, 2], 0).astype(np.int64)
    phase[rng.random(n) < 0.01] = 3
    speed = np.abs(np.sin(np.arange(n) * 0.02 / 3.0)) * 4.0 + rng.normal(0, 0.05, n)
    speed_given = rng.random(n) > 0.02
    regen = (np.sin(np.arange(n) * 0.02 / 1.3) > 0.3) & speed_given
    limit = np.full(n, 40_000.0)
    rpm = np.where(regen, 1900.0 + 200 * np.sin(np.arange(n) * 0.01), math.nan)
    return {
        "t": t,
        "phase": phase,
        "regen": regen,
        "speed": speed,
        "speed_given": speed_given,
        "limit": limit,
        "limit_given": np.ones(n, dtype=bool),
        "rpm": rpm,
        "rpm_given": regen.copy(),
    }


def spec(x: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
    """(cycle kJ after each sample, finished cycles' J (NaN: none), seconds) by the spec."""
    account = RegenAccount()
    n = len(x["t"])
    cyc = np.empty(n)
    fin = np.full(n, math.nan)
    rows = list(
        zip(
            x["t"].tolist(),
            [PHASES[p] for p in x["phase"].tolist()],
            x["regen"].tolist(),
            x["speed"].tolist(),
            x["speed_given"].tolist(),
            x["rpm"].tolist(),
            x["rpm_given"].tolist(),
            strict=True,
        )
    )
    limit = float(x["limit"][0])
    start = time.perf_counter()
    for i, (t, phase, regen, speed, given, rpm, rpm_given) in enumerate(rows):
        done = account.update(
            t, phase, regen, speed if given else None, limit, rpm if rpm_given else None
        )
        if done is not None:
            fin[i] = done
        cyc[i] = account.cycle_energy_j
    return cyc, fin, time.perf_counter() - start


def run_kernel_lists(fn, x: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
    n = len(x["t"])
    cyc = [0.0] * n
    fin = [0.0] * n
    state = new_state().tolist()
    params = kernel_params().tolist()
    args = [x[k].tolist() for k in INPUTS]
    start = time.perf_counter()
    fn(*args, state, params, cyc, fin)
    wall = time.perf_counter() - start
    return np.asarray(cyc), np.asarray(fin), wall


def run_kernel(
    fn, x: dict[str, np.ndarray], per_call: bool = False
) -> tuple[np.ndarray, np.ndarray, float]:
    n = len(x["t"])
    cyc = np.empty(n)
    fin = np.empty(n)
    state = new_state()
    params = kernel_params()
    args = [x[k] for k in INPUTS]
    start = time.perf_counter()
    if per_call:
        views = [[a[i : i + 1] for a in args] for i in range(n)]
        outs = [(cyc[i : i + 1], fin[i : i + 1]) for i in range(n)]
        start = time.perf_counter()
        for v, (c, f) in zip(views, outs, strict=True):
            fn(*v, state, params, c, f)
    else:
        fn(*args, state, params, cyc, fin)
    return cyc, fin, time.perf_counter() - start


def same(a: tuple[np.ndarray, np.ndarray, float], b: tuple[np.ndarray, np.ndarray, float]) -> bool:
    return bool(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1], equal_nan=True))


CHILD = """
import time, sys
t0 = time.perf_counter()
import numpy as np
t1 = time.perf_counter()
import numba
t2 = time.perf_counter()
sys.path.insert(0, sys.argv[1])
import account_kernel
fn = numba.njit(cache=True)(account_kernel.account)
a = np.zeros(1); b = np.zeros(1, dtype=np.int64); c = np.zeros(1, dtype=np.bool_)
st = np.full(7, np.nan); p = np.ones(15)
fn(a, b, c, a, c, a, c, a, c, st, p, np.zeros(1), np.zeros(1))
t3 = time.perf_counter()
# VmHWM: this program's own peak (ru_maxrss would carry the forking parent's over exec)
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1]
print(t1 - t0, t2 - t1, t3 - t2, int(hwm) / 1024)
"""


def numba_costs(cache_dir: Path) -> list[float]:
    """(numpy import s, numba import s, first call s, peak RSS MB) in a fresh process."""
    kernel_file = cache_dir / "account_kernel.py"
    kernel_file.write_text("import math\n" + KERNEL)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir / "cache"))
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(cache_dir)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return [float(v) for v in out]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=180_000, help="one machine hour at 50 Hz")
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    x = inputs(args.samples)
    n = args.samples
    ns: dict[str, object] = {"math": math}
    exec(compile(KERNEL, "kernel", "exec"), ns)
    pure = ns["account"]
    print(
        f"{n} samples, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )
    reference = spec(x)
    ok = same(reference, run_kernel(pure, x)) and same(reference, run_kernel_lists(pure, x))
    print(f"kernel (pure Python, arrays and lists) == spec, bit for bit: {'yes' if ok else 'NO'}")
    try:
        import numba
    except ImportError:
        numba = None
        print("numba: not installed (pip install numba), its rows left out")
    rows: dict[str, list[float]] = {
        "spec (RegenAccount.update a sample)": [],
        "kernel, pure Python on arrays": [],
        "kernel, pure Python on lists": [],
    }
    fast = None
    if numba is not None:
        fast = numba.njit(cache=False)(pure)
        start = time.perf_counter()
        ok_numba = same(reference, run_kernel(fast, x))
        print(
            f"kernel (numba {numba.__version__}) == spec, bit for bit: {'yes' if ok_numba else 'NO'}"
            f" (compile + first run {time.perf_counter() - start:.2f} s)"
        )
        ok = ok and ok_numba
        rows["kernel, numba, all samples a call"] = []
        rows["kernel, numba, one sample a call"] = []
    for _ in range(args.runs):
        rows["spec (RegenAccount.update a sample)"].append(spec(x)[2])
        rows["kernel, pure Python on arrays"].append(run_kernel(pure, x)[2])
        rows["kernel, pure Python on lists"].append(run_kernel_lists(pure, x)[2])
        if fast is not None:
            rows["kernel, numba, all samples a call"].append(run_kernel(fast, x)[2])
            rows["kernel, numba, one sample a call"].append(run_kernel(fast, x, per_call=True)[2])
    base = statistics.median(rows["spec (RegenAccount.update a sample)"])
    print(f"\n{'':40} {'median s':>9} {'us/sample':>10} {'vs spec':>8}")
    for name, walls in rows.items():
        m = statistics.median(walls)
        print(f"{name:40} {m:9.3f} {m / n * 1e6:10.3f} {base / m:7.1f}x")
    if numba is not None:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            cold = numba_costs(Path(tmp))
            warm = [numba_costs(Path(tmp)) for _ in range(3)]
        med = [statistics.median(w[k] for w in warm) for k in range(4)]
        print(
            f"\nnumba in a fresh process: numpy import {med[0]:.2f} s, numba import {med[1]:.2f} s;"
            f" first call compiling {cold[2]:.2f} s, from the on-disk cache {med[2]:.2f} s;"
            f" peak RSS {med[3]:.0f} MB (numpy and numba imported, one kernel compiled)"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
