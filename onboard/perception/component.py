"""The perception component: ``camera/image`` (JPEG) -> ``perception/objects``.

Runs live under :class:`onboard.runtime.BusNode` and offline under
:class:`onboard.runtime.LockstepPipeline`. At most ``perception.rate_hz`` frames a second are
processed (the others are skipped, counted, not errors), decided on the frames' stamps so that
offline replay reproduces the live decimation: a frame passes once its stamp reaches the next due
time less a quarter period (capture-time jitter: a camera serving exactly the perception's rate is
not halved by frames a few milliseconds early), and the due time then advances by one period, to no
less than three quarters of a period after that frame (no burst after a stall), so the long-run rate
is the configured one. Undecodable images are counted and skipped. Each processed frame yields one
``ObjectObservations`` (possibly with no objects) stamped with the image's capture time, masks at
the image resolution as run lengths (:mod:`onboard.bus.masks`), pixels of the distorted image.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from typing import Any

import cv2
import numpy as np

from onboard.bus import types as msgs
from onboard.bus.masks import rle_encode
from onboard.perception.discovery import DiscoveredObject, ObjectDiscoverer
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, Output

log = logging.getLogger("oasis.perception")

IMAGE_STREAM = "camera/image"
OBJECTS_STREAM = "perception/objects"


def observation(index: int, obj: DiscoveredObject) -> Any:
    """An ``ObjectObservation`` message of a discovered object (full-resolution RLE mask)."""
    h, w = obj.mask.shape
    x, y, bw, bh = obj.bbox
    return msgs.ObjectObservation(
        index=index,
        truth_id=-1,
        class_id=-1,
        class_name="",
        centroid_u=float(obj.centroid[0]),
        centroid_v=float(obj.centroid[1]),
        bbox_x=int(x),
        bbox_y=int(y),
        bbox_width=int(bw),
        bbox_height=int(bh),
        area_px=int(obj.area_px),
        score=float(obj.score),
        mask_width=int(w),
        mask_height=int(h),
        mask_rle=rle_encode(obj.mask),
        embedding_kind=obj.embedding_kind,
        embedding_rows=int(obj.embedding.shape[0]),
        embedding=msgs.f32(obj.embedding),
    )


def decode_image(msg: Any) -> np.ndarray | None:
    """BGR uint8 image of a ``CompressedImage`` (JPEG or PNG), None when undecodable."""
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if data.size == 0:
        return None
    return cv2.imdecode(data, cv2.IMREAD_COLOR)


class PerceptionComponent:
    """MaskCut discovery on camera frames (see the module docstring)."""

    name = "perception"
    inputs = (IMAGE_STREAM,)

    def __init__(self, config: Any, discoverer: ObjectDiscoverer | None = None) -> None:
        self.cfg = getattr(config, "perception", config)
        self.discoverer = discoverer or ObjectDiscoverer(self.cfg)
        self.period_ns = int(1e9 / self.cfg.rate_hz)
        self.last_stamp_ns: int | None = None
        self.next_due_ns: int | None = None
        self.frames = 0
        self.objects = 0
        self.skipped_rate = 0
        self.bad_images = 0
        self._latency: deque[float] = deque(maxlen=50)

    def warm_up(self) -> None:
        """Run the model once (and compile UMAP when configured) before the first live frame."""
        self.discoverer.warm_up()

    def handle(self, stream: str, msg: Any) -> list[Output]:
        if stream != IMAGE_STREAM:
            return []
        stamp = msgs.stamp_ns(msg)
        if (
            self.last_stamp_ns is not None
            and self.next_due_ns is not None
            and stamp >= self.last_stamp_ns
            and stamp < self.next_due_ns - self.period_ns // 4
        ):
            self.skipped_rate += 1
            return []
        image = decode_image(msg)
        if image is None:
            self.bad_images += 1
            log.warning(
                "camera/image at %d ns: undecodable image (%d bytes, format %r), skipped",
                stamp,
                len(msg.data),
                msg.format,
            )
            return []
        due = self.next_due_ns if self.next_due_ns is not None and stamp >= (self.last_stamp_ns or 0) else stamp
        self.next_due_ns = max(due + self.period_ns, stamp + 3 * self.period_ns // 4)
        self.last_stamp_ns = stamp
        t0 = time.perf_counter()
        found = self.discoverer.discover(image)
        self._latency.append(time.perf_counter() - t0)
        self.frames += 1
        self.objects += len(found)
        frame_id = msg.header.frame_id or "camera"
        out = msgs.ObjectObservations(
            header=msgs.header(stamp, frame_id),
            image_width=int(image.shape[1]),
            image_height=int(image.shape[0]),
            objects=[observation(i, o) for i, o in enumerate(found)],
        )
        return [(OBJECTS_STREAM, out)]

    def health_status(self) -> tuple[int, str]:
        if not self.frames:
            state = HEALTH_DEGRADED if self.bad_images else HEALTH_STARTING
            return state, f"no frame processed yet ({self.bad_images} undecodable)"
        ms = 1e3 * float(np.median(self._latency))
        state = HEALTH_DEGRADED if self.bad_images > self.frames else HEALTH_OK
        return state, (
            f"{self.frames} frames, {self.objects} objects, {ms:.0f} ms median, "
            f"{self.skipped_rate} skipped by rate, {self.bad_images} undecodable{self._provider_note()}"
        )

    def _provider_note(self) -> str:
        """Where the model runs, and how many requested execution providers were not available."""
        backbone = getattr(self.discoverer, "backbone", None)
        if backbone is None or not hasattr(backbone, "provider"):
            return ""
        fallbacks = len(getattr(backbone, "provider_notices", ()))
        return f", on {backbone.provider}" + (f" ({fallbacks} requested providers unavailable)" if fallbacks else "")
