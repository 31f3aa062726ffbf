"""Typed access to a ``SonarPing`` image: intensities as float [0, 1], range bins and beam lookup.

The ping is in the ``sonar`` frame (x forward along the boresight, y starboard, z down). ``bearings_rad`` are
azimuths about z, + = starboard, one per beam (column). The image is ``n_ranges x n_beams``, range-major
(row 0 = nearest), 8-bit or 16-bit little-endian samples. Row ``i`` covers ranges [i, i + 1) * resolution and
stands for its centre, ``(i + 0.5) * range_resolution_m``, as in drivers/oculus and onboard/harness/sim (the paper's
code used ``i * resolution``, half a bin short).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from onboard.bus import types as msgs


class SonarImageError(ValueError):
    """A ping whose sizes do not add up (counted and skipped by the callers)."""


@dataclass(frozen=True)
class SonarImage:
    """One decoded ping. Beams are sorted by bearing (ascending) whatever the order on the wire."""

    stamp_ns: int
    bearings_rad: np.ndarray  # (n_beams,) ascending, + starboard
    samples: np.ndarray  # (n_ranges, n_beams) raw uint8 / uint16, columns in bearing order
    full_scale: float  # 255 or 65535
    range_resolution_m: float
    range_max_m: float
    vertical_aperture_rad: float  # 0 when the ping does not state it
    horizontal_aperture_rad: float

    @property
    def n_ranges(self) -> int:
        return int(self.samples.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.samples.shape[1])

    @cached_property
    def intensity(self) -> np.ndarray:
        """(n_ranges, n_beams) float32 in [0, 1] (computed on first use)."""
        return self.samples.astype(np.float32) * np.float32(1.0 / self.full_scale)

    def values(self, rows: np.ndarray, beams: np.ndarray) -> np.ndarray:
        """Intensities in [0, 1] at (row, beam) pairs, without converting the whole image."""
        return self.samples[rows, beams].astype(np.float64) / self.full_scale

    @staticmethod
    def from_msg(msg: Any) -> SonarImage:
        """Decode a ``oasis_msgs/SonarPing``; raises :class:`SonarImageError` on inconsistent sizes."""
        nr, nb, bps = int(msg.n_ranges), int(msg.n_beams), int(msg.bytes_per_sample)
        if nr <= 0 or nb <= 0:
            raise SonarImageError(f"empty ping ({nr} ranges x {nb} beams)")
        if bps not in (1, 2):
            raise SonarImageError(f"bytes_per_sample {bps} (expected 1 or 2)")
        raw = np.asarray(msg.image, dtype=np.uint8)
        if raw.size != nr * nb * bps:
            raise SonarImageError(f"image has {raw.size} bytes, expected {nr} x {nb} x {bps} = {nr * nb * bps}")
        bearings = np.asarray(msg.bearings_rad, dtype=np.float64)
        if bearings.size != nb:
            raise SonarImageError(f"{bearings.size} bearings for {nb} beams")
        if not np.isfinite(bearings).all():
            raise SonarImageError("non-finite bearing")
        res = float(msg.range_resolution_m)
        if not (math.isfinite(res) and res > 0):
            raise SonarImageError(f"range resolution {res!r}")
        img = raw.reshape(nr, nb) if bps == 1 else raw.view("<u2").reshape(nr, nb)
        order = np.argsort(bearings, kind="stable")
        if not np.array_equal(order, np.arange(nb)):
            bearings, img = bearings[order], img[:, order]
        if np.any(np.diff(bearings) <= 0):
            raise SonarImageError("repeated bearings")
        return SonarImage(
            msgs.stamp_ns(msg),
            bearings,
            img,
            255.0 if bps == 1 else 65535.0,
            res,
            float(msg.range_m) if float(msg.range_m) > 0 else nr * res,
            max(0.0, float(msg.vertical_aperture_rad)),
            max(0.0, float(msg.horizontal_aperture_rad)),
        )

    # --- ranges -----------------------------------------------------------------------------
    @property
    def ranges_m(self) -> np.ndarray:
        """Range of every row (its centre), metres."""
        return (np.arange(self.n_ranges, dtype=np.float64) + 0.5) * self.range_resolution_m

    def range_of_bin(self, i: int) -> float:
        return (float(i) + 0.5) * self.range_resolution_m

    def bin_of_range(self, r: float) -> int:
        """Row containing range ``r`` (m), or -1 outside the image."""
        i = int(math.floor(r / self.range_resolution_m))
        return i if 0 <= i < self.n_ranges and r >= 0 else -1

    # --- beams ------------------------------------------------------------------------------
    def local_resolution(self) -> np.ndarray:
        """Angular spacing around each beam (rad): half the distance between its two neighbours."""
        return self._local_resolution

    @cached_property
    def _local_resolution(self) -> np.ndarray:
        b = self.bearings_rad
        if b.size == 1:
            return np.array([self.horizontal_aperture_rad or math.radians(1.0)])
        d = np.diff(b)
        out = np.empty_like(b)
        out[0], out[-1] = d[0], d[-1]
        out[1:-1] = 0.5 * (d[:-1] + d[1:])
        return out

    def beams_of_bearings(self, bearing_rad: np.ndarray) -> np.ndarray:
        """Index of the beam within half its local angular resolution of each bearing (rad), -1 where none."""
        q = np.atleast_1d(np.asarray(bearing_rad, dtype=np.float64))
        b = self.bearings_rad
        j = np.clip(np.searchsorted(b, q), 1, max(1, b.size - 1)) if b.size > 1 else np.zeros(q.shape, dtype=np.intp)
        if b.size > 1:
            left = j - 1
            j = np.where(np.abs(q - b[left]) <= np.abs(b[j] - q), left, j)
        half = 0.5 * self.local_resolution()[j]
        ok = np.abs(q - b[j]) <= half + 1e-12
        return np.where(ok & np.isfinite(q), j, -1)

    def beam_of_bearing(self, bearing_rad: float) -> int:
        """Index of the beam within half its local angular resolution of ``bearing_rad``, or -1."""
        return int(self.beams_of_bearings(np.array([bearing_rad]))[0])
