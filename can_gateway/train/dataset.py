"""Training and test data: simulate, filter each recording causally, window, then split.

Order matters and is the paper's: each `simulate()` output is one continuous
recording, so it is filtered as a whole (causally, as the gateway will), then
cut into windows, and only then split. The split is by cycle and by driver,
never by random windows (neighbouring windows at 50 Hz are near copies):

- pool: `pool_cycles` cycles of the four paper drivers (experienced,
  aggressive, untuned, senior), seed `seed`; 80/20 by cycle into train and
  validation (validation drives early stopping and learning-rate decay).
- test_seeds: `test_cycles` cycles of the same four drivers from another seed.
- heldout_driver: `heldout_cycles` cycles of `heldout_driver` only ("novice" by
  default), a third seed. The paper's data had no novice; a driver who hesitates
  and corrects is the style the model has never seen and the hardest on phase
  boundaries, so holding it out tests generalisation honestly.

A window belongs to a split only if its first and last samples do (windows that
straddle a train/validation cycle boundary are dropped, so no sample is shared).
Normalisation statistics come from the training cycles' samples only. The
input envelope (can_gateway.core.ood, the sidecar's `input_envelope`) comes
from the whole pool (train + validation: the data the model was fitted and
selected on), as one continuous recording; `training_envelope` computes it.

Simulated recordings are cached as .npz (keyed by the data configuration), so
the matrix simulates once.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from can_gateway.core.features import (
    FeatureSpec,
    Normaliser,
    filtered_inputs,
    make_windows,
    window_labels,
)
from can_gateway.core.signals import INPUT_SIGNALS

PAPER_DRIVERS = ("experienced", "aggressive", "untuned", "senior")
CACHE_FORMAT = 1


class SimulationLike(Protocol):
    t: npt.NDArray[Any]
    signals: npt.NDArray[Any]
    phase: npt.NDArray[Any]
    phase_clean: npt.NDArray[Any]
    cycle: npt.NDArray[Any]
    driver: npt.NDArray[Any]


@dataclass(frozen=True)
class Recording:
    """One continuous recording (a `simulate()` output) as plain arrays."""

    t: npt.NDArray[np.float64]
    signals: npt.NDArray[np.float64]  # (N, 5) physical, INPUT_SIGNALS order
    phase: npt.NDArray[np.int64]  # training labels (may carry label noise)
    phase_clean: npt.NDArray[np.int64]  # true labels, used for scoring
    cycle: npt.NDArray[np.int64]
    driver: npt.NDArray[np.int64]

    @classmethod
    def from_simulation(cls, sim: SimulationLike) -> Recording:
        return cls(
            t=np.asarray(sim.t, dtype=np.float64),
            signals=np.asarray(sim.signals, dtype=np.float64),
            phase=np.asarray(sim.phase, dtype=np.int64),
            phase_clean=np.asarray(sim.phase_clean, dtype=np.int64),
            cycle=np.asarray(sim.cycle, dtype=np.int64),
            driver=np.asarray(sim.driver, dtype=np.int64),
        )

    def __len__(self) -> int:
        return len(self.t)

    def arrays(self, prefix: str) -> dict[str, npt.NDArray[Any]]:
        return {f"{prefix}.{k}": v for k, v in asdict(self).items()}

    @classmethod
    def from_arrays(cls, arrays: Any, prefix: str) -> Recording:
        names = ("t", "signals", "phase", "phase_clean", "cycle", "driver")
        return cls(**{k: np.asarray(arrays[f"{prefix}.{k}"]) for k in names})


def simulator_fingerprint() -> str:
    sim_dir = Path(__file__).resolve().parents[1] / "sim"
    h = hashlib.sha256()
    for path in sorted(sim_dir.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class DataConfig:
    pool_cycles: int = 120
    test_cycles: int = 30
    heldout_cycles: int = 20
    seed: int = 1
    heldout_driver: str = "novice"
    val_fraction: float = 0.2
    label_noise: float = 0.0  # mislabelled share in the training pool (the paper's robustness test)

    @property
    def test_seed(self) -> int:
        return self.seed + 101

    @property
    def heldout_seed(self) -> int:
        return self.seed + 202

    @property
    def train_drivers(self) -> tuple[str, ...]:
        return tuple(d for d in PAPER_DRIVERS if d != self.heldout_driver)

    def key(self) -> str:
        """Cache key: this configuration and the simulator's source (a changed simulator re-simulates)."""
        blob = json.dumps(
            {"format": CACHE_FORMAT, "sim": simulator_fingerprint(), **asdict(self)}, sort_keys=True
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def describe(self) -> dict[str, Any]:
        return {
            "source": "can_gateway.sim.simulate (physical wheel-loader + driver simulator, 50 Hz)",
            "simulator_fingerprint": simulator_fingerprint(),
            "pool": {
                "cycles": self.pool_cycles,
                "seed": self.seed,
                "drivers": list(self.train_drivers),
                "label_noise": self.label_noise,
                "split": f"{1 - self.val_fraction:.0%}/{self.val_fraction:.0%} train/validation by cycle",
            },
            "test_seeds": {
                "cycles": self.test_cycles,
                "seed": self.test_seed,
                "drivers": list(self.train_drivers),
            },
            "heldout_driver": {
                "cycles": self.heldout_cycles,
                "seed": self.heldout_seed,
                "drivers": [self.heldout_driver],
            },
        }


@dataclass(frozen=True)
class Recordings:
    pool: Recording
    test_seeds: Recording
    heldout_driver: Recording


def simulate_recordings(cfg: DataConfig, simulate: Any = None) -> Recordings:
    if simulate is None:
        from can_gateway.sim import simulate
    pool = simulate(
        cfg.pool_cycles, cfg.seed, drivers=cfg.train_drivers, label_noise=cfg.label_noise
    )
    test = simulate(cfg.test_cycles, cfg.test_seed, drivers=cfg.train_drivers)
    held = simulate(cfg.heldout_cycles, cfg.heldout_seed, drivers=(cfg.heldout_driver,))
    return Recordings(*(Recording.from_simulation(r) for r in (pool, test, held)))


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "can-gateway" / "datasets"


def load_recordings(
    cfg: DataConfig, cache_dir: Path | None = None, simulate: Any = None
) -> Recordings:
    """Simulated recordings for `cfg`, from the cache when present (written on first use)."""
    cache_dir = default_cache_dir() if cache_dir is None else cache_dir
    path = cache_dir / f"recordings-{cfg.key()}.npz"
    if path.exists():
        with np.load(path) as z:
            return Recordings(
                *(Recording.from_arrays(z, n) for n in ("pool", "test_seeds", "heldout_driver"))
            )
    recs = simulate_recordings(cfg, simulate)
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    arrays: dict[str, Any] = {
        **recs.pool.arrays("pool"),
        **recs.test_seeds.arrays("test_seeds"),
        **recs.heldout_driver.arrays("heldout_driver"),
    }
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return recs


@dataclass(frozen=True)
class WindowSet:
    """Windows of one split: inputs (M, W, 5) float32, labels, and where each window ends."""

    x: npt.NDArray[np.float32]
    y: npt.NDArray[np.int64]
    t: npt.NDArray[np.float64]  # time of the labelled sample
    cycle: npt.NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.y)

    def class_shares(self) -> list[float]:
        counts = np.bincount(self.y, minlength=3)
        return (counts / max(1, counts.sum())).round(4).tolist()


@dataclass(frozen=True)
class SplitData:
    spec: FeatureSpec
    train: WindowSet
    val: WindowSet
    tests: dict[str, WindowSet]
    description: dict[str, Any] = field(default_factory=dict)
    input_envelope: dict[str, Any] = field(default_factory=dict)  # training_envelope(pool)


def training_envelope(rec: Recording, source: str = "training pool") -> dict[str, Any]:
    """The sidecar's `input_envelope` for a model trained on the physical signals of `rec`."""
    from can_gateway.core.ood import fit_envelope

    return fit_envelope(rec.signals, t=rec.t, source=source)


def split_cycles(
    cycles: npt.ArrayLike, val_fraction: float, seed: int
) -> tuple[set[int], set[int]]:
    """Random 80/20 (by default) partition of the cycle ids into (train, validation)."""
    ids = np.unique(np.asarray(cycles))
    rng = np.random.default_rng(seed)
    shuffled = rng.permutation(ids)
    n_val = max(1, round(len(ids) * val_fraction)) if len(ids) > 1 else 0
    return {int(c) for c in shuffled[n_val:]}, {int(c) for c in shuffled[:n_val]}


def _windows(
    features: npt.NDArray[np.float64],
    rec: Recording,
    window: int,
    lookahead: int,
    keep_sample: npt.NDArray[np.bool_] | None,
    clean_labels: bool,
) -> WindowSet:
    all_x = make_windows(features, window)
    labels = rec.phase_clean if clean_labels else rec.phase
    y = window_labels(labels, window, lookahead)
    label_idx = np.arange(window - 1 - lookahead, len(rec) - lookahead)
    if keep_sample is None:
        sel = np.arange(len(y))
    else:
        first = np.arange(len(y))
        last = first + window - 1
        sel = np.flatnonzero(keep_sample[first] & keep_sample[last])
    return WindowSet(
        x=np.ascontiguousarray(all_x[sel], dtype=np.float32),
        y=y[sel],
        t=rec.t[label_idx[sel]],
        cycle=rec.cycle[label_idx[sel]],
    )


def windows_for(rec: Recording, spec: FeatureSpec) -> WindowSet:
    """All windows of one test recording, prepared with a given model's features, true labels."""
    x = spec.normaliser.apply(filtered_inputs(rec.signals, spec.filter_tau_s, spec.sample_period_s))
    return _windows(x, rec, spec.window, spec.lookahead, None, clean_labels=True)


def build_split(
    recs: Recordings,
    cfg: DataConfig,
    window: int,
    lookahead: int = 0,
    filter_tau_s: float = 0.1,
) -> SplitData:
    pool = recs.pool
    filtered_pool = filtered_inputs(pool.signals, filter_tau_s)
    train_ids, val_ids = split_cycles(pool.cycle, cfg.val_fraction, cfg.seed)
    in_train = np.isin(pool.cycle, list(train_ids))
    in_val = np.isin(pool.cycle, list(val_ids))
    normaliser = Normaliser.fit(filtered_pool[in_train])
    spec = FeatureSpec(
        normaliser=normaliser,
        window=window,
        filter_tau_s=filter_tau_s,
        lookahead=lookahead,
        signals=INPUT_SIGNALS,
    )
    pool_x = normaliser.apply(filtered_pool)
    train = _windows(pool_x, pool, window, lookahead, in_train, clean_labels=False)
    val = _windows(pool_x, pool, window, lookahead, in_val, clean_labels=False)
    tests = {}
    for name, rec in (("test_seeds", recs.test_seeds), ("heldout_driver", recs.heldout_driver)):
        x = normaliser.apply(filtered_inputs(rec.signals, filter_tau_s))
        tests[name] = _windows(x, rec, window, lookahead, None, clean_labels=True)
    description = cfg.describe()
    description["pool"]["train_cycles"] = len(train_ids)
    description["pool"]["validation_cycles"] = len(val_ids)
    description["windows"] = {
        "train": len(train),
        "validation": len(val),
        **{k: len(v) for k, v in tests.items()},
    }
    description["class_shares_train"] = dict(
        zip(("travel", "loading", "unloading"), train.class_shares(), strict=True)
    )
    envelope = training_envelope(
        pool,
        f"pool: {cfg.pool_cycles} cycles, seed {cfg.seed}, drivers {', '.join(cfg.train_drivers)}"
        f" (simulator {description['simulator_fingerprint']})",
    )
    return SplitData(
        spec=spec,
        train=train,
        val=val,
        tests=tests,
        description=description,
        input_envelope=envelope,
    )


def recording_span_s(recs: Sequence[Recording]) -> float:
    return float(sum(r.t[-1] - r.t[0] for r in recs if len(r)))
