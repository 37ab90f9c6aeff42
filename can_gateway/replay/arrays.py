"""The array reader: a whole candump log as arrays, a frame source with pre-checked facts.

What belongs here: replaying a log chunk by chunk (replay/candump_arrays.py reads a
chunk into arrays, replay/array_decode.py finds the intact machine messages and
checks their CRC, length, identifier, source address and value limits on the
arrays), then one tight loop over the frames that hands each one to the same
`TickDriver` and `Pipeline` the live gateway runs, with what the arrays found
(`CheckedFrame`) as an explicit argument: the pipeline books a frame found
intact and plausible without decoding it again while its message is in the
steady state, and judges every other frame (damage, gaps, clock steps, error
frames, other identifiers) in full, as live. The pipeline does not know which
source feeds it; it is built with `feeds.ArrayFeed`, which scores a batch of
`BATCH_WINDOWS` windows (or a streaming model's sequence form) per model call.
State lives in the objects and carries from chunk to chunk: memory stays flat
however long the log.

What does not belong here: argument parsing, printing, file writing (replay.py
and cli/replay.py), any rule of its own about what is valid (that is the
monitor's, the codec's and the pipeline's).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from can_gateway.core.contracts import CheckedFrame, Frame
from can_gateway.gateway.pipeline import Pipeline, TickResult
from can_gateway.gateway.ticks import TickDriver
from can_gateway.replay.array_decode import MessageDecoder, decode_candidates
from can_gateway.replay.candump_arrays import FrameArrays
from can_gateway.replay.steady import SteadyKernels, SteadyRuns

BATCH_WINDOWS = 2048  # windows per model call (ONNX Runtime needs some 50 MB for its buffers)
RETRY_AFTER = 16  # frames before a steady run is tried again where one did not begin


def message_decoders(pipeline: Pipeline) -> list[MessageDecoder]:
    """Array decoders for the machine messages the codec and the monitor both describe."""
    out: list[MessageDecoder] = []
    for name in pipeline.machine_messages:
        # None for an integrator's mapping (MappedCodec): its frames take the stream path
        layout = pipeline.codec.layout(name)
        spec = pipeline.monitor.message_spec(name)
        if layout is None or spec is None:
            continue
        out.append(MessageDecoder(len(out), layout, spec))
    return out


def replay_arrays(
    pipeline: Pipeline,
    chunks: Iterable[FrameArrays],
    emit: Callable[[list[TickResult]], None],
    *,
    batch: int = BATCH_WINDOWS,
    overlap: bool = False,
    steady: SteadyKernels | None = None,
) -> tuple[float | None, float | None]:
    """Feed every frame of `chunks` through a TickDriver; `emit` gets the results in order.

    `steady`: the steady-run kernels (replay/steady.py; replay/jit.py compiles them),
    which book and tick a steady stretch of frames in one call; None: every frame one by one.
    Returns the first and last frame stamps.
    """
    driver = TickDriver(pipeline, batch=min(batch, pipeline.max_batch), overlap=overlap)
    decoders = message_decoders(pipeline)
    names = [d.layout.name for d in decoders]
    signal_names = [d.names for d in decoders]
    index_of = {name: i for i, name in enumerate(names)}
    # frame number of each message's last accepted frame
    last_accepted = np.full(len(decoders), -2, dtype=np.int64)
    runs = SteadyRuns.for_pipeline(pipeline, driver, signal_names, names, steady)
    sources = frozenset(pipeline.config.bus.source_addresses)
    apply = driver.apply
    first_t: float | None = None
    last_t: float | None = None
    number = 0
    for arrays in chunks:
        n = len(arrays)
        cand = decode_candidates(arrays, decoders, sources, number)
        ts = arrays.t.tolist()
        ids = arrays.can_id.tolist()
        ext = arrays.is_extended.tolist()
        rem = arrays.is_remote.tolist()
        err = arrays.is_error.tolist()
        dlc = arrays.dlc.tolist()
        payloads = arrays.payloads
        blob = arrays.data.tobytes()
        message = cand.message.tolist()
        counter = cand.counter.tolist()
        values = cand.values.tolist()
        previous = cand.previous.tolist()
        previous_t = cand.previous_t.tolist()
        if first_t is None and n:
            first_t = ts[0]
        retry = 0  # the first frame a steady run is tried at again
        i = 0
        while i < n:
            m = message[i]
            checked = None
            if m >= 0 and previous[i] == last_accepted[m]:
                if runs is not None and i >= retry:
                    out: list[TickResult] = []
                    stop = runs.run(arrays.t, cand, i, number, last_accepted, out)
                    if out:
                        emit(out)
                    # where a run stopped, that frame is not steady: the objects take it
                    retry = stop + 1 if stop > i else i + RETRY_AFTER
                    if stop >= n:
                        break
                    i = stop
                    m = message[i]
                    if m < 0 or previous[i] != last_accepted[m]:
                        m = -1
                if m >= 0:
                    names_m = signal_names[m]
                    checked = CheckedFrame(
                        ts[i],
                        names[m],
                        counter[i],
                        dict(zip(names_m, values[i][: len(names_m)], strict=True)),
                        previous_t[i],
                    )
            data = payloads[i] if payloads is not None else blob[8 * i : 8 * i + dlc[i]]
            accepted, results = apply(Frame(ts[i], ids[i], data, ext[i], rem[i], err[i]), checked)
            if accepted:
                k = index_of.get(pipeline.last_accepted or "")
                if k is not None:
                    last_accepted[k] = number + i
            if results:
                emit(results)
            i += 1
        number += n
        if n:
            last_t = ts[-1]
    emit(driver.finish())
    return first_t, last_t
