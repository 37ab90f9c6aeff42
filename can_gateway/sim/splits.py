"""Held-out splits of simulated domains that cannot leak: leave values of axes out of training.

What belongs here: the split (`leave_out_split`), its runs (`DomainRun`: a
domain, a seed, a length) and the check that a split does not leak
(`check_split`, run by `leave_out_split` before it returns). Domains and their
axes are domains.py's; simulating a run is simulate.simulate_domain's.

A split names held-out values per axis (e.g. machine_class {large}, site
{soft}, drivers {hesitant}, variants {levelling}). Then:

- `train`: domains whose every axis draws only from the values that are not
  held out (a held-out driver or variant never appears in a training mix);
- `test`: domains with at least one held-out value; the first ones hold out one
  axis each (so a report can say which axis costs what), then all together; the
  other axes draw from the training values;
- `in_domain`: the training domains again with fresh seeds (in-domain test);
- seeds: all distinct across train, test and in_domain, so no recording (and no
  drawn machine: a machine is a function of seed and class) is in two of them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from can_gateway.sim.domains import AXES, SET_AXES, VARIANTS, Domain, random_domain

if TYPE_CHECKING:
    from can_gateway.sim.simulate import SimulationResult


class SplitError(ValueError):
    """An impossible or leaking split (the message says which axis and value)."""


@dataclass(frozen=True, slots=True)
class DomainRun:
    """One recording to simulate: `simulate_domain(domain, cycles, seed)`."""

    domain: Domain
    seed: int
    cycles: int
    held_out: tuple[tuple[str, str], ...] = ()  # (axis, value) pairs this run holds out

    def simulate(
        self, *, label_noise: float = 0.0, t0: float = 1_700_000_000.0
    ) -> SimulationResult:
        """`simulate_domain(domain, cycles, seed, label_noise=..., t0=...)`."""
        from can_gateway.sim.simulate import simulate_domain

        return simulate_domain(self.domain, self.cycles, self.seed, label_noise=label_noise, t0=t0)

    @property
    def held_out_axes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(axis for axis, _ in self.held_out))


@dataclass(frozen=True, slots=True)
class DomainSplit:
    held_out: dict[str, frozenset[str]]
    train: tuple[DomainRun, ...]
    test: tuple[DomainRun, ...]
    in_domain: tuple[DomainRun, ...]


def _normalise(held_out: Mapping[str, Iterable[str] | str]) -> dict[str, frozenset[str]]:
    out: dict[str, frozenset[str]] = {}
    for axis, raw in held_out.items():
        if axis not in AXES:
            raise SplitError(f"unknown axis {axis!r}; axes: {', '.join(AXES)}")
        values = frozenset((raw,) if isinstance(raw, str) else raw)
        unknown = sorted(values - set(AXES[axis]))
        if unknown:
            raise SplitError(f"unknown {axis} {unknown}; known: {', '.join(AXES[axis])}")
        if values:
            out[axis] = values
    if not out:
        raise SplitError("hold out at least one value of one axis: nothing to test out of domain")
    return out


def held_out_values(
    domain: Domain, held_out: Mapping[str, frozenset[str]]
) -> tuple[tuple[str, str], ...]:
    """The (axis, value) pairs of `domain` that are held out."""
    return tuple(
        (axis, value)
        for axis in AXES
        for value in AXES[axis]
        if value in held_out.get(axis, frozenset()) and value in domain.values(axis)
    )


def training_pools(
    held_out: Mapping[str, frozenset[str]], allowed: Mapping[str, Iterable[str]] | None = None
) -> dict[str, tuple[str, ...]]:
    """Per axis, the values training may use; SplitError when an axis has none left."""
    pools = {}
    for axis, values in AXES.items():
        permitted = set(values if allowed is None else allowed.get(axis, values))
        unknown = sorted(permitted - set(values))
        if unknown:
            raise SplitError(f"unknown {axis} {unknown} in allowed; known: {', '.join(values)}")
        pool = tuple(v for v in values if v in permitted and v not in held_out.get(axis, ()))
        if not pool:
            raise SplitError(
                f"every {axis} value is held out (or not allowed): nothing to train on"
            )
        pools[axis] = pool
    if not any(VARIANTS[v].loads for v in pools["variants"]):
        raise SplitError("no variant that loads is left for training (hold out fewer variants)")
    return pools


def _distinct_seeds(rng: np.random.Generator, count: int) -> list[int]:
    seeds: list[int] = []
    seen: set[int] = set()
    while len(seeds) < count:
        s = int(rng.integers(0, 2**31 - 1))
        if s not in seen:
            seen.add(s)
            seeds.append(s)
    return seeds


def _test_domain(
    rng: np.random.Generator,
    pools: Mapping[str, tuple[str, ...]],
    held_out: Mapping[str, frozenset[str]],
    focus: tuple[str, ...],
    k: int,
) -> Domain:
    base = random_domain(rng, pools)
    chosen: dict[str, object] = {a: getattr(base, a) for a in AXES}
    for axis in focus:
        values = tuple(v for v in AXES[axis] if v in held_out[axis])
        if axis == "drivers":  # held-out drivers only
            chosen[axis] = values
        elif axis == "variants":  # held-out variants, with a clean Y when training has it
            chosen[axis] = values + (("y",) if "y" in pools["variants"] else ())
        else:
            chosen[axis] = values[k % len(values)]
    return Domain(**chosen)  # type: ignore[arg-type]


def leave_out_split(
    held_out: Mapping[str, Iterable[str] | str],
    *,
    n_train: int = 24,
    n_test: int = 12,
    cycles: int = 20,
    seed: int = 0,
    allowed: Mapping[str, Iterable[str]] | None = None,
) -> DomainSplit:
    """Train, test and in-domain runs for `held_out` values per axis (see the module docstring).

    `held_out` maps axis names (domains.AXES: machine_class, sensors, site, drivers,
    variants) to the values left out of training, e.g.
    {"machine_class": ["large"], "site": ["soft"], "drivers": ["hesitant"],
    "variants": ["levelling"]}. `allowed` restricts every split to a subset of an
    axis' values (e.g. sensors without 'classic'). Each run is `cycles` units long.
    Raises SplitError for an unknown axis or value, nothing held out, or an axis
    (or the loading variants) held out entirely; the result passes check_split.
    """
    if n_train < 1 or n_test < 1 or cycles < 1:
        raise SplitError("n_train, n_test and cycles must be >= 1")
    if seed < 0:
        raise SplitError(f"seed must be >= 0, got {seed}")
    held = _normalise(held_out)
    pools = training_pools(held, allowed)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5B117]))
    seeds = _distinct_seeds(rng, 2 * n_train + n_test)
    train_domains = [random_domain(rng, pools) for _ in range(n_train)]
    train = tuple(
        DomainRun(d, s, cycles) for d, s in zip(train_domains, seeds[:n_train], strict=True)
    )
    in_domain = tuple(
        DomainRun(d, s, cycles)
        for d, s in zip(train_domains, seeds[n_train : 2 * n_train], strict=True)
    )
    axes = tuple(a for a in AXES if a in held)
    focuses = [(a,) for a in axes] + ([axes] if len(axes) > 1 else [])
    test = []
    for k, s in enumerate(seeds[2 * n_train :]):
        domain = _test_domain(rng, pools, held, focuses[k % len(focuses)], k // len(focuses))
        test.append(DomainRun(domain, s, cycles, held_out_values(domain, held)))
    split = DomainSplit(held, train, tuple(test), in_domain)
    check_split(split)
    return split


def check_split(split: DomainSplit) -> None:
    """SplitError if a training run has a held-out value, a test run none, or a seed is shared."""
    for run in (*split.train, *split.in_domain):
        leaked = held_out_values(run.domain, split.held_out)
        if leaked:
            raise SplitError(f"training domain {run.domain.name} holds out {leaked}")
    for run in split.test:
        if not held_out_values(run.domain, split.held_out):
            raise SplitError(f"test domain {run.domain.name} has no held-out value")
    groups = {"train": split.train, "test": split.test, "in_domain": split.in_domain}
    owner: dict[int, str] = {}
    for name, runs in groups.items():
        for run in runs:
            if run.seed in owner:
                raise SplitError(f"seed {run.seed} is in {owner[run.seed]} and in {name}")
            owner[run.seed] = name
    for axis in SET_AXES:  # a set axis' held-out value must not hide in a training mix
        for run in split.train:
            if split.held_out.get(axis, frozenset()) & run.domain.values(axis):
                raise SplitError(f"training domain {run.domain.name} mixes in held-out {axis}")
