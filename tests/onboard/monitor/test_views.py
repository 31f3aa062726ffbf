"""The image views (sonar fan, mask overlay) and the shipped Foxglove layout."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from onboard.bus import types as m
from onboard.bus.masks import rle_encode
from onboard.bus.streams import STREAMS
from onboard.monitor import layout
from onboard.monitor.foxglove_bridge import VIZ_TOPICS, Trail
from onboard.monitor.overlay import draw_overlay, mask_outlines, object_mask
from onboard.monitor.sonar_fan import _maps, fan_image, ping_intensity


def ping(
    n_r: int = 101, n_b: int = 64, half_deg: float = 60.0, bright: tuple[int, int] | None = None, bits: int = 8
) -> object:
    img = np.zeros((n_r, n_b), dtype=np.uint16 if bits == 16 else np.uint8)
    if bright:
        img[bright] = 60000 if bits == 16 else 255
    data = img.astype("<u2").tobytes() if bits == 16 else img.tobytes()
    bearings = np.linspace(-math.radians(half_deg), math.radians(half_deg), n_b)
    return m.SonarPing(
        header=m.header(0, "sonar"),
        device_model="M750d",
        device_id=1,
        ping_id=1,
        master_mode=1,
        frequency_hz=750e3,
        speed_of_sound_mps=1500.0,
        range_m=10.0,
        range_resolution_m=0.1,
        gain_percent=50.0,
        horizontal_aperture_rad=math.radians(2 * half_deg),
        vertical_aperture_rad=math.radians(20),
        n_ranges=n_r,
        n_beams=n_b,
        bearings_rad=m.f32(bearings),
        bytes_per_sample=2 if bits == 16 else 1,
        image=m.u8(data),
        row_gains=m.f32([]),
    )


def test_fan_geometry_puts_a_return_at_its_range_and_bearing():
    # a return at range row 50 (5.0 m) on the last beam (+60 deg, starboard)
    p = ping(bright=(slice(49, 52), slice(62, 64)))
    map_x, map_y, width = _maps(101, tuple(float(b) for b in p.bearings_rad), 201)
    h = 201
    # hand-worked: pixel scale = 100 rows / 200 px = 0.5 row/px; 5 m = 50 rows = 100 px from the sonar
    r_px, th = 100.0, math.radians(59.0)
    u = (width - 1) / 2 + r_px * math.sin(th)
    v = h - 1 - r_px * math.cos(th)
    assert map_y[int(round(v)), int(round(u))] == pytest.approx(50.0, abs=0.8)
    assert map_x[int(round(v)), int(round(u))] == pytest.approx(63 * 59 / 60 / 2 + 31.5, abs=0.8)
    img = fan_image(p, height=h)
    assert img.shape == (h, width, 3)
    right = img[int(v) - 2 : int(v) + 3, int(u) - 2 : int(u) + 3].mean()
    left = img[int(v) - 2 : int(v) + 3, int(width - 1 - u) - 2 : int(width - 1 - u) + 3].mean()
    assert right > 100 > left  # starboard is to the right


def test_outside_the_fan_is_background_and_16_bit_pings_scale():
    img = fan_image(ping(), height=101)
    assert tuple(img[0, 0]) == (24, 24, 24)  # a top corner is outside a 120 deg fan
    assert ping_intensity(ping(bits=16, bright=(10, 10)))[10, 10] == 255
    with pytest.raises(ValueError):
        bad = ping()
        bad.bearings_rad = m.f32([0.0])
        fan_image(bad)


def observation(mask: np.ndarray, index: int = 0) -> object:
    h, w = mask.shape
    return m.ObjectObservation(
        index=index,
        truth_id=-1,
        class_id=-1,
        class_name="",
        centroid_u=0.0,
        centroid_v=0.0,
        bbox_x=0,
        bbox_y=0,
        bbox_width=0,
        bbox_height=0,
        area_px=int(mask.sum()),
        score=0.5,
        mask_width=w,
        mask_height=h,
        mask_rle=m.u32(rle_encode(mask)),
        embedding_kind="",
        embedding_rows=0,
        embedding=m.f32([]),
    )


def test_a_downsampled_mask_lands_on_the_right_image_pixels():
    grid = np.zeros((24, 32), dtype=bool)
    grid[6:12, 8:16] = True  # on a 4x downsampled grid of a 128x96 image
    obj = observation(grid)
    full = object_mask(obj, 128, 96)
    assert full.shape == (96, 128)
    ys, xs = np.nonzero(full)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (32, 63, 24, 47)
    (outline,) = mask_outlines(obj, 128, 96)
    assert outline[:, 0].min() == 32 and outline[:, 0].max() == 63
    image = np.full((96, 128, 3), 100, np.uint8)
    drawn, bad = draw_overlay(image, [obj])
    assert bad == 0
    assert not np.array_equal(drawn[36, 48], image[36, 48])  # inside: tinted
    assert np.array_equal(drawn[90, 5], image[90, 5])  # far outside: untouched


def test_a_malformed_mask_is_skipped_and_counted():
    obj = observation(np.ones((4, 4), bool))
    obj.mask_rle = m.u32([3, 3])  # sums to 6, not 16
    assert object_mask(obj, 4, 4) is None
    _, bad = draw_overlay(np.zeros((4, 4, 3), np.uint8), [obj])
    assert bad == 1 and mask_outlines(obj, 4, 4) == []


def test_trail_decimates_and_stays_bounded():
    t = Trail(max_points=100, min_step_m=0.1, min_dt_s=1.0)
    for k in range(1000):
        t.add(k * 10_000_000, (k * 0.001, 0.0, 0.0))  # 0.1 m/s at 100 Hz
    assert len(t.points) <= 100
    assert t.points[0] == (0.0, 0.0, 0.0) and t.points[-1][0] >= 0.89
    t.add(0, (float("nan"), 0.0, 0.0))
    assert all(math.isfinite(p[0]) for p in t.points)


def test_the_shipped_layout_is_the_generated_one_and_uses_served_topics(project_root):
    shipped = (project_root / "docs" / "monitor" / "oasis-foxglove-layout.json").read_text()
    assert shipped == layout.layout_json()
    data = json.loads(shipped)
    assert {k.split("!")[0] for k in data["configById"]} >= {"3D", "Image", "RawMessages", "Log", "Plot"}
    served = set(VIZ_TOPICS) | {"/" + s.name for s in STREAMS.values() if "{" not in s.name}
    served |= {f"/health/{c}" for c in ("supervisor", "perception", "fusion", "ekf", "mapper")}
    assert layout.topics(data) <= served

    # the mosaic names every panel exactly once
    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(data["layout"])) == sorted(data["configById"])
