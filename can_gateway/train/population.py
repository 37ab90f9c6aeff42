"""The randomised population the docs promise, as recordings: what the shipped guard is fitted on.

Issue 28: the shipped model's input envelope was fitted on its 38 training runs,
so a machine at the edge of the documented ranges (sim/domains.py: a circuit's
pressure level 1.25 x its class nominal, a series sensor reading 8 % high,
heavy wet material) left it: a 14 t machine with typical sensors at those edges
was 4.8-13.3 % out_of_distribution (fastest carry, four sites), the figure seen on
outside machines. What
belongs here: the population (`fit_runs`: random domains over every value of
every axis, plus the corners of the documented ranges), the corner draws
(`corner_draws`), the signals as the gateway decodes them (`as_decoded`) and
the envelope fit (`population_envelope`). Seeds come from their own streams
(`FIT_STREAM`, `TEST_STREAM`), disjoint from the leave-domains-out study's;
the test runs of tools/population_envelope.py never share a seed with a fit run.

A corner is the simulator's own draw (domains.draw_machine, draw_sensors) with
every uniform range at the end that makes readings highest ("hi": heaviest
machine of its class, highest pressure levels, biggest bucket for its rated
density, highest sensor gain and offset) or lowest ("lo"), or drawn within a
tenth of the range from it ("near-hi", "near-lo"). The simulator is not
changed: its draw functions are handed a generator that answers
`uniform(lo, hi)` with an end of the range (or a draw near it).
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from can_gateway.core.ood import PRESSURE_SIGNALS, EnvelopeConfig, fit_envelope
from can_gateway.core.signals import INPUT_SIGNALS
from can_gateway.sim.domains import (
    AXES,
    MACHINE_CLASSES,
    RATED_DENSITY,
    SENSOR_SETUPS,
    SITE_SPECS,
    Domain,
    random_domain,
)

FIT_STREAM = 0x28F17  # seeds of the runs the envelope is fitted on
TEST_STREAM = 0x287E5  # seeds of the runs it is tested on (tools/population_envelope.py)
CONFIRM_STREAM = 0x287E6  # a second test draw, looked at only after the choice below
CYCLES = 20  # work units per run, as the study's runs
N_RANDOM_FIT = 150  # random-domain runs in the fit
N_RANDOM_TEST = 60  # random-domain test runs
# The fastest carry of the documented drivers and cycle variants: the test corners' mix.
FASTEST_CARRY = (("aggressive", "smooth_fast"), ("y", "v_pattern", "short_carry", "long_carry"))

# The level statistic over 5 s of low-pass instead of 0.2 s: a corner machine's peaks are
# short (a dig, a lift against the relief), a machine reading 3x sits at the DBC's limit
# (400 bar) for whole legs of its cycle. Limit: 1.05 x the population's highest level (the
# highest of a held-out run near the corner was 1.011 x it). The peak decays over 600 s,
# not 60 s, to hold a 3x machine over its unloaded legs: the decay never moves the highest
# level of a machine inside, so it costs nothing there. Ranges: the population's extremes
# + 10 % of the span. Chosen on TEST_STREAM's runs (a grid: prefilter 3-12 s, margin
# 1.05-1.15, decay 60-600 s), then confirmed on CONFIRM_STREAM's (reports/guard_population*.md).
DOCUMENTED_POPULATION_ENVELOPE = EnvelopeConfig(
    range_quantiles=(0.0, 1.0),
    range_margin_share=0.1,
    level_tau_s=600.0,
    level_prefilter_tau_s=5.0,
    level_quantile=1.0,
    level_margin=1.05,
)


@dataclass(frozen=True)
class PopulationRun:
    """One recording: `simulate_domain(domain, cycles, seed)`, at a corner when `corner` is set."""

    kind: str  # "random" or "corner"
    domain: Domain
    seed: int
    corner: str | None = None  # one of CORNER_SIDES, or None
    cycles: int = CYCLES

    def simulate(self) -> Any:
        from can_gateway.sim.simulate import simulate_domain

        if self.corner is None:
            return simulate_domain(self.domain, self.cycles, self.seed)
        with corner_draws(self.corner):
            return simulate_domain(self.domain, self.cycles, self.seed)

    @property
    def name(self) -> str:
        at = f" {self.corner} corner" if self.corner else ""
        return f"{self.domain.name}{at} seed {self.seed}"


class _CornerGenerator:
    """A numpy Generator whose `uniform(lo, hi)` answers an end of the range (module docs)."""

    def __init__(self, real: np.random.Generator, side: str) -> None:
        self._real = real
        self._high = side.endswith("hi")
        self._near = side.startswith("near")

    def uniform(self, low: float, high: float) -> float:
        # A lower rated density sizes a bigger bucket for the same payload: heavier loads.
        up = ((low, high) != RATED_DENSITY) == self._high
        end, other = (high, low) if up else (low, high)
        if not self._near:
            return float(end)
        return float(end + (other - end) * NEAR_SHARE * self._real.random())

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


CORNER_SIDES = ("hi", "lo", "near-hi", "near-lo")
NEAR_SHARE = 0.1  # "near-hi": every draw uniform in the top tenth of its range


@contextlib.contextmanager
def corner_draws(side: str) -> Iterator[None]:
    """While active, simulate_domain draws its machine and sensors at the `side` corner
    ("near-hi", "near-lo": at random within a tenth of the range from it)."""
    if side not in CORNER_SIDES:
        raise ValueError(f"corner side must be one of {', '.join(CORNER_SIDES)}, got {side!r}")
    simulate: Any = importlib.import_module("can_gateway.sim.simulate")
    machine, sensors = simulate.draw_machine, simulate.draw_sensors
    simulate.draw_machine = lambda c, rng: machine(c, _CornerGenerator(rng, side))
    simulate.draw_sensors = lambda s, rng: sensors(s, _CornerGenerator(rng, side))
    try:
        yield
    finally:
        simulate.draw_machine, simulate.draw_sensors = machine, sensors


def seeds_of(stream: int, count: int, avoid: set[int]) -> list[int]:
    """`count` distinct seeds of `stream`, none in `avoid`."""
    rng = np.random.default_rng(np.random.SeedSequence([stream, 1]))
    seeds: list[int] = []
    while len(seeds) < count:
        s = int(rng.integers(0, 2**31 - 1))
        if s not in avoid and s not in seeds:
            seeds.append(s)
    return seeds


def corner_domains(
    drivers: Sequence[str] = AXES["drivers"], variants: Sequence[str] = AXES["variants"]
) -> list[Domain]:
    """A domain per machine class x sensor setup x site, with the given drivers and variants."""
    return [
        Domain(
            machine_class=c, sensors=s, site=site, drivers=tuple(drivers), variants=tuple(variants)
        )
        for c in MACHINE_CLASSES
        for s in SENSOR_SETUPS
        for site in SITE_SPECS
    ]


def fit_runs(avoid: set[int]) -> list[PopulationRun]:
    """The fit population: random domains over every axis value, and the 'hi' corner of each
    class x sensors x site with every driver and variant (FIT_STREAM seeds, none in `avoid`:
    the study's, train/leave_out.py `study_seeds`)."""
    corners = corner_domains()
    seeds = seeds_of(FIT_STREAM, N_RANDOM_FIT + len(corners), avoid)
    rng = np.random.default_rng(np.random.SeedSequence([FIT_STREAM, 2]))
    runs = [PopulationRun("random", random_domain(rng), s) for s in seeds[:N_RANDOM_FIT]]
    runs += [
        PopulationRun("corner", d, s, "hi")
        for d, s in zip(corners, seeds[N_RANDOM_FIT:], strict=True)
    ]
    return runs


def seeds_tests_avoid(study: set[int]) -> set[int]:
    """The seeds the guard's test runs never take: the study's and the fit runs'."""
    return study | {r.seed for r in fit_runs(study)}


def guard_test_sets(
    avoid: set[int],
    study_runs: Sequence[tuple[Domain, int]],
    stream: int = TEST_STREAM,
) -> dict[str, tuple[float, list[PopulationRun]]]:
    """The guard's test runs (tools/population_envelope.py): name -> (pressure scale, runs).

    Seeds from `stream`, none in `avoid` (`seeds_tests_avoid`); `study_runs` are the study's test
    runs (train/leave_out.py `study_test_runs`), the same whatever the stream."""
    fast = corner_domains(*FASTEST_CARRY)
    plain = corner_domains()
    seeds = iter(seeds_of(stream, 2 * len(fast) + len(plain) + N_RANDOM_TEST, avoid))
    rng = np.random.default_rng(np.random.SeedSequence([stream, 2]))
    randoms = [
        PopulationRun("random", random_domain(rng), next(seeds)) for _ in range(N_RANDOM_TEST)
    ]
    study = [PopulationRun("study", domain, seed) for domain, seed in study_runs]
    return {
        "'hi' corners, fastest carry": (
            1.0,
            [PopulationRun("corner", d, next(seeds), "hi") for d in fast],
        ),
        "near the 'hi' corner, fastest carry": (
            1.0,
            [PopulationRun("corner", d, next(seeds), "near-hi") for d in fast],
        ),
        "random domains": (1.0, randoms),
        "leave-domains-out test runs": (1.0, study),
        "x3: leave-domains-out test runs": (3.0, study),
        "x3: random domains": (3.0, randoms),
        "x3: 'lo' corners": (3.0, [PopulationRun("corner", d, next(seeds), "lo") for d in plain]),
    }


def corner_stress_runs(
    avoid: set[int], study_runs: Sequence[tuple[Domain, int]], n: int = 12
) -> list[PopulationRun]:
    """`n` of the guard's test 'hi' corners with the fastest carry (guard_test_sets' with
    these arguments), the sites taken in turn (what tools/domain_eval.py replays through
    the whole pipeline)."""
    runs = guard_test_sets(avoid, study_runs)["'hi' corners, fastest carry"][1]
    sites = len(SITE_SPECS)
    picked = [runs[i * sites + i % sites] for i in range(len(runs) // sites)]
    return picked[:n]


def as_decoded(signals: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Physical signals as the gateway decodes them: clipped to the DBC ranges (the bus log
    clips so) and rounded to the DBC's resolution."""
    from can_gateway.codec.dbc import Codec
    from can_gateway.core.signals import SIGNAL_MESSAGE

    codec = Codec()
    x = np.array(signals, dtype=np.float64)
    for i, name in enumerate(INPUT_SIGNALS):
        sig = codec.message(SIGNAL_MESSAGE[name]).get_signal_by_name(name)
        x[:, i] = np.clip(x[:, i], sig.minimum, sig.maximum)
        x[:, i] = np.round(x[:, i] / sig.scale) * sig.scale
    return x


def population_envelope(
    runs: Sequence[PopulationRun],
    config: EnvelopeConfig = DOCUMENTED_POPULATION_ENVELOPE,
) -> dict[str, Any]:
    """The sidecar's input_envelope of the documented population (`fit_runs`, joined end
    to end)."""
    signals = np.concatenate([as_decoded(r.simulate().signals) for r in runs])
    kinds = {k: sum(r.kind == k for r in runs) for k in ("random", "corner")}
    envelope = fit_envelope(
        signals,
        config=config,
        source=(
            f"documented population (can_gateway/train/population.py): {kinds['random']} random"
            f"-domain runs over every axis value + {kinds['corner']} 'hi' corners of the"
            f" documented ranges, {CYCLES} units each, seed stream {FIT_STREAM:#x}"
        ),
    )
    assert set(envelope["levels"]["limit"]) == set(PRESSURE_SIGNALS)
    return envelope
