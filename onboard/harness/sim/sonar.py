"""The Oculus multibeam sonar model: beam geometry and a ray-cast intensity image.

Frame ``sonar``: x forward along the boresight, y starboard, z down; bearings + = starboard,
elevation + = down. The image is range-major (row 0 = nearest bin), ``n_beams`` columns at the
bearings of the device's table, which is **not uniform**: like the real Oculus it is uniform in
the sine of the bearing (0.26 deg at the edges, 0.22 deg at the centre of a 60 deg fan with
256 beams, as in the liboculus capture).

Image formation: a grid of rays (beam bearings x elevation samples across the vertical aperture,
with a Gaussian elevation beam pattern whose -3 dB width is the aperture) is cast into the world;
each hit returns ``reflectivity * (0.1 + 0.9 cos^2(incidence))`` weighted by the beam pattern,
accumulated into its range bin. Wire meshes return partially and let sound through. Added: a
surface-bounce multipath ghost of every object and wall echo at a longer (wrong) range,
residual absorption after the sonar's TVG, azimuth spreading by the beam width, range spreading
by the pulse length, multiplicative speckle, a noise floor and the ring-down near the array.
Then gain (percent -> +-20 dB), gamma (the fire message's byte, 255 = linear) and quantisation
to 8 or 16 bits.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np

from drivers.oculus.protocol import PART_NUMBERS as DEVICE_PART_NUMBERS
from onboard.harness.sim.geometry import Primitive, hit_distances, outward_normal, rotate
from onboard.harness.sim.world import FLOOR, WALL, World

# (model, masterMode) -> (horizontal aperture deg, vertical aperture deg, frequency Hz, azimuth beam width deg, max range m)
MODES: dict[tuple[str, int], tuple[float, float, float, float, float]] = {
    ("M750d", 1): (130.0, 20.0, 750e3, 1.0, 120.0),
    ("M750d", 2): (70.0, 12.0, 1.2e6, 0.6, 40.0),
    ("M1200d", 1): (130.0, 20.0, 1.2e6, 0.6, 40.0),
    ("M1200d", 2): (60.0, 12.0, 2.1e6, 0.4, 10.0),
}
#: the status datagram's part number of each simulated model, from the one table (docs/protocols.md 1.9)
PART_NUMBERS: dict[str, int] = {
    name: part for part, name in DEVICE_PART_NUMBERS.items() if name in {model for model, _mode in MODES}
}
MAX_RANGE_BINS = 700


@cache
def speckle_bank(n: int = 1024) -> np.ndarray:
    """(n, n) float32 square roots of standard-exponential samples (fully developed speckle amplitude), fixed seed."""
    return np.sqrt(np.random.default_rng(0x50CA).standard_exponential((n, n), dtype=np.float32))


def speed_of_sound(temperature_c: float, salinity_ppt: float, depth_m: float = 1.0) -> float:
    """Speed of sound in water (Mackenzie 1981), m/s."""
    T, S, D = temperature_c, salinity_ppt, depth_m
    return (
        1448.96
        + 4.591 * T
        - 5.304e-2 * T * T
        + 2.374e-4 * T**3
        + 1.340 * (S - 35)
        + 1.630e-2 * D
        + 1.675e-7 * D * D
        - 1.025e-2 * T * (S - 35)
        - 7.139e-13 * T * D**3
    )


def bearing_table_cdeg(n_beams: int, horizontal_aperture_deg: float) -> np.ndarray:
    """Bearings in 0.01 deg (int16), uniform in sin(bearing), symmetric, - = port."""
    half = math.radians(horizontal_aperture_deg / 2)
    s = np.linspace(-math.sin(half), math.sin(half), n_beams)
    return np.round(np.degrees(np.arcsin(s)) * 100).astype(np.int16)


def device_range_resolution(range_m: float, master_mode: int) -> float:
    """Range bin size the emulated device picks for a range: range / 700, no finer than the pulse allows."""
    finest = 0.004 if master_mode == 1 else 0.0025
    return max(finest, range_m / MAX_RANGE_BINS)


@dataclass(frozen=True)
class SonarSettings:
    """What one ping is taken with (from the scenario offline, from the fire message live)."""

    model: str = "M750d"
    master_mode: int = 1
    range_m: float = 10.0
    range_resolution_m: float = 0.02
    beams: int = 256
    gain_percent: float = 50.0
    gamma: int = 127
    speckle: float = 1.0
    noise_floor: float = 0.015
    absorption_db_per_m: float = 0.25
    multipath_gain: float = 0.25
    elevation_samples: int = 96

    @property
    def mode(self) -> tuple[float, float, float, float, float]:
        return MODES[(self.model, self.master_mode)]

    @property
    def n_ranges(self) -> int:
        return max(1, int(round(self.range_m / self.range_resolution_m)))


@dataclass(frozen=True)
class _Grid:
    """The ray grid of a beam pattern: elevation rows x beam columns, in the sonar frame."""

    elevation: np.ndarray  # (n_el,) rad, ascending
    weight: np.ndarray  # (n_el,) elevation beam pattern x sample spacing
    bearing: np.ndarray  # (n_b,) rad, ascending
    cos_b: np.ndarray  # (n_b,) float32
    sin_b: np.ndarray
    step: float  # elevation sample spacing, rad
    ray_weight: np.ndarray  # (n_el * n_b,) float32, weight of each ray (row-major)
    ray_beam: np.ndarray  # (n_el * n_b,) beam index of each ray
    elevation_list: list[float]  # for bisect (much cheaper than np.searchsorted per primitive)
    bearing_list: list[float]


class SonarRenderer:
    """Renders intensity images of a world for sonar poses."""

    def __init__(self, world: World) -> None:
        self.world = world
        self._grid_cache: dict[tuple, _Grid] = {}
        prims = world.primitives
        self._centres = np.array([p.t for p in prims]).reshape(-1, 3)
        self._radii = np.array([p.bound_r for p in prims])
        self._mesh = np.array([p.material.is_mesh for p in prims], dtype=bool)

    def bearings_rad(self, settings: SonarSettings) -> np.ndarray:
        return np.radians(bearing_table_cdeg(settings.beams, settings.mode[0]) / 100.0)

    def _grid(self, settings: SonarSettings) -> _Grid:
        key = (settings.model, settings.master_mode, settings.beams, settings.elevation_samples)
        g = self._grid_cache.get(key)
        if g is None:
            _h, v_deg, _f, _bw, _max = settings.mode
            bear = self.bearings_rad(settings)
            half = math.radians(v_deg) * 0.8
            elev = np.linspace(-half, half, settings.elevation_samples)
            sigma = math.radians(v_deg) / 2.3548
            weight = np.exp(-0.5 * (elev / sigma) ** 2)
            weight *= (2 * half / settings.elevation_samples) / (math.sqrt(2 * math.pi) * sigma)
            n_b = bear.size
            g = _Grid(
                elev,
                weight,
                bear,
                np.cos(bear).astype(np.float32),
                np.sin(bear).astype(np.float32),
                math.radians(v_deg) * 1.6 / settings.elevation_samples,
                np.repeat(weight.astype(np.float32), n_b),
                np.tile(np.arange(n_b), elev.size),
                elev.tolist(),
                bear.tolist(),
            )
            self._grid_cache[key] = g
        return g

    def _windows(
        self, origin: np.ndarray, R_ws: np.ndarray, g: _Grid, max_range: float
    ) -> list[tuple[int, int, int, int, int]]:
        """(primitive index, first row, end row, first beam, end beam) of the ray blocks that may hit each primitive.

        A primitive's bounding sphere seen from the sonar spans an angular radius ``a`` around
        its centre direction (bearing ``b``, elevation ``e``): rays within it lie in
        ``|elevation - e| <= a`` and ``|bearing - b| <= asin(sin a / cos(|e| + a))``.
        """
        if self._centres.size == 0:
            return []
        c = (self._centres - origin[None, :]) @ R_ws  # (P, 3) sonar frame
        r = self._radii
        dist = np.linalg.norm(c, axis=1)
        keep = (dist - r < max_range) & (c[:, 0] + r > 0)
        out = []
        n_el, n_b = g.elevation.size, g.bearing.size
        pad = g.step  # elevation jitter (half a step) plus slack
        for i in np.flatnonzero(keep):
            if dist[i] <= r[i] * 1.01:
                out.append((int(i), 0, n_el, 0, n_b))
                continue
            a = math.asin(r[i] / dist[i])
            az = math.atan2(c[i, 1], c[i, 0])
            el = math.atan2(c[i, 2], math.hypot(c[i, 0], c[i, 1]))
            e0 = bisect.bisect_left(g.elevation_list, el - a - pad)
            e1 = bisect.bisect_right(g.elevation_list, el + a + pad)
            if e1 <= e0:
                continue
            if abs(el) + a >= math.pi / 2 - 0.05:
                b0, b1 = 0, n_b
            else:
                da = math.asin(min(1.0, math.sin(a) / math.cos(abs(el) + a))) + 1e-3
                b0 = bisect.bisect_left(g.bearing_list, az - da)
                b1 = bisect.bisect_right(g.bearing_list, az + da)
            if b1 > b0:
                out.append((int(i), e0, e1, b0, b1))
        return out

    def render(
        self, origin: np.ndarray, R_ws: np.ndarray, settings: SonarSettings, rng: np.random.Generator
    ) -> np.ndarray:
        """Linear echo intensity (n_ranges, n_beams) float32, ~[0, 1.5], for a sonar at ``origin`` with ``world_R_sonar``."""
        g = self._grid(settings)
        world = self.world
        n_el, n_b = g.elevation.size, g.bearing.size
        # jitter the elevation samples every ping: banding from the discrete rays becomes noise
        el = (g.elevation[:, None] + rng.uniform(-0.5, 0.5, (n_el, n_b)) * g.step).astype(np.float32)
        ce = np.cos(el)
        d3 = rotate(R_ws, np.stack([ce * g.cos_b[None, :], ce * g.sin_b[None, :], np.sin(el)]))  # (3, n_el, n_b) world
        d = d3.reshape(3, -1)
        n_r = settings.n_ranges
        res = settings.range_resolution_m
        alpha = settings.absorption_db_per_m * math.log(10) / 10.0
        origin = np.asarray(origin, dtype=np.float64)
        t, kind, cosi = world.pool_first(origin, d)
        refl = np.where(
            kind == FLOOR,
            np.float32(world.floor_reflectivity),
            np.where(kind == WALL, np.float32(world.wall_reflectivity), np.float32(0.0)),
        )
        is_obj = np.zeros(t.shape, dtype=bool)
        windows = self._windows(origin, R_ws, g, settings.range_m)
        prims = world.primitives
        mesh_windows = []
        for i, e0, e1, b0, b1 in windows:
            prim = prims[i]
            if prim.material.is_mesh:
                mesh_windows.append((i, e0, e1, b0, b1))
                continue
            idx, o_l, d_l = self._block(prim, origin, d3, e0, e1, b0, b1, n_b)
            t_in, _t_out = hit_distances(prim, o_l, d_l)
            k = np.flatnonzero(t_in < t[idx])
            if k.size == 0:
                continue
            j = idx[k]
            tk = t_in[k]
            dk = d_l[:, k]
            n_l = outward_normal(prim, o_l + dk * tk[None, :])
            t[j] = tk
            cosi[j] = np.abs((n_l * dk).sum(axis=0))
            refl[j] = prim.material.reflectivity
            is_obj[j] = True
        w = g.ray_weight
        beam_index = g.ray_beam
        energy = refl * (np.float32(0.1) + np.float32(0.9) * cosi * cosi) * w * np.exp(np.float32(-alpha) * t)
        ranges = [t]
        energies = [energy]
        beams = [beam_index]
        # see-through meshes: partial echoes at their front and back, and a little shadow
        for i, e0, e1, b0, b1 in mesh_windows:
            prim = prims[i]
            idx, o_l, d_l = self._block(prim, origin, d3, e0, e1, b0, b1, n_b)
            t_in, t_out = hit_distances(prim, o_l, d_l)
            m_refl = prim.material.reflectivity
            for tl in (t_in, t_out):
                ok = np.flatnonzero(tl < t[idx])
                if ok.size:
                    j = idx[ok]
                    ranges.append(tl[ok])
                    energies.append(m_refl * 0.6 * w[j] * np.exp(-alpha * tl[ok]))
                    beams.append(beam_index[j])
            through = idx[t_in < t[idx]]
            energy[through] *= 0.7
        # surface-bounce ghosts of object and wall echoes: path sonar -> target -> surface -> sonar
        strong = np.flatnonzero(is_obj | (refl >= world.wall_reflectivity - 1e-6))
        if settings.multipath_gain > 0 and strong.size:
            ts = t[strong]
            p = origin[:, None] + d[:, strong] * ts[None, :]
            mirror = np.array([origin[0], origin[1], -origin[2]])[:, None]
            r_mirror = np.sqrt(((p - mirror) ** 2).sum(axis=0))
            r_ghost = 0.5 * (ts + r_mirror)
            ranges.append(r_ghost)
            energies.append(settings.multipath_gain * energy[strong] * np.exp(-alpha * (r_ghost - ts) * 2))
            beams.append(beam_index[strong])
        r_all = np.concatenate(ranges)
        e_all = np.concatenate(energies)
        b_all = np.concatenate(beams)
        bins = (r_all * (1.0 / res)).astype(np.int64)
        keep = (bins >= 0) & (bins < n_r) & (r_all >= 0)
        flat = bins[keep] * n_b + b_all[keep]
        img = np.bincount(flat, weights=e_all[keep], minlength=n_r * n_b).reshape(n_r, n_b)
        # beam width across beams, pulse length along range (~2 cm)
        beam_step = math.radians(settings.mode[0]) / n_b
        sig_b = max(0.3, math.radians(settings.mode[3]) / 2.3548 / beam_step)
        sig_r = max(0.5, 0.02 / res)
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigmaX=sig_b, sigmaY=sig_r)
        # amplitude, normalised per 2 cm of range so objects read ~0.7-1 at any bin size
        np.maximum(img, 0.0, out=img)
        img *= np.float32((0.02 / res) / 0.016)
        amp = cv2.sqrt(img)
        if settings.speckle > 0:
            sp = self._sqrt_exponential(amp.shape, rng) * np.float32(settings.speckle)
            sp += np.float32(1.0 - settings.speckle)
            amp *= sp
        amp += self._ring(n_r, res)[:, None]
        # Rayleigh noise floor: sqrt(2 E), E standard exponential
        amp += np.float32(settings.noise_floor * math.sqrt(2.0)) * self._sqrt_exponential(amp.shape, rng)
        return amp

    @staticmethod
    def _sqrt_exponential(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
        """sqrt of standard-exponential samples (Rayleigh / sqrt 2): a crop of a fixed bank at offsets drawn
        from ``rng`` (fresh draws when the image is larger than the bank)."""
        bank = speckle_bank()
        h, w = shape
        if h > bank.shape[0] or w > bank.shape[1]:
            return cv2.sqrt(rng.standard_exponential(shape, dtype=np.float32))
        oy = int(rng.integers(0, bank.shape[0] - h + 1))
        ox = int(rng.integers(0, bank.shape[1] - w + 1))
        return bank[oy : oy + h, ox : ox + w]

    def _ring(self, n_r: int, res: float) -> np.ndarray:
        """Ring-down of the transducer near the array, per range bin."""
        key = ("ring", n_r, res)
        ring = self._grid_cache.get(key)  # type: ignore[arg-type]
        if ring is None:
            r_axis = (np.arange(n_r, dtype=np.float32) + 0.5) * res
            ring = (0.35 * np.exp(-r_axis / 0.12)).astype(np.float32)
            self._grid_cache[key] = ring  # type: ignore[assignment]
        return ring  # type: ignore[return-value]

    @staticmethod
    def _block(
        prim: Primitive, origin: np.ndarray, d3: np.ndarray, e0: int, e1: int, b0: int, b1: int, n_b: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flat ray indices, local origin (3, 1) and local directions (3, M) of a block of the ray grid."""
        idx = (np.arange(e0, e1)[:, None] * n_b + np.arange(b0, b1)[None, :]).ravel()
        o_l = (prim.R.T @ (origin - prim.t)).astype(np.float32)[:, None]
        d_l = rotate(prim.R.T, d3[:, e0:e1, b0:b1]).reshape(3, -1)
        return idx, o_l, d_l

    @staticmethod
    def quantise(intensity: np.ndarray, settings: SonarSettings, bits: int) -> np.ndarray:
        """Gain, gamma and quantisation -> uint8 or uint16 image (n_ranges, n_beams)."""
        gain = 10.0 ** ((settings.gain_percent - 50.0) / 50.0)
        x = np.clip(intensity * gain * 0.8, 0.0, 1.0)
        g = max(settings.gamma, 1) / 255.0
        y = np.power(x, g)
        if bits == 16:
            return np.round(y * 65535.0).astype(np.uint16)
        return np.round(y * 255.0).astype(np.uint8)

    @staticmethod
    def row_gains(settings: SonarSettings) -> np.ndarray:
        """Per-row gain values the device reports with gain rows on (float32, linear)."""
        gain = 10.0 ** ((settings.gain_percent - 50.0) / 50.0)
        r = (np.arange(settings.n_ranges, dtype=np.float32) + 0.5) * settings.range_resolution_m
        return (gain * (1.0 + r) ** 2).astype(np.float32)


def fan_image(image: np.ndarray, bearings_rad: np.ndarray, range_resolution_m: float, width: int = 800) -> np.ndarray:
    """Cartesian fan view (uint8 BGR, sonar at the bottom centre) of a range-major sonar image."""
    img = image.astype(np.float32)
    if image.dtype == np.uint16:
        img = img / 257.0
    n_r, n_b = img.shape
    r_max = n_r * range_resolution_m
    half = float(np.max(np.abs(bearings_rad)))
    height = int(width / 2 / max(math.sin(half), 0.3)) if half < math.pi / 2 else width // 2
    height = min(height, width)
    scale = height / r_max
    xs = (np.arange(width, dtype=np.float32) - width / 2) / scale
    ys = (height - np.arange(height, dtype=np.float32)) / scale
    X, Y = np.meshgrid(xs, ys)
    R = np.hypot(X, Y)
    TH = np.arctan2(X, Y)
    beam = np.interp(TH, bearings_rad, np.arange(n_b, dtype=np.float32), left=-10, right=-10).astype(np.float32)
    rbin = (R / range_resolution_m - 0.5).astype(np.float32)
    out = cv2.remap(img, beam, rbin, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out[(beam < 0) | (rbin > n_r - 1)] = 0
    u8 = np.clip(out, 0, 255).astype(np.uint8)
    colour = cv2.applyColorMap(u8, cv2.COLORMAP_INFERNO)
    for k in range(1, int(r_max) + 1):
        cv2.ellipse(
            colour,
            (width // 2, height),
            (int(k * scale), int(k * scale)),
            -90,
            -math.degrees(half),
            math.degrees(half),
            (80, 80, 80),
            1,
        )
    return colour
