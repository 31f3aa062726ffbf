"""Opti-acoustic fusion component: ``perception/objects`` + ``sonar/ping`` (+ ``dvl/velocity`` altitude) -> ``perception/measurements``.

For every camera frame of objects (the paper's Algorithm 1, made sound; the geometry is in
:mod:`onboard.nav.optiacoustic`):

1. pair the frame with the sonar ping nearest in stamp within ``fusion.max_skew_s``. If every buffered ping
   is older than the image, the frame waits (``fusion.max_pending_frames``) for a later, possibly nearer
   ping, until one arrives or the stream time passes image + skew; a frame with no ping in the window is
   unpaired (counted) and all its objects are unranged;
2. per object: undistort the centroid (camera intrinsics and plumb-bob distortion from ``camera``, scaled if
   the observation's image size differs), bearing/elevation of the undistorted ray, read the ping along the
   parallax-corrected ray (beam within half its local angular resolution of the bearing at each range,
   inside the vertical aperture), take the first, the strongest, or the most contrasted (above the median of its
   range row across beams: the seabed fills whole rows) return above ``fusion.intensity_threshold`` within
   [``range_min_m``, ``range_max_m``], excluding ranges that would put the object more than ``fusion.seabed_margin_m``
   below the seabed (``dvl/velocity`` altitude, ``fusion.seabed_check``; the vehicle taken as level). With
   ``fusion.consensus_samples`` > 0 (the default) the same is done on that many rays spread over the object's mask
   besides the centroid's, and the median of their ranges is put on the centroid ray: a single ray (above all the
   centroid's, or a mask pixel's when the centroid lies outside a narrow vertical fan) often ranges the seabed or a
   wall behind the object, or a net's far side; rays that disagree (robust spread over
   ``fusion.consensus_max_spread_m``) or too few returns (``fusion.consensus_min_rays``) give no measurement, and the
   spread squared is added to the covariance;
3. 3-D point in body FRD via ``frames.body_T_camera`` and ``frames.body_T_sonar``, covariance from
   (sigma_bearing, sigma_elevation, sigma_range) through the Jacobian. No range -> no measurement, counted in
   ``unranged_count``.

Output: one ``ObjectMeasurements`` per input frame (frame "body", stamp = image time, ``sonar_stamp_ns`` = the
ping used or 0), measurements carrying observation index, truth_id, class_id and embedding through.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from onboard.bus import types as msgs
from onboard.bus.masks import MaskError, rle_decode
from onboard.config import OasisConfig
from onboard.frames import RigidTransform
from onboard.nav.optiacoustic import (
    CameraModel,
    SonarReturn,
    camera_angles,
    camera_ray,
    measurement_covariance,
    pick_return,
    point_and_jacobian,
    ray_at_ranges,
    row_background,
)
from onboard.nav.sonar_image import SonarImage, SonarImageError
from onboard.runtime import HEALTH_DEGRADED, HEALTH_OK, HEALTH_STARTING, Output

log = logging.getLogger("oasis.nav.fusion")

OBJECTS, PING, MEASUREMENTS, DVL = "perception/objects", "sonar/ping", "perception/measurements", "dvl/velocity"


# what became of one observation: ranged, or the check that left it without a range
OUTCOMES = (
    "ranged",
    "unpaired",  # no sonar ping within fusion.max_skew_s of the image
    "bad_ping",
    "bad_centroid",
    "outside_fov",  # every ray through the mask outside the fan (bearing, vertical aperture) or the range window
    "below_seabed",
    "no_return",  # rays in the fan, none above fusion.intensity_threshold / min_contrast
    "too_few_rays",  # fewer than fusion.consensus_min_rays rays through the mask ranged
    "inconsistent",  # the rays' ranges spread over fusion.consensus_max_spread_m
)
_STAT_OF_OUTCOME = {
    "bad_centroid": "bad_centroid",
    "outside_fov": "outside_fov",
    "below_seabed": "below_seabed",
    "no_return": "no_return",
    "too_few_rays": "too_few_rays",
    "inconsistent": "inconsistent_range",
}


@dataclass
class FusionStats:
    frames: int = 0
    objects: int = 0
    measured: int = 0
    unranged: int = 0
    unpaired_frames: int = 0
    no_return: int = 0
    outside_fov: int = 0
    bad_centroid: int = 0
    pings: int = 0
    bad_pings: int = 0
    resolved_early: int = 0
    below_seabed: int = 0  # objects whose whole ray in the sonar fan lies below the seabed (DVL altitude)
    ranged_by_extent: int = 0  # centroid ray outside the fan, another part of the object's mask ranged
    inconsistent_range: int = 0  # the rays through the object's mask disagree on its range (fusion.consensus_*)
    too_few_rays: int = 0  # some rays through the mask ranged, fewer than fusion.consensus_min_rays

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _truth_id(obs: Any) -> int:
    try:
        return int(obs.truth_id)
    except (AttributeError, TypeError, ValueError):
        return -1


class _Ping:
    """A buffered ping, decoded on first use."""

    __slots__ = ("stamp_ns", "msg", "_image", "error", "_background")

    def __init__(self, stamp_ns: int, msg: Any) -> None:
        self.stamp_ns, self.msg, self.error = stamp_ns, msg, ""
        self._image: SonarImage | None = None
        self._background: np.ndarray | None = None

    def background(self) -> np.ndarray:
        """Per-row median intensity across beams of the decoded image (see ``row_background``), computed once."""
        if self._background is None:
            img = self._image
            self._background = row_background(img, np.arange(img.n_ranges))
        return self._background

    def image(self) -> SonarImage | None:
        if self._image is None and not self.error:
            try:
                self._image = SonarImage.from_msg(self.msg)
            except SonarImageError as exc:
                self.error = str(exc)
        return self._image


class FusionComponent:
    """Runtime component ``fusion`` (see the module docstring)."""

    name = "fusion"
    inputs = (OBJECTS, PING, DVL)

    def __init__(self, config: OasisConfig | None = None) -> None:
        cfg = config or OasisConfig()
        self.cfg = cfg.fusion
        self.camera = CameraModel.from_config(cfg.camera)
        self.body_T_camera = RigidTransform.from_config(cfg.frames.body_T_camera)
        self.body_T_sonar = RigidTransform.from_config(cfg.frames.body_T_sonar)
        self.sonar_T_camera = self.body_T_sonar.inverse() @ self.body_T_camera
        self.sigmas = (
            math.radians(self.cfg.sigma_bearing_deg),
            math.radians(self.cfg.sigma_elevation_deg),
            self.cfg.sigma_range_m,
        )
        self.stats = FusionStats()
        self._pings: list[_Ping] = []  # ascending stamps
        self._pending: deque[tuple[int, Any]] = deque()
        self._latest_ns = 0
        self._skew_ns = int(self.cfg.max_skew_s * 1e9)
        self._cameras: dict[tuple[int, int], CameraModel] = {}
        self._last_reason = ""
        # (truth id, outcome) -> observations: what became of each observation (evaluation audit only; the truth id
        # is -1 outside a simulation). Outcomes: OUTCOMES.
        self.truth_outcomes: Counter = Counter()
        self._dvl_z = float(cfg.frames.body_T_dvl.z)
        self._altitude: tuple[int, float] | None = None  # (stamp ns, m below the DVL) of the newest valid altitude

    # --- runtime interface ---------------------------------------------------------------------
    def handle(self, stream: str, msg: Any) -> list[Output]:
        try:
            stamp = msgs.stamp_ns(msg)
        except (AttributeError, TypeError, ValueError):
            return []
        self._latest_ns = max(self._latest_ns, stamp)
        if stream == PING:
            self._add_ping(stamp, msg)
        elif stream == DVL:
            self._add_altitude(stamp, msg)
            return []
        elif stream == OBJECTS:
            self._pending.append((stamp, msg))
            out = []
            while len(self._pending) > self.cfg.max_pending_frames:
                # the oldest waiting frame is resolved now with the pings buffered so far (never dropped)
                s, m = self._pending.popleft()
                self.stats.resolved_early += 1
                out.append(self._resolve(s, m))
            return out + self._flush()
        else:
            return []
        return self._flush()

    def tick(self, now_ns: int) -> list[Output]:
        self._latest_ns = max(self._latest_ns, int(now_ns))
        return self._flush()

    def health_status(self) -> tuple[int, str]:
        s = self.stats
        text = (
            f"frames {s.frames}, objects {s.objects}, measured {s.measured}, unranged {s.unranged} "
            f"(unpaired frames {s.unpaired_frames}, no return {s.no_return}, outside fov {s.outside_fov}), "
            f"ranged by extent {s.ranged_by_extent}, "
            f"pings {s.pings} (bad {s.bad_pings})"
        )
        if s.frames == 0:
            return HEALTH_STARTING, "waiting for objects; " + text
        if s.pings == 0 or (s.frames >= 5 and s.unpaired_frames > 0.5 * s.frames):
            return HEALTH_DEGRADED, "sonar pings missing or not within the skew; " + text
        return HEALTH_OK, text

    # --- seabed --------------------------------------------------------------------------------
    def _add_altitude(self, stamp: int, msg: Any) -> None:
        try:
            alt = float(msg.altitude_m)
            valid = bool(msg.valid)
        except (AttributeError, TypeError, ValueError):
            return
        if valid and math.isfinite(alt) and alt > 0 and (self._altitude is None or stamp >= self._altitude[0]):
            self._altitude = (stamp, alt)

    def seabed_z_body(self, stamp: int) -> float | None:
        """Body-frame z (m, down) of the seabed below the vehicle at ``stamp`` from the DVL altitude, or None
        (no altitude within ``fusion.altitude_max_age_s``, or the check is off). The vehicle is taken as level: its
        roll/pitch (a few degrees) is covered by ``fusion.seabed_margin_m``."""
        if not self.cfg.seabed_check or self._altitude is None:
            return None
        t, alt = self._altitude
        if abs(stamp - t) > int(self.cfg.altitude_max_age_s * 1e9):
            return None
        return self._dvl_z + alt

    # --- pairing -------------------------------------------------------------------------------
    def _add_ping(self, stamp: int, msg: Any) -> None:
        self.stats.pings += 1
        i = len(self._pings)
        while i > 0 and self._pings[i - 1].stamp_ns > stamp:
            i -= 1
        self._pings.insert(i, _Ping(stamp, msg))
        while len(self._pings) > self.cfg.ping_buffer_size:
            self._pings.pop(0)

    def _ready(self, stamp: int) -> bool:
        if self._pings and self._pings[-1].stamp_ns >= stamp:
            return True  # no later ping can be nearer than one already at or after the image
        return self._latest_ns >= stamp + self._skew_ns

    def _flush(self) -> list[Output]:
        out = []
        while self._pending and self._ready(self._pending[0][0]):
            stamp, msg = self._pending.popleft()
            out.append(self._resolve(stamp, msg))
        return out

    def _nearest_ping(self, stamp: int) -> _Ping | None:
        best, best_dt = None, None
        for p in self._pings:
            dt = abs(p.stamp_ns - stamp)
            if dt <= self._skew_ns and (best_dt is None or dt < best_dt):
                best, best_dt = p, dt
        return best

    # --- measurement ---------------------------------------------------------------------------
    def _camera_for(self, width: int, height: int) -> CameraModel:
        key = (int(width), int(height))
        cam = self._cameras.get(key)
        if cam is None:
            cam = self.camera.scaled_to(*key) if all(key) else self.camera
            if cam is not self.camera:
                log.warning(
                    "fusion: observations are %dx%d, intrinsics are for %dx%d: scaling them",
                    key[0],
                    key[1],
                    self.camera.width,
                    self.camera.height,
                )
            self._cameras[key] = cam
        return cam

    def _resolve(self, stamp: int, msg: Any) -> Any:
        s = self.stats
        s.frames += 1
        objects = list(msg.objects)
        s.objects += len(objects)
        ping = self._nearest_ping(stamp)
        image = ping.image() if ping is not None else None
        if ping is not None and image is None:
            s.bad_pings += 1
            self._last_reason = f"bad ping: {ping.error}"
        measurements = []
        if image is None:
            if ping is None:
                s.unpaired_frames += 1
            unranged = len(objects)
            for obs in objects:
                self.truth_outcomes[(_truth_id(obs), "unpaired" if ping is None else "bad_ping")] += 1
        else:
            unranged = 0
            camera = self._camera_for(msg.image_width, msg.image_height)
            seabed = self.seabed_z_body(stamp)
            for obs in objects:
                before = {k: getattr(s, v) for k, v in _STAT_OF_OUTCOME.items()}
                m = self._measure(obs, camera, image, ping, seabed)
                if m is None:
                    unranged += 1
                    why = next((k for k, v in _STAT_OF_OUTCOME.items() if getattr(s, v) > before[k]), "no_return")
                else:
                    measurements.append(m)
                    why = "ranged"
                self.truth_outcomes[(_truth_id(obs), why)] += 1
        s.unranged += unranged
        s.measured += len(measurements)
        return (
            MEASUREMENTS,
            msgs.ObjectMeasurements(
                header=msgs.header(stamp, "body"),
                sonar_stamp_ns=ping.stamp_ns if image is not None else 0,
                unranged_count=unranged,
                measurements=measurements,
            ),
        )

    def _measure(
        self, obs: Any, camera: CameraModel, image: SonarImage, ping: _Ping | None = None, seabed_z: float | None = None
    ) -> Any | None:
        s, c = self.stats, self.cfg
        u, v = float(obs.centroid_u), float(obs.centroid_v)
        if not (math.isfinite(u) and math.isfinite(v)):
            s.bad_centroid += 1
            return None
        x_n, y_n = camera.undistort(np.array([u]), np.array([v]))[0]
        theta, phi = camera_angles(float(x_n), float(y_n))
        res = image.range_resolution_m
        r_lo = max(c.range_min_m, 0.5 * res)
        r_hi = min(c.range_max_m, image.range_max_m)
        # rows whose centre (i + 0.5) res lies in the window
        rows = np.arange(
            max(0, int(math.ceil(r_lo / res - 0.5 - 1e-9))),
            min(image.n_ranges - 1, int(math.floor(r_hi / res - 0.5 + 1e-9))) + 1,
        )
        if rows.size == 0:
            s.no_return += 1
            return None
        ret, reason, below = self._return_on_ray(theta, phi, rows, image, ping, seabed_z)
        extent_var = 0.0
        if c.consensus_samples > 0 and not below:
            ret, extent_var, why = self._consensus_return(obs, camera, ret, rows, image, ping, seabed_z)
            if ret is None and why:
                reason = why
        elif ret is None and reason.startswith("outside") and not below and c.extent_samples > 0:
            ret, extent_var = self._return_on_mask(obs, camera, theta, phi, rows, image, ping, seabed_z)
        if ret is None:
            if reason.startswith("inconsistent"):
                s.inconsistent_range += 1
                return None
            if reason.startswith("too few"):
                s.too_few_rays += 1
                return None
            if reason.startswith("outside"):
                if below:
                    s.below_seabed += 1
                else:
                    s.outside_fov += 1
            else:
                s.no_return += 1
            return None
        try:
            p_body, J = point_and_jacobian(theta, phi, ret.range_m, self.body_T_camera, self.sonar_T_camera)
        except ValueError:
            s.outside_fov += 1
            return None
        sigma_r = math.sqrt(self.sigmas[2] ** 2 + image.range_resolution_m**2 / 12.0)
        C = measurement_covariance(J, self.sigmas[0], self.sigmas[1], sigma_r) + extent_var * np.eye(3)
        return msgs.ObjectMeasurement(
            observation_index=int(obs.index),
            truth_id=int(obs.truth_id),
            class_id=int(obs.class_id),
            bearing_rad=theta,
            elevation_rad=phi,
            range_m=ret.range_m,
            point_body=msgs.point(p_body),
            covariance_body=msgs.f64(C, 9),
            embedding_kind=obs.embedding_kind,
            embedding_rows=int(obs.embedding_rows),
            embedding=msgs.f32(obs.embedding),
        )

    def _consensus_return(
        self,
        obs: Any,
        camera: CameraModel,
        centre_ret: Any | None,
        rows: np.ndarray,
        image: SonarImage,
        ping: _Ping | None,
        seabed_z: float | None,
    ) -> tuple[Any | None, float, str]:
        """The object's range as the median of the returns on up to ``fusion.consensus_samples`` rays through its
        mask (spread evenly over it) and the centroid ray: one ray may catch the seabed or a wall behind the object
        (or, through a net, the object's far side), the object's own pixels agree. Returns (return at the median
        range, extra isotropic variance m^2 = the robust spread of the ranges squared, reason when rejected): fewer
        than ``fusion.consensus_min_rays`` rays with a return, or a spread over ``fusion.consensus_max_spread_m``
        (the rays do not agree on one object), gives no return."""
        c = self.cfg
        ranges = [] if centre_ret is None else [centre_ret.range_m]
        rets = [] if centre_ret is None else [centre_ret]
        angles = self._mask_ray_angles(obs, camera, int(c.consensus_samples))
        if not angles:  # no mask to sample (a point detection): the centroid ray alone
            return centre_ret, 0.0, ""
        for th, ph in angles:
            ret, _reason, _below = self._return_on_ray(th, ph, rows, image, ping, seabed_z)
            if ret is not None:
                ranges.append(ret.range_m)
                rets.append(ret)
        if len(ranges) < max(1, int(c.consensus_min_rays)):
            return None, 0.0, "too few rays" if ranges else ""
        r = np.asarray(ranges)
        med = float(np.median(r))
        spread = 1.4826 * float(np.median(np.abs(r - med)))
        if spread > c.consensus_max_spread_m:
            return None, 0.0, "inconsistent ranges across the mask"
        k = int(np.argmin(np.abs(r - med)))
        best = rets[k]
        if centre_ret is None:
            self.stats.ranged_by_extent += 1
        return SonarReturn(best.row, best.beam, med, best.intensity), spread**2, ""

    def _return_on_mask(
        self,
        obs: Any,
        camera: CameraModel,
        theta: float,
        phi: float,
        rows: np.ndarray,
        image: SonarImage,
        ping: _Ping | None,
        seabed_z: float | None,
    ) -> tuple[Any | None, float]:
        """The object's centroid ray is outside the sonar's fan (a narrow vertical aperture): range another part
        of the object instead. Up to ``fusion.extent_samples`` pixels of its mask, nearest the centroid first,
        are tried; the first return found gives the sonar range, which is then put on the centroid ray. Returns
        (return, extra isotropic variance m^2): the object's parts lie at different ranges, so the 3-D offset
        between the ranged part and the centroid at that range, halved, is added as a 1-sigma."""
        for th, ph in self._mask_ray_angles(obs, camera, int(self.cfg.extent_samples), nearest_centre_first=True):
            ret, _reason, _below = self._return_on_ray(th, ph, rows, image, ping, seabed_z)
            if ret is None:
                continue
            try:
                p_centre, _ = point_and_jacobian(theta, phi, ret.range_m, self.body_T_camera, self.sonar_T_camera)
                p_part, _ = point_and_jacobian(th, ph, ret.range_m, self.body_T_camera, self.sonar_T_camera)
            except ValueError:
                continue
            self.stats.ranged_by_extent += 1
            return ret, (0.5 * float(np.linalg.norm(p_centre - p_part))) ** 2
        return None, 0.0

    @staticmethod
    def _mask_ray_angles(
        obs: Any, camera: CameraModel, n: int, *, nearest_centre_first: bool = False
    ) -> list[tuple[float, float]]:
        """Camera angles (bearing, elevation; rad) of up to ``n`` pixels of the object's mask, spread evenly over its
        pixels in image order, or over them ordered by distance to the centroid (``nearest_centre_first``: the
        nearest come first); [] without a decodable, non-empty mask."""
        try:
            mask = rle_decode(obs.mask_rle, int(obs.mask_height), int(obs.mask_width))
        except (MaskError, ValueError):
            return []
        ys, xs = np.nonzero(mask)
        if xs.size == 0:
            return []
        us = (xs + 0.5) * camera.width / mask.shape[1]
        vs = (ys + 0.5) * camera.height / mask.shape[0]
        order = np.argsort((us - obs.centroid_u) ** 2 + (vs - obs.centroid_v) ** 2) if nearest_centre_first else None
        pick = np.unique(np.linspace(0, xs.size - 1, min(n, xs.size)).round().astype(int))
        if order is not None:
            pick = order[pick]
        return [camera_angles(float(x_n), float(y_n)) for x_n, y_n in camera.undistort(us[pick], vs[pick])]

    def _return_on_ray(
        self, theta: float, phi: float, rows: np.ndarray, image: SonarImage, ping: _Ping | None, seabed_z: float | None
    ) -> tuple[Any | None, str, bool]:
        """The sonar return along the camera ray (bearing ``theta``, elevation ``phi``): (return or None, reason,
        whether the whole ray in the fan lies below the seabed)."""
        c = self.cfg
        d = camera_ray(theta, phi)
        res = image.range_resolution_m
        ray = ray_at_ranges(d, self.sonar_T_camera, (rows + 0.5) * res)
        aperture = None
        if c.check_vertical_aperture:
            nominal = image.vertical_aperture_rad or math.radians(c.default_vertical_aperture_deg)
            aperture = nominal * c.vertical_aperture_factor
        allowed = None
        if seabed_z is not None:  # the camera cannot see below the seabed: no range may put the object there
            rho = np.where(ray.valid, ray.rho_m, 0.0)
            z_body = (rho[:, None] * d[None, :]) @ self.body_T_camera.R[2] + self.body_T_camera.t[2]
            allowed = z_body <= seabed_z + c.seabed_margin_m
        background = None
        if c.range_pick == "contrast":
            background = ping.background()[rows] if ping is not None else None
        ret, reason = pick_return(
            image,
            ray,
            rows,
            threshold=c.intensity_threshold,
            mode=c.range_pick,
            vertical_aperture_rad=aperture,
            allowed=allowed,
            background=background,
            min_contrast=c.min_contrast,
        )
        return ret, reason, bool(allowed is not None and not allowed.any())
