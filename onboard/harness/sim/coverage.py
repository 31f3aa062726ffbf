"""How often the sonar can range what the camera sees: camera/sonar overlap of a scenario.

Opti-acoustic fusion gives a camera detection a range only when the object is also inside the
sonar's fan. For camera frames at ``rate_hz`` (the perception rate), every object in view is
classified as

* *visible*: at least ``min_area_px`` pixels of it in the image,
* *fully visible*: visible and not cut by the image border,
* *in the aperture*: its centre inside the sonar's nominal horizontal and vertical aperture and
  within its range,
* *partly in the aperture*: some point of the elliptic cylinder inscribed in its bounding box
  inside the aperture and range (the fusion ranges another part of the mask when the centroid ray
  misses a narrow fan, so such an object can still get a range).

Two shares are reported: ``pair_share`` = fraction of (frame, visible object) pairs in the
aperture (the per-frame view), and ``pass_share`` = fraction of (frame, fully visible object)
pairs whose *pass* (the run of consecutive frames in which that object stays fully visible,
gaps of up to ``gap_frames`` bridged) holds at least one frame with the object in the aperture:
the object gets ranged at some point of the pass. ``part_pass_share`` is the same with the object
partly in the aperture.

``rendered=True`` uses the renderer's ground-truth masks; the default projects each object's
bounding box analytically (no occlusion, much faster), for sweeps over mounts and paths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from onboard.frames import rot_z
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.scenario import BUILTIN, load_scenario

_CUBE = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])


@dataclass
class Sighting:
    frame: int
    obj: int
    area_px: float
    full: bool  # not cut by the image border
    in_aperture: bool
    elevation_deg: float  # of the object centre in the sonar frame, + = below the boresight
    row_px: float  # image row of the object centre
    part_in_aperture: bool = False  # some point of the object's inscribed cylinder in the aperture


@dataclass
class CoverageReport:
    scenario: str
    frames: int
    sightings: list[Sighting] = field(default_factory=list)
    gap_frames: int = 1

    @property
    def visible(self) -> int:
        return len(self.sightings)

    @property
    def pair_share(self) -> float:
        """(frame, visible object) pairs with the object in the sonar aperture."""
        return _share(sum(s.in_aperture for s in self.sightings), len(self.sightings))

    @property
    def full_pair_share(self) -> float:
        """(frame, fully visible object) pairs with the object in the sonar aperture."""
        full = [s for s in self.sightings if s.full]
        return _share(sum(s.in_aperture for s in full), len(full))

    def passes(self) -> list[list[Sighting]]:
        """Runs of consecutive frames (gaps <= gap_frames) in which one object stays fully visible."""
        by_obj: dict[int, list[Sighting]] = {}
        for s in self.sightings:
            if s.full:
                by_obj.setdefault(s.obj, []).append(s)
        out = []
        for seq in by_obj.values():
            seq.sort(key=lambda s: s.frame)
            run = [seq[0]]
            for s in seq[1:]:
                if s.frame - run[-1].frame <= self.gap_frames + 1:
                    run.append(s)
                else:
                    out.append(run)
                    run = [s]
            out.append(run)
        return out

    @property
    def pass_share(self) -> float:
        """(frame, fully visible object) pairs whose pass has the object in the aperture at some frame."""
        ps = self.passes()
        covered = sum(len(p) for p in ps if any(s.in_aperture for s in p))
        return _share(covered, sum(len(p) for p in ps))

    @property
    def part_pass_share(self) -> float:
        """(frame, fully visible object) pairs whose pass has some part of the object in the aperture at some frame."""
        ps = self.passes()
        covered = sum(len(p) for p in ps if any(s.part_in_aperture or s.in_aperture for s in p))
        return _share(covered, sum(len(p) for p in ps))

    @property
    def passes_covered(self) -> float:
        """Fraction of passes with at least one frame in the aperture."""
        ps = self.passes()
        return _share(sum(any(s.in_aperture for s in p) for p in ps), len(ps))

    def as_dict(self) -> dict:
        return {
            "scenario": self.scenario,
            "frames": self.frames,
            "visible_pairs": self.visible,
            "pair_share": self.pair_share,
            "full_pair_share": self.full_pair_share,
            "pass_share": self.pass_share,
            "part_pass_share": self.part_pass_share,
            "passes": len(self.passes()),
            "passes_covered": self.passes_covered,
        }

    def summary(self) -> str:
        return (
            f"{self.scenario}: {self.frames} frames, {self.visible} visible pairs: in aperture "
            f"{self.pair_share:.0%} of visible, {self.full_pair_share:.0%} of fully visible; "
            f"ranged during the pass: {self.pass_share:.0%} of fully visible pairs "
            f"({self.part_pass_share:.0%} with a part of the object in the aperture), "
            f"{self.passes_covered:.0%} of {len(self.passes())} passes"
        )


def _share(a: int, b: int) -> float:
    return a / b if b else float("nan")


def coverage(
    sim: Simulation,
    rate_hz: float = 2.0,
    *,
    rendered: bool = False,
    min_area_px: int = 400,
    gap_frames: int = 1,
    t0_s: float | None = None,
    t1_s: float | None = None,
) -> CoverageReport:
    """Camera/sonar overlap over a scenario's dive (camera frames at ``rate_hz``)."""
    sc = sim.scenario
    settings = sim.sonar_settings()
    h_ap, v_ap = (math.radians(a) / 2 for a in settings.mode[:2])
    max_range = settings.range_m
    model = sim.camera.model
    w, h = model.width, model.height
    t0 = sc.trajectory.start_dwell_s if t0_s is None else t0_s
    t1 = sim.duration_s if t1_s is None else t1_s
    times = np.arange(t0, t1, 1.0 / rate_hz)
    report = CoverageReport(sc.name, len(times), gap_frames=gap_frames)
    objects = sim.objects
    boxes = [_object_corners(o) for o in objects]
    parts = [_object_part_points(o) for o in objects]
    for k, t in enumerate(times):
        t = float(t)
        p, R = sim.traj.at(t)
        cam, R_wc = sim.camera.camera_pose(p, R)
        o_s, R_ws = sim.sonar_pose(t)
        if rendered:
            frame = sim.render_frame(t, k)
            seen = []
            for v in sim.visible_objects(t, frame, min_area_px=min_area_px):
                m = v.mask
                full = not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())
                seen.append((v.id, float(v.area), full))
        else:
            seen = []
            for i, corners in enumerate(boxes):
                pc = (corners - cam) @ R_wc  # camera frame
                if (pc[:, 2] <= 0.05).any():
                    continue
                uv = model.project(pc)
                x0, y0 = uv.min(axis=0)
                x1, y1 = uv.max(axis=0)
                cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
                if cx1 <= cx0 or cy1 <= cy0:
                    continue
                area = (cx1 - cx0) * (cy1 - cy0) * 0.6  # a box's silhouette fills ~60 % of its bounding rectangle
                if area < min_area_px:
                    continue
                seen.append((i, area, x0 >= 0 and y0 >= 0 and x1 < w and y1 < h))
        for i, area, full in seen:
            obj = objects[i]
            d = R_ws.T @ (np.asarray(obj.position) - o_s)
            bearing = math.atan2(d[1], d[0])
            elev = math.atan2(d[2], math.hypot(d[0], d[1]))
            inside = abs(bearing) <= h_ap and abs(elev) <= v_ap and float(np.linalg.norm(d)) <= max_range
            dp = (parts[i] - o_s) @ R_ws  # sonar frame
            b_p = np.arctan2(dp[:, 1], dp[:, 0])
            e_p = np.arctan2(dp[:, 2], np.hypot(dp[:, 0], dp[:, 1]))
            part = bool(
                ((np.abs(b_p) <= h_ap) & (np.abs(e_p) <= v_ap) & (np.linalg.norm(dp, axis=1) <= max_range)).any()
            )
            c_cam = R_wc.T @ (np.asarray(obj.position) - cam)
            row = float(model.project(c_cam[None, :])[0, 1])
            report.sightings.append(Sighting(k, i, area, bool(full), bool(inside), math.degrees(elev), row, part))
    return report


def _object_corners(obj) -> np.ndarray:
    """World corners (8, 3) of an object's bounding box (size along its x, y, height; yaw)."""
    size = np.asarray(obj.size, dtype=float)
    size[2] = max(size[2], 0.02)
    return np.asarray(obj.position)[None, :] + (_CUBE * size[None, :]) @ rot_z(obj.yaw_rad).T


def _object_part_points(obj) -> np.ndarray:
    """World points (N, 3) of the elliptic cylinder inscribed in an object's bounding box (5 heights x the
    axis and 8 points on each of 2 rings): conservative for boxy objects, close to round ones."""
    size = np.asarray(obj.size, dtype=float)
    size[2] = max(size[2], 0.02)
    ring = [(0.0, 0.0)] + [
        (f * math.cos(a), f * math.sin(a)) for f in (0.25, 0.5) for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)
    ]
    local = np.array([[x, y, z] for x, y in ring for z in np.linspace(-0.5, 0.5, 5)])
    return np.asarray(obj.position)[None, :] + (local * size[None, :]) @ rot_z(obj.yaw_rad).T


def main(argv: list[str] | None = None) -> int:
    """``python -m onboard.harness.sim.coverage [--rendered] [run1 ...]``: print the overlap of scenarios."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="*", default=list(BUILTIN))
    ap.add_argument("--rendered", action="store_true", help="use rendered ground-truth masks (slower)")
    ap.add_argument("--rate", type=float, default=2.0, help="camera frames per second examined")
    ap.add_argument("--min-area", type=int, default=400, help="pixels for an object to count as visible")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="scenario override KEY=VALUE")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    for name in args.scenarios:
        rep = coverage(
            Simulation(load_scenario(name, args.overrides)),
            args.rate,
            rendered=args.rendered,
            min_area_px=args.min_area,
        )
        print(json.dumps(rep.as_dict()) if args.json else rep.summary())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
