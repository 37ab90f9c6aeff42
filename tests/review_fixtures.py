"""One machine hour for the review page's tests, made once per test run.

A simulated recording of at least 180,000 samples (one hour at 50 Hz), its bus log, its
truth as a labels file in the segments form (what `label` writes), and the review page
of the three with the shipped default model. test_review.py and test_review_browser.py
both use it; building it (simulate, write the log, decode it, replay the model) takes
about a minute, so it is cached for the whole pytest process.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from can_gateway.analysis.labels import write_labels
from can_gateway.analysis.review import Review, build_review, write_review_page
from can_gateway.paths import default_model
from can_gateway.sim.buslog import write_bus_log
from can_gateway.sim.simulate import simulate

HOUR_SAMPLES = 180_000
SEED = 29


@dataclass(frozen=True)
class Recording:
    log: Path
    labels: Path  # the truth as segments: start,end,phase
    page: Path  # the review page of log + labels + the default model
    page_bytes: int
    review: Review
    t: np.ndarray  # the simulator's sample instants


def make_recording(directory: Path, cycles: int, seed: int, *, model: bool = True) -> Recording:
    """Simulate `cycles`, write its log, labels and review page into `directory`."""
    sim = simulate(cycles, seed=seed)
    log, labels, page = directory / "bus.log", directory / "labels.csv", directory / "review.html"
    write_bus_log(sim, log)
    write_labels(labels, sim.t, sim.phase)
    review = build_review(log, labels=labels, model=default_model() if model else None)
    size = write_review_page(page, review)
    return Recording(log, labels, page, size, review, sim.t)


@functools.lru_cache(maxsize=1)
def machine_hour() -> Recording:
    directory = Path(tempfile.mkdtemp(prefix="review-hour-"))
    atexit.register(shutil.rmtree, directory, ignore_errors=True)
    cycles = 100  # about 36 s of samples a cycle: 100 cycles are close to an hour
    while len(simulate(cycles, seed=SEED).t) < HOUR_SAMPLES:
        cycles += 5
    return make_recording(directory, cycles, SEED)


# The two recordings as module-scoped fixtures; a test module takes them with
# `hour = review_fixtures.hour` (pytest finds a fixture by the module's name for it;
# an import by name would read as unused to the linter).
@pytest.fixture(scope="module")
def hour() -> Recording:
    return machine_hour()


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Recording:
    """Three cycles without a model: the quick page."""
    return make_recording(tmp_path_factory.mktemp("review-small"), 3, seed=7, model=False)
