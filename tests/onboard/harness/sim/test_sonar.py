"""Sonar model: the device's bearing table, and echoes at the true range on the object's beam."""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import numpy as np
import pytest

from onboard.harness.sim.core import Simulation
from onboard.harness.sim.sonar import bearing_table_cdeg


def test_bearing_table_matches_real_capture(shared_data):
    raw = (shared_data / "oculus_liboculus_raw" / "one_ping_8bit.raw").read_bytes()
    n_beams = struct.unpack_from("<H", raw, 108)[0]
    real = np.frombuffer(raw, "<i2", n_beams, 122)
    ours = bearing_table_cdeg(n_beams, 60.0)
    assert np.max(np.abs(ours.astype(int) - real.astype(int))) <= 1  # non-uniform, uniform in sine
    d = np.diff(ours)
    assert d[0] > d[n_beams // 2] + 2


def _in_aperture_events(sim: Simulation, classes: set[str]):
    """(t, object, range, bearing) of objects well inside the fan with no other object on nearby beams."""
    settings = sim.sonar_settings()
    h_ap, v_ap = (math.radians(a) / 2 for a in settings.mode[:2])
    for t in np.arange(8.0, sim.duration_s - 5, 1.0):
        o, R_ws = sim.sonar_pose(float(t))
        polar = []
        for obj in sim.objects:
            d = R_ws.T @ (np.asarray(obj.position) - o)
            polar.append(
                (obj, float(np.linalg.norm(d)), math.atan2(d[1], d[0]), math.atan2(d[2], math.hypot(d[0], d[1])))
            )
        for obj, rng, bearing, elev in polar:
            if obj.class_name not in classes:
                continue
            crowded = any(
                other is not obj
                and abs(b - bearing) < math.radians(4) + math.atan(0.6 * max(other.size) / r)
                and abs(e) < v_ap + 0.1
                and r < settings.range_m
                for other, r, b, e in polar
            )
            if abs(bearing) < 0.8 * h_ap and abs(elev) < 0.5 * v_ap and 1.5 < rng < 6.0 and not crowded:
                yield float(t), obj, rng, bearing


def _nearest_surface_in_beam(sim: Simulation, t: float, obj, bearings: np.ndarray, settings) -> float | None:
    """Range (m) of the nearest surface of ``obj`` that rays inside the fan reach on the given beams (sonar-frame
    bearings, rad, each widened by half the azimuth beam width; elevations across the vertical -3 dB aperture), or
    None when none reaches it. This is where the object's echo starts on those beams: the fan insonifies the object
    over all of its elevations, not only along the ray towards its centre (for an elongated object lying on the
    floor, seen end-on through the M1200d's 12 deg fan tilted 16 deg down, the lower rays reach its near end a
    quarter of a metre before the centre ray enters its body)."""
    h_beam = math.radians(settings.mode[3]) / 2
    b = np.concatenate([bearings + k * h_beam for k in (-1.0, -0.5, 0.0, 0.5, 1.0)])
    half_v = math.radians(settings.mode[1]) / 2
    e, b = np.meshgrid(np.linspace(-half_v, half_v, 121), b, indexing="ij")
    o, R_ws = sim.sonar_pose(t)
    d = R_ws @ np.stack([np.cos(e) * np.cos(b), np.cos(e) * np.sin(b), np.sin(e)]).reshape(3, -1)
    t_hit, _n, hit_obj, _refl = sim.world.cast(o, d)
    on_obj = hit_obj == obj.id
    return float(t_hit[on_obj].min()) if on_obj.any() else None


@pytest.mark.parametrize("speckle", [0.0, 1.0])
def test_return_peaks_at_true_range(run3_sim, speckle):
    sim = run3_sim
    settings = replace(sim.sonar_settings(), speckle=speckle)
    bearings = sim.sonar.bearings_rad(settings)
    events = list(_in_aperture_events(sim, {"tire", "towfish_a", "towfish_b"}))
    assert len(events) >= 5
    errors = []
    for k, (t, obj, rng, bearing) in enumerate(events[:: max(1, len(events) // 8)]):
        # fully developed speckle scatters single-ping peaks: average three pings (independent speckle)
        n = 1 if speckle == 0 else 3
        img = np.mean([sim.render_ping(t, settings, np.random.default_rng([k, j])) for j in range(n)], axis=0)
        beam = int(np.argmin(np.abs(bearings - bearing)))
        col = img[:, max(0, beam - 1) : beam + 2].mean(axis=1)
        r_axis = (np.arange(col.size) + 0.5) * settings.range_resolution_m
        col[r_axis < 0.5] = 0
        r_peak = float(r_axis[int(np.argmax(col))])
        # the true range of the echo: the nearest surface of the object that the fan reaches on these beams
        r_near = _nearest_surface_in_beam(sim, t, obj, bearings[max(0, beam - 1) : beam + 2], settings)
        r_true = r_near if r_near is not None else rng - 0.5 * obj.size[0]
        errors.append(r_peak - r_true)
        # on the object: between its near surface and its far side (speckle can favour the far rim)
        assert r_true - 0.2 <= r_peak <= r_true + max(obj.size) + 0.1, (t, obj.class_name, r_true, rng, r_peak)
    print(f"speckle {speckle}: peak - nearest surface in the fan (m):", np.round(errors, 3))
    if speckle == 0:
        assert np.median(np.abs(errors)) < 0.12  # without speckle: at the near surface


def test_pings_are_deterministic_by_generator_and_speckle_varies(run3_sim):
    sim = run3_sim
    st = sim.sonar_settings()
    a = sim.render_ping(40.0, st, np.random.default_rng([3, 911, 5]))
    b = sim.render_ping(40.0, st, np.random.default_rng([3, 911, 5]))
    c = sim.render_ping(40.0, st, np.random.default_rng([3, 911, 6]))
    assert a.dtype == np.float32 and a.shape == (st.n_ranges, st.beams)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # the speckle is multiplicative with unit mean power: the image's mean level is the same ping to ping
    assert np.mean(a**2) == pytest.approx(np.mean(c**2), rel=0.05)


def test_windowed_cast_matches_the_full_cast(run3_sim):
    """The sonar casts each primitive only over its block of beams x elevations: same echoes as a full cast."""
    sim = run3_sim
    st = replace(sim.sonar_settings(), speckle=0.0, noise_floor=0.0)
    for t in (30.0, 70.0, 120.0):
        o, R_ws = sim.sonar_pose(t)
        g = sim.sonar._grid(st)
        el = np.repeat(g.elevation[:, None], g.bearing.size, axis=1)
        d = R_ws @ np.stack([np.cos(el) * np.cos(g.bearing), np.cos(el) * np.sin(g.bearing), np.sin(el)]).reshape(3, -1)
        t_full, _n, obj_full, _r = sim.world.cast(o, d)
        # the same rays through the renderer's windows (no jitter: a generator that draws zeros)
        hits = np.zeros(obj_full.shape, bool)
        for i, e0, e1, b0, b1 in sim.sonar._windows(o, R_ws, g, 100.0):
            blk = (np.arange(e0, e1)[:, None] * g.bearing.size + np.arange(b0, b1)[None, :]).ravel()
            hits[blk[obj_full[blk] == sim.world.primitives[i].obj]] = True
        assert hits[obj_full >= 0].all()  # every object echo of the full cast lies in a window of its object
