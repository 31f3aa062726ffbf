"""Fault injection between a recording (or a synthetic dive) and the lockstep pipeline, and the checks of what is sent.

A fault is a function ``messages -> messages`` over ``(stream, stamp_ns, msg)`` items in stamp order (what
:class:`onboard.runtime.LockstepPipeline` and ``RecordingReader.decoded`` use), so the same faults apply to a
simulated recording and to a synthetic dive (:mod:`onboard.harness.synthetic.mapping`):

- :func:`dropout`: a sensor (or a derived stream) silent for a window: DVL dropout (``dvl/velocity``), sonar dropout
  (``sonar/ping``), camera dark (``camera/image``; ``perception/measurements`` on a synthetic dive, where no object
  can be measured without either);
- :func:`wrong_range`: one object measurement with a wildly wrong sonar range (the point moved along its bearing);
- :func:`moved_object`: an object displaced in the world mid-dive (its measurements follow it);
- :func:`odometry_drift`: what the EKF's output does in a DVL dropout on a synthetic dive (an unaided velocity error
  integrated over the window, the covariance growing with it; the offset stays afterwards);
- :class:`ForcedAssociation`: a wrong data association forced into the mapper's graph (not a stream fault: it
  wraps the mapper's associator for one frame).

:func:`sent_stream_report` checks what is sent against the truth: continuity (no step beyond the odometry's own
motion plus the correction's bounded rate and a small bound, except declared resets), consistency (NEES of the sent
position against the truth), and divergence (the sent error against the odometry's).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.stats import chi2

from onboard.bus import types as msgs
from onboard.mapping.association import Match
from onboard.mapping.correction import CorrectionComponent
from onboard.mapping.mapper import Mapper
from onboard.runtime import LockstepPipeline

Item = tuple[str, int, Any]
Fault = Callable[[Iterable[Item]], Iterator[Item]]
NS = 1_000_000_000


def dropout(streams: Iterable[str], start_ns: int, duration_s: float) -> Fault:
    """No message of ``streams`` in [start, start + duration)."""
    names, end_ns = set(streams), start_ns + int(duration_s * NS)

    def apply(items: Iterable[Item]) -> Iterator[Item]:
        for item in items:
            if item[0] in names and start_ns <= item[1] < end_ns:
                continue
            yield item

    return apply


def _with_points(msg: Any, edit: Callable[[int, Any, np.ndarray], np.ndarray | None]) -> Any:
    """A copy of an ObjectMeasurements with ``edit(index, measurement, point) -> new point or None`` applied."""
    out = copy.deepcopy(msg)
    for i, m in enumerate(out.measurements):
        p = np.array([m.point_body.x, m.point_body.y, m.point_body.z], dtype=float)
        q = edit(i, m, p)
        if q is not None:
            m.point_body = msgs.point(q)
    return out


def wrong_range(at_ns: int, range_factor: float = 3.0, stream: str = "perception/measurements") -> Fault:
    """The first object measurement at or after ``at_ns`` gets its range multiplied by ``range_factor`` (the sonar
    picked a far wrong return: the point moves along the camera bearing); its covariance is left as reported."""
    done = [False]

    def apply(items: Iterable[Item]) -> Iterator[Item]:
        for name, stamp, msg in items:
            if not done[0] and name == stream and stamp >= at_ns and len(msg.measurements):
                done[0] = True
                msg = _with_points(msg, lambda i, m, p: p * range_factor if i == 0 else None)
            yield name, stamp, msg

    return apply


def moved_object(
    truth_id: int,
    offset_world: np.ndarray,
    from_ns: int,
    world_R_body_at: Callable[[int], np.ndarray],
    stream: str = "perception/measurements",
) -> Fault:
    """Object ``truth_id`` is displaced by ``offset_world`` (m, world NED) from ``from_ns`` on: its measurements
    (body FRD points) move by ``R^T offset`` with the vehicle's true attitude ``world_R_body_at(stamp)``."""
    off = np.asarray(offset_world, dtype=float)

    def apply(items: Iterable[Item]) -> Iterator[Item]:
        for name, stamp, msg in items:
            if name == stream and stamp >= from_ns and any(int(m.truth_id) == truth_id for m in msg.measurements):
                shift = world_R_body_at(stamp).T @ off
                msg = _with_points(msg, lambda i, m, p, d=shift: p + d if int(m.truth_id) == truth_id else None)
            yield name, stamp, msg

    return apply


def odometry_drift(
    start_ns: int, duration_s: float, velocity_error_mps: np.ndarray, sigma_mps: float, stream: str = "nav/odometry"
) -> Fault:
    """An unaided velocity error ``velocity_error_mps`` (world NED) integrated over the window, the position
    covariance growing by ``(sigma_mps * elapsed)^2`` per axis; after the window the offset and the variance stay."""
    v = np.asarray(velocity_error_mps, dtype=float)
    end_ns = start_ns + int(duration_s * NS)

    def apply(items: Iterable[Item]) -> Iterator[Item]:
        for name, stamp, msg in items:
            if name == stream and stamp >= start_ns:
                elapsed = (min(stamp, end_ns) - start_ns) * 1e-9
                msg = copy.deepcopy(msg)
                p = msg.pose.pose.position
                d = v * elapsed
                msg.pose.pose.position = msgs.point((p.x + d[0], p.y + d[1], p.z + d[2]))
                cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6).copy()
                cov[:3, :3] += np.eye(3) * (sigma_mps * elapsed) ** 2
                msg.pose.covariance = msgs.f64(cov, 36)
            yield name, stamp, msg

    return apply


def chain(items: Iterable[Item], faults: Iterable[Fault]) -> Iterator[Item]:
    """``items`` through every fault in turn."""
    out: Iterable[Item] = items
    for f in faults:
        out = f(out)
    return iter(out)


class ForcedAssociation:
    """Wraps a mapper's associator: from the first frame at or after ``at_ns`` with a graph landmark other than the
    measured object's, ``frames`` frames get their first measurement matched to that landmark, whatever the gates
    say (a wrong association forced into the graph; ``frames`` > 1: a look-alike confused persistently).
    ``forced`` is the (stamp, landmark id) of the first, or None; ``count`` how many were forced."""

    def __init__(self, mapper: Any, at_ns: int, frames: int = 1) -> None:
        self.mapper, self.at_ns, self.frames = mapper, at_ns, frames
        self.forced: tuple[int, int] | None = None
        self.count = 0
        self._inner = mapper.associator.associate
        self._stamp = 0
        inner_process = mapper._process_frame

        def process(stamp: int, meas: list) -> None:
            self._stamp = stamp
            inner_process(stamp, meas)

        mapper._process_frame = process
        mapper.associator.associate = self._associate

    def _associate(self, meas, pose, cands, joint):
        result = self._inner(meas, pose, cands, joint)
        if self.count >= self.frames or self._stamp < self.at_ns or not meas:
            return result
        table = self.mapper.table.landmarks
        wrong = [c.id for c in cands if c.in_graph and table[c.id].truth_id != meas[0].truth_id]
        if self.forced is not None:
            wrong = [i for i in wrong if i == self.forced[1]]
        if not wrong:
            return result
        target = wrong[0]
        result.matches = [m for m in result.matches if m.measurement != 0 and m.landmark != target]
        result.new = [i for i in result.new if i != 0]
        result.ambiguous = [i for i in result.ambiguous if i != 0]
        result.uncertain = [i for i in result.uncertain if i != 0]
        result.matches.append(Match(0, target, 0.0, 0.0))
        if self.forced is None:
            self.forced = (self._stamp, target)
        self.count += 1
        return result


@dataclass
class SentStreamReport:
    """What was sent, against the truth and the odometry (module docstring). Positions world NED, metres."""

    samples: int
    max_step_excess_m: float  # largest |sent step - odometry step| beyond the allowed correction motion
    steps_over_bound: int  # steps beyond it that were not declared resets
    declared_resets: int
    nees_mean: float  # mean NEES of the sent position (3 dof)
    nees_share_over_99: float  # share of samples beyond the chi-square(3) 99 % quantile
    max_error_m: float
    max_error_odometry_m: float
    max_excess_over_odometry_m: float  # max over time of |e_sent| - |e_odom|
    rmse_m: float
    rmse_odometry_m: float
    notes: list[str] = field(default_factory=list)

    def text(self) -> str:
        return (
            f"{self.samples} sent, step excess max {100 * self.max_step_excess_m:.1f} cm ({self.steps_over_bound} over), "
            f"{self.declared_resets} resets, NEES mean {self.nees_mean:.2f} ({100 * self.nees_share_over_99:.1f} % > "
            f"chi2 99 %), error max {self.max_error_m:.2f} m (odometry {self.max_error_odometry_m:.2f}), "
            f"excess over odometry max {self.max_excess_over_odometry_m:.2f} m, RMSE {self.rmse_m:.3f} "
            f"(odometry {self.rmse_odometry_m:.3f}) m"
        )


def _position(msg: Any) -> np.ndarray:
    p = msg.pose.pose.position
    return np.array([p.x, p.y, p.z], dtype=float)


def sent_stream_report(
    sent: list[tuple[int, Any]],
    odometry: dict[int, Any],
    truth_at: Callable[[int], np.ndarray],
    reset_stamps: set[int],
    rate_mps: float,
    step_bound_m: float = 0.01,
) -> SentStreamReport:
    """Check the sent stream (nav/corrected, stamp order) against the odometry it was made from (by stamp) and the
    truth position ``truth_at(stamp)``. A step may exceed the odometry's own by ``rate_mps * dt`` (the correction's
    bounded rate) plus ``step_bound_m``; a sent pose stamped in ``reset_stamps`` is a declared reset."""
    excess_max, over = 0.0, 0
    nees, err, err_o = [], [], []
    prev = None
    q99 = float(chi2.ppf(0.99, 3))
    for stamp, msg in sent:
        p = _position(msg)
        o = _position(odometry[stamp])
        t = truth_at(stamp)
        cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)[:3, :3]
        e = p - t
        nees.append(float(e @ np.linalg.solve(cov, e)))
        err.append(float(np.linalg.norm(e)))
        err_o.append(float(np.linalg.norm(o - t)))
        if prev is not None:
            ps, pp, po = prev
            dt = (stamp - ps) * 1e-9
            excess = float(np.linalg.norm((p - pp) - (o - po))) - rate_mps * dt
            if stamp not in reset_stamps:
                excess_max = max(excess_max, excess)
                over += excess > step_bound_m
        prev = (stamp, p, o)
    nees_a = np.array(nees)
    err_a, err_o_a = np.array(err), np.array(err_o)
    return SentStreamReport(
        samples=len(sent),
        max_step_excess_m=excess_max,
        steps_over_bound=int(over),
        declared_resets=len(reset_stamps),
        nees_mean=float(nees_a.mean()) if nees else math.nan,
        nees_share_over_99=float(np.mean(nees_a > q99)) if nees else math.nan,
        max_error_m=float(err_a.max()),
        max_error_odometry_m=float(err_o_a.max()),
        max_excess_over_odometry_m=float(np.max(err_a - err_o_a)),
        rmse_m=float(np.sqrt(np.mean(err_a**2))),
        rmse_odometry_m=float(np.sqrt(np.mean(err_o_a**2))),
    )


@dataclass
class ClosedLoopRun:
    """Outputs of :func:`run_back_end` by stream, as (stamp_ns, msg) in publish order, and the components."""

    outputs: dict[str, list[tuple[int, Any]]]
    mapper: Any
    correction: Any

    def reset_stamps(self) -> set[int]:
        """Stamps of the sent poses that followed a declared reset."""
        out, seen = set(), 0
        for _, st in self.outputs.get("nav/correction_status", []):
            if st.reset_count > seen:
                out.add(msgs.ns_from_time(st.reset_stamp))
                seen = st.reset_count
        return out


def run_back_end(
    items: Iterable[Item], config: Any, *, mapper_hook: Callable[[Any], Any] | None = None
) -> ClosedLoopRun:
    """The mapper and the correction over odometry + measurement items in lockstep (the evaluation's back end,
    :data:`onboard.harness.eval.pipeline.BACKEND`), with every output and the inputs they consumed recorded."""
    mapper, correction = Mapper(config), CorrectionComponent(config)
    if mapper_hook is not None:
        mapper_hook(mapper)
    outputs: dict[str, list[tuple[int, Any]]] = {}

    def tap(stream: str, stamp: int, msg: Any) -> None:
        outputs.setdefault(stream, []).append((stamp, msg))

    pipe = LockstepPipeline([mapper, correction], tick_hz=10)
    pipe.taps.append(tap)
    pipe.run(iter(items))
    failed = {n: h.last_error for n, h in pipe.health.items() if h.failed}
    if failed:
        raise RuntimeError(f"back-end components failed: {failed}")
    return ClosedLoopRun(outputs, mapper, correction)
