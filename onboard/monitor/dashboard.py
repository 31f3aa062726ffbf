"""The terminal dashboard of ``oasis monitor``: a pure renderer plus a plain-ANSI screen.

:func:`render` turns a :class:`DashboardInput` into exactly ``height`` lines of ``width`` visible
characters (ANSI colours optional), so it is testable without a terminal. :class:`Screen` shows
frames on a real terminal: alternate screen, hidden cursor, cursor-home redraw with
erase-to-end-of-line (no flicker, no curses dependency), restored on exit.

Units on screen: metres, degrees, seconds, Hz; positions are world NED (N, E, D).
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

from onboard.bus.streams import STREAMS
from onboard.monitor.state import STATE_NAMES, StreamStat, health_stale_after

Seg = tuple[str, str]  # (text, style)
STYLES = {
    "": "",
    "bold": "1",
    "dim": "2",
    "ok": "32",
    "warn": "33",
    "err": "31;1",
    "stale": "35",
    "info": "36",
    "head": "7;1",
    "title": "1;36",
    "banner": "41;97;1",
}
STATE_STYLE = {
    "OK": "ok",
    "DEGRADED": "warn",
    "ERROR": "err",
    "STARTING": "info",
    "STOPPED": "dim",
    "STALE": "stale",
    "MISSING": "err",
}


@dataclass
class DashboardInput:
    """Everything one frame shows."""

    vehicle: str
    endpoint: str
    link_state: str
    link_losses: int
    link_returns: int
    state: dict[str, Any]  # MonitorState.snapshot()
    streams: dict[str, StreamStat]  # StreamTable.snapshot()
    now: float  # monotonic s
    started: float  # monotonic s of monitor start
    last_rx: float  # monotonic s of the last sample (0: none)
    stale_after_s: float = 3.0
    gaps: int = 0
    extras: list[str] = field(default_factory=list)  # "rec out.mcap 12 MB", "foxglove ws://..."


# --- segment helpers -------------------------------------------------------------------------------
def visible_len(segs: list[Seg]) -> int:
    return sum(len(t) for t, _ in segs)


def fit(segs: list[Seg], width: int) -> list[Seg]:
    """Truncate or pad segments to exactly ``width`` visible characters."""
    out: list[Seg] = []
    left = width
    for text, style in segs:
        if left <= 0:
            break
        if len(text) > left:
            text = text[: max(0, left - 1)] + "~" if left > 1 else text[:left]
        out.append((text, style))
        left -= len(text)
    if left > 0:
        out.append((" " * left, ""))
    return out


def paint(segs: list[Seg], color: bool) -> str:
    if not color:
        return "".join(t for t, _ in segs)
    parts = []
    for text, style in segs:
        code = STYLES.get(style, "")
        parts.append(f"\x1b[{code}m{text}\x1b[0m" if code and text else text)
    return "".join(parts)


def _age(now: float, t: float) -> str:
    if not t:
        return "   -"
    a = now - t
    if a < 10:
        return f"{a:4.1f}"
    if a < 3600:
        return f"{a:4.0f}"
    return " 1h+"


def _num(v: float, fmt: str = "8.2f") -> str:
    return format(v, fmt) if v is not None and math.isfinite(v) else format("?", ">" + fmt.split(".")[0].lstrip("+"))


def _hms(seconds: float) -> str:
    s = int(max(0, seconds))
    return f"{s // 3600:02d}:{s % 3600 // 60:02d}:{s % 60:02d}"


# --- sections --------------------------------------------------------------------------------------
def _header(d: DashboardInput) -> list[Seg]:
    style = {"connected": "ok"}.get(d.link_state, "err")
    segs: list[Seg] = [
        (" OASIS monitor ", "head"),
        (f" vehicle {d.vehicle} @ {d.endpoint} ", "bold"),
        (f"[{d.link_state}]", style),
        (f"  up {_hms(d.now - d.started)}  link lost {d.link_losses}x back {d.link_returns}x  ", "dim"),
        (time.strftime("%H:%M:%S"), "bold"),
    ]
    return segs


def _pose_lines(label: str, view: Any, now: float, stale: float, sigma: bool) -> list[list[Seg]]:
    if view is None:
        return [[(f"{label:<10}", "bold"), ("no data yet", "dim")]]
    p, rx = view
    age_style = "stale" if now - rx > stale else "dim"
    n, e, dn = p.ned
    r, pt, y = p.rpy_deg
    lines = [
        [
            (f"{label:<10}", "bold"),
            (
                f"N {_num(n)}  E {_num(e)}  D {_num(dn, '7.2f')} m   yaw {_num(y, '6.1f')}  pitch {_num(pt, '5.1f')}"
                f"  roll {_num(r, '5.1f')} deg  ",
                "",
            ),
            (f"{_age(now, rx)} s", age_style),
        ]
    ]
    if sigma:
        sn, se, sd = p.sigma_ned
        lines.append(
            [
                (" " * 10, ""),
                (
                    f"1-sigma N {_num(sn, '5.2f')}  E {_num(se, '5.2f')}  D {_num(sd, '5.2f')} m   "
                    f"yaw {_num(p.sigma_yaw_deg, '5.1f')} deg   speed {_num(p.speed_mps, '4.2f')} m/s",
                    "dim",
                ),
            ]
        )
    return lines


def _pose_section(d: DashboardInput) -> list[list[Seg]]:
    s = d.state
    lines = _pose_lines("CORRECTED", s["corrected"], d.now, d.stale_after_s, True)
    lines += _pose_lines("ODOMETRY", s["odometry"], d.now, d.stale_after_s, s["corrected"] is None)
    if s["corrected"] is not None and s["odometry"] is not None:
        (c, _), (o, _) = s["corrected"], s["odometry"]
        dh = math.hypot(c.ned[0] - o.ned[0], c.ned[1] - o.ned[1])
        lines[-1] += [(f"   correction {dh:.2f} m", "info")]
    return lines


def _map_section(d: DashboardInput) -> list[list[Seg]]:
    s = d.state
    lines: list[list[Seg]] = []
    if s["map"] is None:
        lines.append([("MAP       ", "bold"), ("no map yet", "dim")])
    else:
        m, rx = s["map"]
        lines.append(
            [
                ("MAP       ", "bold"),
                (f"{m.confirmed} landmark{'' if m.confirmed == 1 else 's'}", "ok" if m.confirmed else ""),
                (
                    f" (+{m.tentative} tentative) in {m.groups} groups, {m.mean_observations:.1f} obs each, "
                    f"{m.keyframes} keyframes  ",
                    "",
                ),
                (f"{_age(d.now, rx)} s", "dim"),
            ]
        )
    a = s["association"]
    frac = a.ranged_fraction
    per_frame = a.objects / a.frames if a.frames else 0.0
    lines.append(
        [
            ("ASSOC     ", "bold"),
            (
                f"{per_frame:.1f} objects/frame over {a.frames} frames; ranged "
                + (f"{100 * frac:.0f}%" if frac is not None else "-")
                + f" ({a.ranged} of {a.ranged + a.unranged}); last frame {a.last_objects} objects, "
                f"{a.last_ranged} ranged",
                "",
            ),
        ]
    )
    mapper = s["health"].get("mapper")
    if mapper is not None:
        lines.append([(" " * 10, ""), (f"mapper: {mapper[0].status}", "dim")])
    dvl = s["dvl"]
    if dvl is not None:
        msg, rx = dvl
        lock = ("lock", "ok") if msg.valid else ("NO LOCK", "warn")
        alt = f"alt {msg.altitude_m:.1f} m" if msg.altitude_m >= 0 else "alt ?"
        fom = f"fom {msg.figure_of_merit_mps:.3f} m/s" if msg.figure_of_merit_mps >= 0 else ""
        lines.append([("DVL       ", "bold"), lock, (f"  {alt}  {fom}  ", ""), (f"{_age(d.now, rx)} s", "dim")])
    return lines


def _output_section(d: DashboardInput) -> list[list[Seg]]:
    out = d.state["output"]
    if out is None:
        return [[("MAVLINK   ", "bold"), ("no autopilot/output yet", "dim")]]
    msg, rx = out
    st = str(msg.state)
    style = {"sending": "ok", "holding": "warn"}.get(st, "err")
    rate = d.state["output_rate_hz"]
    line = [
        ("MAVLINK   ", "bold"),
        (st, style),
        (
            f" {msg.message_type}"
            + (f" {rate:.1f} Hz" if rate is not None else "")
            + f"  sent {int(msg.sent_count)} held {int(msg.suppressed_count)} reset {int(msg.reset_counter)}"
            f"  last {msg.last_sent_age_s:.1f} s ago  ArduSub {msg.autopilot_version or '?'}  ",
            "",
        ),
        (f"{_age(d.now, rx)} s", "stale" if d.now - rx > d.stale_after_s else "dim"),
    ]
    lines = [line]
    if msg.last_reason:
        lines.append([(" " * 10, ""), (f"reason: {msg.last_reason}", "warn" if st != "sending" else "dim")])
    return lines


def _components(d: DashboardInput, width: int) -> list[list[Seg]]:
    rows = [[(f"{'COMPONENT':<17}{'STATE':<9}{'AGE':>5}{'LAT ms':>8}{'DROP':>7}{'FAIL':>6}  STATUS", "bold")]]
    health = d.state["health"]
    order = sorted(health, key=lambda n: (n != "supervisor", not n.startswith("driver_"), n))
    for name in order:
        msg, rx = health[name]
        st = STATE_NAMES.get(int(msg.state), str(msg.state))
        if d.now - rx > health_stale_after(msg, d.stale_after_s):
            st = "STALE"
        status = str(msg.status) + (f" [{msg.last_error}]" if msg.last_error and st != "OK" else "")
        rows.append(
            [
                (f"{name[:16]:<17}", ""),
                (f"{st:<9}", STATE_STYLE.get(st, "")),
                (f"{_age(d.now, rx):>5}{msg.latency_ms:8.1f}{int(msg.dropped):7d}{int(msg.failed):6d}  ", ""),
                (status, "dim"),
            ]
        )
    if len(rows) == 1:
        rows.append([("no health received yet", "dim")])
    return rows


def _streams(d: DashboardInput) -> list[list[Seg]]:
    rows = [[(f"{'STREAM':<24}{'RATE':>7}{'AGE':>6}{'kB/s':>8}{'DELAY':>7}", "bold")]]
    seen = d.streams
    names = [s.name for s in STREAMS.values() if "{" not in s.name and not s.name.startswith("sim/")]
    names += sorted(n for n in seen if n not in names and not n.startswith("health/"))
    health_streams = [st for n, st in seen.items() if n.startswith("health/")]
    for name in names:
        st = seen.get(name)
        if st is None:
            rows.append([(f"{name:<24}", "dim"), (f"{'-':>7}{'never':>6}", "dim")])
            continue
        rate = st.rate(d.now)
        stale = (
            d.now - st.last_rx > max(d.stale_after_s, 2.5 / max(STREAMS[name].rate_hz, 1e-3))
            if name in STREAMS and STREAMS[name].rate_hz > 0
            else False
        )
        if st.delay_s is None:
            delay = "     -"
        elif st.delay_s < 10:
            delay = f"{st.delay_s * 1e3:5.0f}ms"
        else:
            delay = f"{st.delay_s:6.0f}s"
        rows.append(
            [
                (f"{name:<24}", ""),
                (f"{rate:7.1f}", "stale" if stale else "ok"),
                (f"{_age(d.now, st.last_rx):>6}", "stale" if stale else ""),
                (f"{st.bandwidth(d.now) / 1e3:8.1f} {delay}", ""),
            ]
        )
    if health_streams:
        rate = sum(st.rate(d.now) for st in health_streams)
        rows.append([(f"{'health/* (' + str(len(health_streams)) + ')':<24}", ""), (f"{rate:7.1f}", "ok")])
    return rows


def _events(d: DashboardInput, n: int) -> list[list[Seg]]:
    rows: list[list[Seg]] = [[("WARNINGS", "bold")]]
    events = d.state["events"][-n:] if n > 0 else []
    for ev in reversed(events):
        style = {"error": "err", "warn": "warn"}.get(ev.level, "info")
        rows.append([(time.strftime("%H:%M:%S ", time.localtime(ev.wall_s)), "dim"), (ev.text, style)])
    if not events:
        rows.append([("none", "dim")])
    return rows


def render(d: DashboardInput, width: int = 120, height: int = 40, color: bool = True) -> list[str]:
    """One frame: exactly ``height`` lines of ``width`` visible characters."""
    width = max(40, width)
    lines: list[list[Seg]] = [_header(d)]
    silent = d.now - d.last_rx if d.last_rx else d.now - d.started
    if silent > d.stale_after_s:
        what = "NO DATA FROM THE VEHICLE" if d.last_rx else "WAITING FOR THE VEHICLE"
        lines.append(
            [(f" {what} for {silent:.0f} s -- link {d.link_state}; the monitor reconnects by itself ", "banner")]
        )
    if d.extras:
        lines.append([("  ".join(d.extras), "dim")])
    lines.append([])
    for section in (_pose_section(d), _map_section(d), _output_section(d)):
        lines += section
    lines.append([])
    comps, streams = _components(d, width), _streams(d)
    if width >= 130:
        right_w = 54
        left_w = width - right_w - 2
        for i in range(max(len(comps), len(streams))):
            left = fit(comps[i], left_w) if i < len(comps) else [(" " * left_w, "")]
            right = fit(streams[i], right_w) if i < len(streams) else []
            lines.append(left + [("  ", "")] + right)
    else:
        lines += comps + [[]] + streams
    lines.append([])
    room = height - len(lines) - 1
    if room < 2:
        lines = lines[: height - 3]
        room = 2
    lines += _events(d, room)
    lines = lines[:height]
    lines += [[]] * (height - len(lines))
    return [paint(fit(segs, width), color) for segs in lines]


class Screen:
    """A full-screen ANSI terminal: alternate buffer, cursor hidden, home + redraw per frame."""

    def __init__(self, out: TextIO = sys.stdout, color: bool | None = None, alternate: bool = True) -> None:
        self.out = out
        self.tty = hasattr(out, "isatty") and out.isatty()
        self.color = self.tty and not os.environ.get("NO_COLOR") if color is None else color
        self.alternate = alternate and self.tty

    def size(self) -> tuple[int, int]:
        cols, rows = shutil.get_terminal_size((120, 40))
        return cols, rows

    def __enter__(self) -> Screen:
        if self.alternate:
            self.out.write("\x1b[?1049h\x1b[?25l\x1b[2J")
            self.out.flush()
        return self

    def draw(self, lines: list[str]) -> None:
        if self.tty:
            body = "\x1b[H" + "\x1b[K\r\n".join(lines) + "\x1b[K\x1b[J"
        else:
            body = "\n".join(line.rstrip() for line in lines) + "\n\n"
        self.out.write(body)
        self.out.flush()

    def __exit__(self, *exc: object) -> None:
        if self.alternate:
            self.out.write("\x1b[0m\x1b[?25h\x1b[?1049l")
            self.out.flush()
