"""Discovery over a sequence of frames with the backbone of frame k+1 overlapping the cut of frame k.

The backbone's forward runs in onnxruntime, which releases the GIL, so one worker thread can encode
the next frame while the caller's thread runs MaskCut, the mask filters and the embeddings of the
current one (single-threaded BLAS, :mod:`onboard.perception.threads`). On two cores with a
one-thread backbone session the frame interval becomes about max(forward, cut) instead of their sum;
the CPU time per frame and the results are those of :meth:`ObjectDiscoverer.discover` frame by frame
(the same session computes the same features; onnxruntime's ``run`` is safe to call from two threads,
e.g. crop embeddings on the caller's thread while the worker encodes the next frame).

Used by ``oasis bench perception --overlap`` and by anything that has the next frame in hand before
the current one is cut (offline replays, a backlog of live frames).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from onboard.perception.backbone import PatchFeatures
from onboard.perception.discovery import DiscoveredObject, ObjectDiscoverer


def discover_overlapped(
    discoverer: ObjectDiscoverer, images: Iterable[np.ndarray]
) -> Iterator[tuple[np.ndarray, list[DiscoveredObject]]]:
    """(image, its objects) for each BGR image in order, the forward of the next image running on a
    worker thread while the current one is cut. ``discoverer.timing`` after each item is that frame's
    (its forward time measured on the worker). A failing forward raises here, for that frame."""
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="oasis-backbone") as worker:
        frames = iter(images)
        first = next(frames, None)
        if first is None:
            return
        pending: tuple[np.ndarray, Future[PatchFeatures]] = (first, worker.submit(discoverer.backbone.encode, first))
        for image in frames:
            current, features = pending
            feats = features.result()
            pending = (image, worker.submit(discoverer.backbone.encode, image))  # next forward, during this cut
            yield current, discoverer.discover(current, feats=feats)
        current, features = pending
        yield current, discoverer.discover(current, feats=features.result())
