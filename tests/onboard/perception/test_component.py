"""PerceptionComponent: camera/image JPEG in, perception/objects out, stamped, RLE masks, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from onboard.bus import types as msgs
from onboard.bus.masks import rle_decode
from onboard.config import OasisConfig
from onboard.harness.synthetic import perception as synthetic
from onboard.perception.component import PerceptionComponent
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, Component, LockstepPipeline


def jpeg_msg(image: np.ndarray, stamp_ns: int, frame_id: str = "camera"):
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return msgs.CompressedImage(header=msgs.header(stamp_ns, frame_id), format="jpeg", data=msgs.u8(buf.tobytes()))


@pytest.fixture(scope="module")
def component(default_discoverer):
    return PerceptionComponent(OasisConfig(), discoverer=default_discoverer)


@pytest.fixture(scope="module")
def frame():
    return synthetic.render(
        [synthetic.Placement(0, (200, 200), 120.0, 10.0), synthetic.Placement(2, (450, 260), 110.0)]
    )


def test_is_a_component(component):
    assert isinstance(component, Component)
    assert component.name == "perception" and component.inputs == ("camera/image",)


def test_frame_to_stamped_observations(component, frame):
    stamp = 12_345_678_901
    out = component.handle("camera/image", jpeg_msg(frame.image, stamp))
    assert len(out) == 1
    stream, obs = out[0]
    assert stream == "perception/objects"
    assert msgs.stamp_ns(obs) == stamp and obs.header.frame_id == "camera"
    assert (obs.image_width, obs.image_height) == (640, 480)
    assert len(obs.objects) >= 2
    decoded = msgs.decode(msgs.encode(obs), "oasis_msgs/msg/ObjectObservations")  # valid CDR both ways
    for i, o in enumerate(decoded.objects):
        assert o.index == i and o.truth_id == -1 and o.class_id == -1
        mask = rle_decode(o.mask_rle, o.mask_height, o.mask_width)
        assert mask.shape == (480, 640) and int(mask.sum()) == o.area_px
        ys, xs = np.nonzero(mask)
        assert o.centroid_u == pytest.approx(xs.mean()) and o.centroid_v == pytest.approx(ys.mean())
        assert (o.bbox_x, o.bbox_y) == (xs.min(), ys.min())
        assert o.embedding_kind == "pa" and o.embedding_rows == 1 and len(o.embedding) == 384
        assert np.linalg.norm(o.embedding) == pytest.approx(1.0, abs=1e-4)
    truth = [frame.masks[0], frame.masks[2]]
    masks = [rle_decode(o.mask_rle, 480, 640) for o in decoded.objects]
    for t in truth:
        assert max((m & t).sum() / (m | t).sum() for m in masks) > 0.6


def test_rate_limit_and_bad_images_are_counted_not_raised(default_discoverer, frame):
    cfg = OasisConfig()
    cfg.perception.rate_hz = 2.0
    comp = PerceptionComponent(cfg, discoverer=default_discoverer)
    t0 = 1_000_000_000
    bad = msgs.CompressedImage(header=msgs.header(t0, "camera"), format="jpeg", data=msgs.u8(b"\xff\xd8garbage"))
    assert comp.handle("camera/image", bad) == []
    assert comp.bad_images == 1 and comp.health_status()[0] == HEALTH_DEGRADED
    assert len(comp.handle("camera/image", jpeg_msg(frame.image, t0 + 10_000_000))) == 1
    assert comp.handle("camera/image", jpeg_msg(frame.image, t0 + 300_000_000)) == []  # 0.29 s later: skipped
    assert len(comp.handle("camera/image", jpeg_msg(frame.image, t0 + 520_000_000))) == 1
    assert comp.skipped_rate == 1 and comp.frames == 2
    state, text = comp.health_status()
    assert state == HEALTH_OK and "2 frames" in text and "on CPUExecutionProvider" in text


def test_lockstep_pipeline_publishes_one_observation_per_processed_frame(default_discoverer, frame):
    comp = PerceptionComponent(OasisConfig(), discoverer=default_discoverer)
    seen = []
    pipe = LockstepPipeline([comp], tick_hz=0)
    pipe.taps.append(lambda s, t, m: seen.append((s, t)) if s == "perception/objects" else None)
    stamps = [2_000_000_000 + k * 100_000_000 for k in range(6)]  # 10 Hz camera, 2 Hz perception
    pipe.run([("camera/image", t, jpeg_msg(frame.image, t)) for t in stamps])
    # 0.4 s after the first frame is within a quarter period of the next due time (jitter tolerance)
    assert [t for _, t in seen] == [stamps[0], stamps[4]]


def test_crop_embedding_option(model_dir, frame):
    cfg = OasisConfig()
    cfg.perception.embedding = "crop"
    comp = PerceptionComponent(cfg)
    ((_, obs),) = comp.handle("camera/image", jpeg_msg(frame.image, 5))
    assert obs.objects and all(
        o.embedding_kind == "crop" and o.embedding_rows == 1 and len(o.embedding) == 384 for o in obs.objects
    )


class _NoObjects:
    """A discoverer that finds nothing (the rate decision does not depend on what is found)."""

    def discover(self, image):
        return []


@pytest.mark.parametrize(("camera_hz", "jitter_ms", "want_hz"), [(2.0, 40.0, 2.0), (5.0, 20.0, 2.0), (10.0, 5.0, 2.0)])
def test_rate_limit_keeps_a_jittery_camera_at_the_rate_and_decimates_faster_ones(frame, camera_hz, jitter_ms, want_hz):
    """A camera serving the perception's own rate loses no frame to capture jitter; a faster one is
    decimated to that rate in the long run."""
    cfg = OasisConfig()
    cfg.perception.rate_hz = 2.0
    comp = PerceptionComponent(cfg, discoverer=_NoObjects())
    rng = np.random.default_rng(0)
    msg = jpeg_msg(frame.image, 0)
    n, seconds = 0, 30.0
    for k in range(int(seconds * camera_hz)):
        stamp = int(1e9 * (10.0 + k / camera_hz + rng.uniform(-jitter_ms, jitter_ms) * 1e-3))
        msg.header = msgs.header(stamp, "camera")
        n += len(comp.handle("camera/image", msg))
    assert n == comp.frames
    if camera_hz == want_hz:
        assert comp.skipped_rate == 0
    assert abs(n / seconds - want_hz) <= 0.1 * want_hz
