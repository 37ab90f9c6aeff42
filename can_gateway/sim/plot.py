"""PNG of the normalised input signals with the phases shaded (as the paper's Fig. 3).

Imports matplotlib (the `plot` extra) on import; the CLI imports this module
only for --plot and turns a missing matplotlib into a one-line error.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from can_gateway.core.signals import INPUT_SIGNALS, Phase  # noqa: E402

if TYPE_CHECKING:
    from can_gateway.sim.simulate import SimulationResult

PHASE_COLOURS = {Phase.LOADING: "tab:orange", Phase.UNLOADING: "tab:green"}
LABELS = {
    "BucketCylPressureDiff": "bucket dp",
    "VehicleSpeed": "velocity",
    "DirectionSelector": "direction",
    "DriveCircuitPressureDiff": "drive dp",
    "BoomCylPressureDiff": "boom dp",
}


def _runs(labels: np.ndarray, value: int) -> list[tuple[int, int]]:
    mask = np.concatenate([[False], labels == value, [False]])
    edges = np.flatnonzero(np.diff(mask.astype(np.int8)))
    return list(zip(edges[::2], edges[1::2], strict=True))


def plot_signals(
    result: SimulationResult, path: str | Path, *, max_seconds: float | None = 300.0
) -> Path:
    """Write the figure; by default only the first `max_seconds` (a few cycles stay readable)."""
    n = len(result.t) if max_seconds is None else min(len(result.t), int(max_seconds * 50))
    t = result.t[:n] - result.t[0]
    x = result.signals[:n].copy()
    direction = x[:, INPUT_SIGNALS.index("DirectionSelector")]
    x[:, INPUT_SIGNALS.index("DirectionSelector")] = np.select(
        [direction == 1, direction == 2], [1.0, -1.0], 0.0
    )
    scale = np.maximum(np.max(np.abs(x), axis=0), 1e-9)
    fig, axes = plt.subplots(len(INPUT_SIGNALS), 1, figsize=(14, 9), sharex=True)
    labels = result.phase_clean[:n]
    for ax, i in zip(axes, range(len(INPUT_SIGNALS)), strict=True):
        for phase, colour in PHASE_COLOURS.items():
            for a, b in _runs(labels, int(phase)):
                ax.axvspan(t[a], t[b - 1], color=colour, alpha=0.25, lw=0)
        ax.plot(t, x[:, i] / scale[i], lw=0.8, color="tab:blue")
        ax.set_ylabel(LABELS[INPUT_SIGNALS[i]])
        ax.set_ylim(-1.1, 1.1)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.25) for c in PHASE_COLOURS.values()]
    fig.legend(handles, ["loading", "unloading"], loc="upper right", ncol=2)
    fig.suptitle(
        f"simulated Y cycles (seed {result.seed}), signals normalised to their maximum magnitude"
    )
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
