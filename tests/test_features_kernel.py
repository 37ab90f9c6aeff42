"""The features' low-pass kernel and DeferredFeatures.push_block against the row-by-row path.

core/features_kernel.py restates `_FilteredRows._filtered` for a block of samples;
`push_block` books a block as `push` books its rows one by one. Blocks of any length,
cut anywhere in a stream with resets, with directions that map to NaN, interpreted
and compiled: the same filter state, windows, sequence samples, counts and latest
sample, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_gateway.core.features import DeferredFeatures, FeatureSpec, Normaliser
from can_gateway.core.features_kernel import low_pass
from can_gateway.replay.jit import compiled_steady_kernels

COMPILED = compiled_steady_kernels()
LOW_PASSES = {"interpreted": low_pass, "compiled": COMPILED.low_pass if COMPILED else None}


def _spec(window: int) -> FeatureSpec:
    return FeatureSpec(
        Normaliser((1.0, -2.0, 0.5, 3.0, 7.0), (2.0, 0.3, 1.0, 5.0, 11.0)),
        window=window,
        filter_tau_s=0.1,
    )


row = st.tuples(
    st.floats(-400, 400, allow_nan=False),
    st.floats(-40, 40, allow_nan=False),
    st.sampled_from([0.0, 1.0, 2.0, 3.0, 7.0]),  # F/N/R, not available, nonsense: NaN
    st.floats(-400, 400, allow_nan=False),
    st.floats(-400, 400, allow_nan=False),
).map(list)
# a stream: blocks of rows, each pushed as a block or row by row, some after a reset
stream = st.lists(st.tuples(st.lists(row, max_size=40), st.booleans(), st.booleans()), max_size=12)


def _same(a: DeferredFeatures, b: DeferredFeatures) -> None:
    assert a.count == b.count
    np.testing.assert_array_equal(np.array(a._state), np.array(b._state))
    np.testing.assert_array_equal(a.latest, b.latest)


@pytest.mark.parametrize("kind", list(LOW_PASSES))
@settings(max_examples=200, deadline=None)
@given(blocks=stream, window=st.sampled_from([1, 3, 25]), sequence=st.booleans())
def test_push_block_books_as_push_does(kind: str, blocks, window: int, sequence: bool) -> None:
    kernel = LOW_PASSES[kind]
    if kernel is None:
        pytest.skip("numba not installed")
    spec = _spec(window)
    by_row, by_block = DeferredFeatures(spec), DeferredFeatures(spec)
    full = 0
    for rows, as_block, reset in blocks:
        if reset:
            by_row.reset()
            by_block.reset()
        before = by_row.count
        completed = sum(by_row.push(r) is not None for r in rows)
        if as_block:
            assert by_block.push_block(np.array(rows, dtype=np.float64).reshape(-1, 5), kernel) == (
                completed
            )
        else:
            for r in rows:
                by_block.push(r)
        assert by_row.count == before + len(rows)
        full += completed
        if rows:
            _same(by_row, by_block)
    if sequence:
        for x, y in zip(by_row.samples(), by_block.samples(), strict=True):
            np.testing.assert_array_equal(x, y)
    else:
        np.testing.assert_array_equal(by_row.windows(full), by_block.windows(full))


@pytest.mark.parametrize("kind", list(LOW_PASSES))
def test_the_low_pass_moves_the_state_by_alpha_of_the_difference(kind: str) -> None:
    kernel = LOW_PASSES[kind]
    if kernel is None:
        pytest.skip("numba not installed")
    state = np.zeros(2)
    out = kernel(np.array([[4.0, -2.0], [8.0, 2.0], [8.0, 2.0]]), state, 0.25, True)
    # the first row starts the filter, each later one moves it by a quarter
    np.testing.assert_array_equal(out, [[4.0, -2.0], [5.0, -1.0], [5.75, -0.25]])
    np.testing.assert_array_equal(state, [5.75, -0.25])
    out = kernel(np.array([[5.75, 3.75]]), state, 0.25, False)
    np.testing.assert_array_equal(out, [[5.75, 0.75]])


def test_a_block_of_nothing_changes_nothing() -> None:
    features = DeferredFeatures(_spec(3))
    features.push([1.0, 2.0, 1.0, 3.0, 4.0])
    assert features.push_block(np.empty((0, 5)), low_pass) == 0
    assert features.count == 1
