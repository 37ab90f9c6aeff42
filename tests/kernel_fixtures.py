"""What the kernel tests share: the kernels to run (interpreted, and compiled when numba
is installed) and a golden log through TickDriver on a pipeline made ready by a setup."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from can_gateway.adapters.logfile import read_frames
from can_gateway.config import Settings
from can_gateway.gateway.pipeline import Pipeline, TickResult
from can_gateway.gateway.ticks import TickDriver
from can_gateway.replay import pipeline_for

GOLDEN = Path(__file__).parent / "golden" / "inputs"


def kernels(interpreted: object, compiled: str) -> list[tuple[str, object]]:
    """[("interpreted", the kernel)] and ("compiled", replay.jit's `compiled` one) when numba
    compiles it."""
    found: list[tuple[str, object]] = [("interpreted", interpreted)]
    from can_gateway.replay import jit

    kernel = getattr(jit, compiled)()
    if kernel is not None:
        found.append(("compiled", kernel))
    return found


def runs_cut_at(n: int, cuts: list[int]) -> list[tuple[int, int]]:
    """(start, end) of the runs that `n` samples make, cut at each of `cuts` below n: a
    kernel called run by run must carry its state from one call to the next."""
    bounds = sorted({0, n, *(c for c in cuts if c < n)})
    return list(zip(bounds, bounds[1:], strict=False))


def golden_results(
    log: str,
    batch: int,
    setup: Callable[[Pipeline], object] | None = None,
    settings: Settings | None = None,
) -> list[TickResult]:
    """Every tick's result of the golden `log` through TickDriver in batches of `batch`, on
    the frame reader's pipeline after `setup` (a kernel chosen, or None: as it is)."""
    pipeline = pipeline_for(settings or Settings(), None, "frames")
    if setup is not None:
        setup(pipeline)
    driver = TickDriver(pipeline, batch=batch)
    out: list[TickResult] = []
    for frame in read_frames(GOLDEN / log):
        out += driver.frame(frame)
    return out + driver.finish()
