"""The features' online low-pass as a kernel over a block of samples, its state explicit.

`core.features._FilteredRows._filtered` is the specification: the first sample after a
reset is the state, every later one moves it by `alpha` of the difference, in the same
IEEE double operations in the same order (`s + alpha * (r - s)`). Written in the subset
of Python numba compiles, so that replay's steady runs (replay/steady.py) filter a
whole block of valid samples in one call; `DeferredFeatures.push_block` takes it.
`tests/test_features_kernel.py` holds it to the specification, interpreted and compiled.

Pure: no I/O, no clock. Compiling it is the caller's business (`replay/jit.py`).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def low_pass(inputs: FloatArray, state: FloatArray, alpha: float, restart: bool) -> FloatArray:
    """The filtered rows of `inputs` (model inputs, direction mapped), state carried in and
    out in `state`; `restart`: the first row starts the filter (count 0)."""
    m, width = inputs.shape
    out = np.empty((m, width))
    for i in range(m):
        if restart and i == 0:
            for j in range(width):
                state[j] = inputs[i, j]
        else:
            for j in range(width):
                s = state[j]
                state[j] = s + alpha * (inputs[i, j] - s)
        for j in range(width):
            out[i, j] = state[j]
    return out
