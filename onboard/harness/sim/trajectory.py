"""The vehicle's ground-truth motion: laps of a rounded rectangle at constant-ish depth.

``Trajectory(scenario)`` is a pure function of time (seconds since the start of the run): the
same ``t`` always gives the same pose, so offline writers and live emulators agree. Position is
world NED (metres), attitude is ``world_R_body`` with body FRD, heading along the path tangent
plus a small wobble, small roll/pitch/heave/sway motion from a seeded sum of sines that fades
out while the vehicle rests (start and end dwell). Derivatives (velocity, acceleration, body
rates) come from central differences of that function.

``Trajectory(scenario, loop=True)`` repeats the dive forever (live simulation): during the end
dwell the vehicle glides back to its start pose (the lateral and depth offsets of the last lap
blend back to the first lap's), so ``pose(t)`` is continuous, with continuous velocity, across
every repetition, and time is taken modulo :attr:`period_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.frames import rot_from_rpy_batch, so3_log_batch
from onboard.harness.sim.scenario import Scenario


@dataclass
class State:
    """Vehicle state at times ``t`` (N samples)."""

    t: np.ndarray  # s since start
    position: np.ndarray  # (N, 3) world NED, m
    R: np.ndarray  # (N, 3, 3) world_R_body
    rpy: np.ndarray  # (N, 3) roll, pitch, yaw (ZYX), rad, yaw unwrapped
    velocity_world: np.ndarray  # (N, 3) m/s, NED
    accel_world: np.ndarray  # (N, 3) m/s^2, NED (kinematic, gravity not included)
    omega_body: np.ndarray  # (N, 3) rad/s, FRD

    @property
    def velocity_body(self) -> np.ndarray:
        return np.einsum("nji,nj->ni", self.R, self.velocity_world)


class Trajectory:
    """Ground-truth pose as a function of time for a scenario's laps."""

    def __init__(self, scenario: Scenario, *, loop: bool = False) -> None:
        tr = scenario.trajectory
        self.loop = loop
        self.spec = tr
        self.sign = 1.0 if tr.clockwise else -1.0  # +1: right turns (positive NED yaw rate)
        self.L = tr.length_m
        self.W = tr.width_m
        self.rc = tr.corner_radius_m
        self.ls = self.L - 2 * self.rc
        self.ws = self.W - 2 * self.rc
        self.arc = 0.5 * math.pi * self.rc
        self.perimeter = 2 * self.ls + 2 * self.ws + 4 * self.arc
        # segment table: (kind 0 straight / 1 arc, length)
        lens = [self.ls, self.arc, self.ws, self.arc, self.ls, self.arc, self.ws, self.arc]
        self.seg_kind = np.array([0, 1, 0, 1, 0, 1, 0, 1])
        self.seg_start = np.concatenate(([0.0], np.cumsum(lens)[:-1]))
        self.seg_len = np.array(lens)
        self.psi0 = math.radians(tr.heading_deg)
        self.centre = np.array([tr.center_north_m, tr.center_east_m])
        self.v = tr.speed_mps
        self.ta = tr.accel_time_s
        self.total_s = tr.laps * self.perimeter
        rng = np.random.default_rng([scenario.seed, 7071])
        self.wobble = {
            k: (rng.uniform(0.02, 0.22, 3), rng.uniform(0, 2 * np.pi, 3), rng.uniform(0.5, 1.0, 3))
            for k in ("roll", "pitch", "yaw", "heave", "sway")
        }
        self.offsets = np.array(tr.lap_offsets_m, dtype=float)
        self.depth_offsets = np.array(tr.lap_depth_offsets_m, dtype=float)
        # the speed profile is along the flown (offset) path: its length as a function of the base loop's s
        self._s_grid, self._len_grid = self._path_length_table()
        self.total_len = float(self._len_grid[-1])
        cruise = max(self.total_len - self.v * self.ta, 0.0)  # path length covered while cruising
        self.t_move0 = tr.start_dwell_s
        self.t_cruise_end = self.t_move0 + self.ta + cruise / self.v
        self.t_move_end = self.t_cruise_end + self.ta
        self.duration_s = self.t_move_end + tr.end_dwell_s

    def _path_length_table(self, step_m: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
        """(base-loop arc length s, length of the flown path up to s): the lateral offset stretches the arcs
        by (r + offset) / r and its lap-to-lap blend adds a sideways component."""
        n = max(2, int(math.ceil(self.total_s / step_m)) + 1)
        laps = np.arange(int(math.ceil(self.total_s / self.perimeter)))
        junctions = (laps[:, None] * self.perimeter + self.seg_start[None, :]).ravel()
        # grid cells must not straddle an arc/straight junction, where the stretch jumps
        s = np.unique(
            np.concatenate(
                [
                    np.linspace(0.0, self.total_s, n),
                    junctions[junctions < self.total_s],
                    junctions[junctions < self.total_s] - 1e-6,
                ]
            )
        )
        off = self._lap_blend(s, self.offsets, None) + self._sway(s)
        mid = 0.5 * (s[1:] + s[:-1])  # the stretch of each cell, evaluated inside it
        seg = np.clip(np.searchsorted(self.seg_start, np.mod(mid, self.perimeter), side="right") - 1, 0, 7)
        kappa = np.where(self.seg_kind[seg] == 1, 1.0 / self.rc, 0.0)
        off_mid = 0.5 * (off[1:] + off[:-1])
        slope = np.diff(off) / np.maximum(np.diff(s), 1e-12)
        stretch = np.hypot(1.0 + off_mid * kappa, slope)
        length = np.concatenate(([0.0], np.cumsum(stretch * np.diff(s))))
        return s, length

    @property
    def period_s(self) -> float:
        """Length of one dive; with ``loop`` the motion repeats with this period."""
        return self.duration_s

    # --- path geometry ----------------------------------------------------------------------------

    def _path_travelled(self, t: np.ndarray) -> np.ndarray:
        """Length of the flown path covered at time t: ramp up, cruise at ``speed_mps``, ramp down."""
        v, ta = self.v, self.ta
        tm = np.clip(t - self.t_move0, 0.0, None)
        ramp = v * tm * tm / (2 * ta)
        cruise = v * ta / 2 + v * (tm - ta)
        t_end = t - self.t_cruise_end
        decel = v * ta / 2 + v * (self.t_cruise_end - self.t_move0 - ta) + v * t_end - v * t_end * t_end / (2 * ta)
        ell = np.where(
            tm < ta, ramp, np.where(t < self.t_cruise_end, cruise, np.where(t < self.t_move_end, decel, self.total_len))
        )
        return np.clip(ell, 0.0, self.total_len)

    def _distance(self, t: np.ndarray) -> np.ndarray:
        """Arc length travelled along the base loop at time t."""
        return np.interp(self._path_travelled(t), self._len_grid, self._s_grid)

    def _loop_point(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Loop-local point (a forward along heading_deg, b to its right) and tangent angle, for arc length s."""
        sp = np.mod(s, self.perimeter)
        seg = np.clip(np.searchsorted(self.seg_start, sp, side="right") - 1, 0, 7)
        ds = sp - self.seg_start[seg]
        # corners of the rounded rectangle, start at the beginning of the left side heading +a
        half_a, half_b, rc = self.L / 2, self.W / 2, self.rc
        # straight starts (a, b) and headings (angle in the a-b plane, 0 = +a, +pi/2 = +b)
        starts = np.array(
            [[-half_a + rc, -half_b], [half_a, -half_b + rc], [half_a - rc, half_b], [-half_a, half_b - rc]]
        )
        heads = np.array([0.0, np.pi / 2, np.pi, 3 * np.pi / 2])
        centres = np.array(
            [
                [half_a - rc, -half_b + rc],
                [half_a - rc, half_b - rc],
                [-half_a + rc, half_b - rc],
                [-half_a + rc, -half_b + rc],
            ]
        )
        side = seg // 2
        is_arc = (seg % 2) == 1
        h0 = heads[side]
        a = np.where(is_arc, 0.0, starts[side, 0] + ds * np.cos(h0))
        b = np.where(is_arc, 0.0, starts[side, 1] + ds * np.sin(h0))
        phi = ds / rc
        # arc around centres[side], from heading h0 turning right by phi
        ca = centres[side, 0] + rc * np.cos(h0 - np.pi / 2 + phi)
        cb = centres[side, 1] + rc * np.sin(h0 - np.pi / 2 + phi)
        a = np.where(is_arc, ca, a)
        b = np.where(is_arc, cb, b)
        heading = h0 + np.where(is_arc, phi, 0.0)
        laps_done = np.floor(s / self.perimeter)
        return a, b, heading + 2 * np.pi * laps_done

    def _lap_blend(self, s: np.ndarray, values: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        lap = np.floor(np.clip(s, 0, self.total_s - 1e-9) / self.perimeter).astype(int)
        cur = values[lap % len(values)]
        prev = values[np.maximum(lap - 1, 0) % len(values)]
        # blend over the first straight (a quarter of a lap on a circular loop)
        frac = np.clip((s - lap * self.perimeter) / max(self.ls, 0.25 * self.perimeter, 0.5), 0.0, 1.0)
        w = frac * frac * (3 - 2 * frac)
        out = prev + (cur - prev) * w
        if self.loop and t is not None:  # glide back to the first lap's offsets during the end dwell
            back = _smoothstep((t - self.t_move_end) / max(self.spec.end_dwell_s, 1e-3))
            out = out + (values[0] - out) * back
        return out

    def _sway(self, s: np.ndarray) -> np.ndarray:
        """Lateral wobble (m) as a function of the distance along the loop (so the path-length table
        includes it and the speed stays continuous where arcs meet straights), zero at rest."""
        ramp = max(self.v * self.ta, 1e-3)
        fade = _smoothstep(s / ramp) * _smoothstep((self.total_s - s) / ramp)
        return self._wob("sway", s / self.v, self.spec.sway_amplitude_m) * fade

    def _calm(self, t: np.ndarray) -> np.ndarray:
        """Wobble amplitude factor: 0 at the start and end of the dive, 1 while moving (smooth ramps over the dwells)."""
        up = _smoothstep(t / max(self.t_move0, 1e-3)) if self.t_move0 > 0 else np.ones_like(t)
        end = self.spec.end_dwell_s
        down = _smoothstep((self.duration_s - t) / max(end, 1e-3)) if end > 0 else np.ones_like(t)
        return up * down

    def _wob(self, key: str, t: np.ndarray, amp: float) -> np.ndarray:
        f, ph, a = self.wobble[key]
        out = np.zeros_like(t)
        for k in range(3):
            out += a[k] * np.sin(2 * np.pi * f[k] * t + ph[k])
        return amp * out / a.sum()

    def pose(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(position (N, 3) world NED, rpy (N, 3) rad) at times t (s)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if self.loop:
            t = np.mod(t, self.period_s)
        tr = self.spec
        s = self._distance(t)
        a, b, heading = self._loop_point(s)
        off = self._lap_blend(s, self.offsets, t)
        calm = self._calm(t)
        # outward normal: for right turns the outside is on the left of travel
        out_a = np.cos(heading - np.pi / 2)
        out_b = np.sin(heading - np.pi / 2)
        moving = _smoothstep((t - self.t_move0) / self.ta) * _smoothstep((self.t_move_end - t) / self.ta + 1)
        sway = self._sway(s)
        a = a + (off + sway) * out_a
        b = b + (off + sway) * out_b
        b = b * self.sign
        heading = heading * self.sign
        c, sn = math.cos(self.psi0), math.sin(self.psi0)
        north = self.centre[0] + c * a - sn * b
        east = self.centre[1] + sn * a + c * b
        depth = (
            tr.depth_m + self._lap_blend(s, self.depth_offsets, t) + self._wob("heave", t, tr.heave_amplitude_m) * calm
        )
        yaw = (
            self.psi0
            + heading
            + math.radians(tr.yaw_wobble_deg) * self._wob("yaw", t, 1.0) * (0.3 + 0.7 * moving) * calm
        )
        rp = math.radians(tr.roll_pitch_amplitude_deg)
        roll = self._wob("roll", t, rp) * calm
        pitch = self._wob("pitch", t, rp) * 0.7 * calm
        return np.stack([north, east, depth], axis=1), np.stack([roll, pitch, yaw], axis=1)

    def state(self, t: np.ndarray | float) -> State:
        """Pose with derivatives at times t (central differences, h = 5 ms)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        h = 0.005
        pm, rm = self.pose(t - h)
        p0, r0 = self.pose(t)
        pp, rpp = self.pose(t + h)
        vel = (pp - pm) / (2 * h)
        acc = (pp - 2 * p0 + pm) / (h * h)
        Rm = rot_from_rpy_batch(rm[:, 0], rm[:, 1], rm[:, 2])
        R0 = rot_from_rpy_batch(r0[:, 0], r0[:, 1], r0[:, 2])
        Rp = rot_from_rpy_batch(rpp[:, 0], rpp[:, 1], rpp[:, 2])
        omega = so3_log_batch(np.einsum("nji,njk->nik", Rm, Rp)) / (2 * h)
        return State(t, p0, R0, r0, vel, acc, omega)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), world_R_body (3, 3)) at one time."""
        p, rpy = self.pose(t)
        return p[0], rot_from_rpy_batch(rpy[:, 0], rpy[:, 1], rpy[:, 2])[0]


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)
