"""The vehicle's web page (onboard/monitor/web.py): its picture of the vehicle, its HTTP surface
(BlueOS discovery, read-only), and the page itself in a real headless Chromium fed by a live replay."""

from __future__ import annotations

import json
import os
import shutil
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from onboard.bus import types as m
from onboard.bus.recording import RecordingReader
from onboard.bus.session import free_tcp_port
from onboard.config import OasisConfig, ZenohConfig
from onboard.monitor.web import (
    REQUIRED_SERVICE_FIELDS,
    Trajectory,
    WebServer,
    WebView,
    register_service,
)
from onboard.service.registry import plan
from tests.onboard.monitor.fake_vehicle import COMPONENTS, LANDMARKS, ReplayVehicle, make_dive

CHROMIUM = os.environ.get("OASIS_CHROMIUM", "/usr/bin/chromium")
SCREENSHOT = Path(__file__).resolve().parents[3] / "docs" / "web" / "overview.png"


def _config() -> OasisConfig:
    cfg = OasisConfig()
    cfg.web.host, cfg.web.port = "127.0.0.1", 0
    return cfg


def _fed_view(dive: Path, cfg: OasisConfig) -> WebView:
    view = WebView(cfg)
    with RecordingReader(dive) as r:
        for rm in r.messages():
            if rm.stream.startswith("health/") or rm.stream in (
                "nav/odometry",
                "nav/corrected",
                "map/landmarks",
                "autopilot/output",
                "perception/objects",
                "camera/image",
                "dvl/velocity",
            ):
                view.update(rm.stream, m.decode(rm.payload, rm.msgtype), now=time.monotonic())
    return view


def _get(url: str, method: str = "GET") -> tuple[int, dict, bytes]:
    req = urllib.request.Request(url, method=method)
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, dict(resp.headers), resp.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def test_the_view_shows_every_unit_the_output_and_sends_each_trajectory_point_once(dive):
    view = _fed_view(dive, _config())
    cursors: dict = {}
    first = view.snapshot(cursors)
    assert {h["name"] for h in first["health"]} >= set(COMPONENTS)
    assert first["output"]["state"] == "sending"
    assert "VISION_POSITION_ESTIMATE" in first["output_explanation"]
    assert first["trajectories"]["corrected"]["reset"] and len(first["trajectories"]["corrected"]["points"]) > 10
    assert {lm["id"] for lm in first["landmarks"]} <= set(range(1, len(LANDMARKS) + 1)) and first["landmarks"]
    assert first["objects"]["boxes"] and first["camera"]["seq"] > 0
    again = view.snapshot(cursors)
    assert again["trajectories"]["corrected"] == {"reset": False, "points": []}
    view.update(
        "nav/corrected", m.decode(m.encode(_odom((1.5, -2.0, 3.0)), "nav_msgs/msg/Odometry"), "nav_msgs/msg/Odometry")
    )
    assert view.snapshot(cursors)["trajectories"]["corrected"]["points"] == [[1.5, -2.0, 3.0]]
    json.dumps(first, allow_nan=False)  # what the page gets must be strict JSON


def _odom(ned: tuple[float, float, float]):
    return m.Odometry(
        header=m.header(1, "world"),
        child_frame_id="body",
        pose=m.PoseWithCovariance(
            pose=m.Pose(position=m.point(ned), orientation=m.quaternion((1, 0, 0, 0))), covariance=m.f64([0.0] * 36, 36)
        ),
        twist=m.TwistWithCovariance(
            twist=m.Twist(linear=m.vector3((0, 0, 0)), angular=m.vector3((0, 0, 0))), covariance=m.f64([0.0] * 36, 36)
        ),
    )


def test_output_held_back_says_why_nothing_reaches_ardusub(dive):
    view = _fed_view(dive, _config())
    view.update(
        "autopilot/output",
        m.NavOutputStatus(
            header=m.header(1),
            state="holding",
            message_type="VISION_POSITION_ESTIMATE",
            sent_count=9,
            suppressed_count=4,
            reset_counter=1,
            last_sent_age_s=2.0,
            autopilot_version="4.5.1",
            last_reason="position 1-sigma 6.2 m",
        ),
    )
    why = view.snapshot()["output_explanation"]
    assert "nothing" in why and "position 1-sigma 6.2 m" in why


def test_a_full_trajectory_is_thinned_from_its_old_end_and_stays_bounded():
    traj = Trajectory(100)
    for i in range(1000):
        traj.add((float(i), 0.0, 0.0))
    traj.add((float("nan"), 0.0, 0.0))  # never drawn
    assert len(traj.points) <= 100
    assert traj.points[-1][1] == 999.0 and traj.points[0][1] == 0.0  # the whole dive, newest kept densely
    assert traj.epoch > 0 and traj.seq == 1000


def test_http_surface_for_blueos_is_discoverable_and_read_only(dive):
    cfg = _config()
    server = WebServer(cfg, _fed_view(dive, cfg)).start()
    try:
        base = f"http://127.0.0.1:{server.port}"
        code, headers, body = _get(base + "/")
        assert code == 200 and b"<title>OASIS</title>" in body and headers["Content-Type"].startswith("text/html")
        assert b'src="/' not in body and b'EventSource("events")' in body  # relative URLs (BlueOS proxy)
        code, _, body = _get(base + "/register_service")
        service = json.loads(body)
        assert code == 200 and set(REQUIRED_SERVICE_FIELDS) <= set(service)
        assert service == register_service()
        code, headers, body = _get(base + "/camera.jpg")
        assert code == 200 and headers["Content-Type"] == "image/jpeg" and body[:2] == b"\xff\xd8"
        code, _, body = _get(base + "/api/state")
        assert code == 200 and json.loads(body)["vehicle"] == cfg.vehicle.id
        for method in ("POST", "PUT", "DELETE"):
            assert _get(base + "/api/state", method)[0] == 405
        assert _get(base + "/nothing")[0] == 404
        with urllib.request.urlopen(base + "/events", timeout=10) as resp:
            assert resp.headers["Content-Type"] == "text/event-stream"
            line = resp.readline()
            assert line.startswith(b"data: ") and json.loads(line[6:])["output"]["state"] == "sending"
    finally:
        server.stop()


def test_an_empty_camera_answers_404_and_the_supervisor_starts_the_page_only_when_enabled():
    cfg = _config()
    server = WebServer(cfg, WebView(cfg)).start()
    try:
        assert _get(f"http://127.0.0.1:{server.port}/camera.jpg")[0] == 404
    finally:
        server.stop()
    assert "web" not in [u.name for u in plan(cfg).units]
    cfg.web.enabled = True
    assert "web" in [u.name for u in plan(cfg).units]
    assert "web" not in plan(cfg).missing()


@pytest.mark.slow
def test_the_page_in_headless_chromium_shows_live_data_from_a_replay(dive, tmp_path):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    from onboard.bus import Bus
    from onboard.monitor.web import WebComponent
    from onboard.runtime import BusNode

    port = free_tcp_port()
    update_docs = bool(os.environ.get("OASIS_UPDATE_SCREENSHOT"))
    if update_docs:  # the README's picture: a longer dive, so the map shows a stretch of track
        dive = make_dive(tmp_path / "long.mcap", seconds=60.0)
    vehicle = ReplayVehicle(dive, port).start()
    cfg = _config()
    bus = Bus.open(
        cfg,
        zenoh_cfg=ZenohConfig(
            mode="client",
            listen=[],
            connect=[f"tcp/127.0.0.1:{port}"],
            multicast_scouting=False,
            gossip_scouting=False,
            shared_memory=False,
        ),
    )
    comp = WebComponent(cfg)
    node = BusNode(bus, comp, queue_size=256).start()
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
            page = browser.new_page(viewport={"width": 1280, "height": 980})
            page.goto(f"http://127.0.0.1:{comp.server.port}/", timeout=30_000)
            assert page.title() == "OASIS"
            page.wait_for_function(
                """() => document.querySelectorAll('#health tr').length >= 8
                     && document.querySelector('#output-state').textContent === 'sending'
                     && (document.querySelector('#traj-corrected').getAttribute('d') || '').split('L').length > 5
                     && document.querySelectorAll('#landmarks circle').length >= 2
                     && document.querySelector('#cam').naturalWidth > 0
                     && Number(document.body.dataset.updates) >= 3""",
                timeout=60_000,
            )
            units = page.eval_on_selector_all("#health tr", "rows => rows.map(r => r.dataset.unit)")
            assert set(COMPONENTS) <= set(units)
            assert "ArduSub receives VISION_POSITION_ESTIMATE" in page.text_content("#output-why")
            assert page.get_attribute("#foxglove", "href").startswith("https://app.foxglove.dev/")
            # the boxes of the discovered objects are drawn over the frame
            painted = page.evaluate("""() => { const c = document.querySelector('#overlay');
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i]) n++; return n; }""")
            assert painted > 100
            if update_docs:
                page.wait_for_function("() => Number(document.body.dataset.updates) >= 70", timeout=120_000)
            shot = tmp_path / "overview.png"
            page.screenshot(path=str(shot), full_page=True)
            assert shot.stat().st_size > 10_000
            if update_docs:
                SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(shot, SCREENSHOT)
            browser.close()
    finally:
        node.stop()
        comp.close()
        bus.close()
        vehicle.stop()


def test_the_explanation_names_the_correction_state(dive):
    view = _fed_view(dive, _config())
    status = dict(
        header=m.header(1),
        reset_count=2,
        reset_stamp=m.time_from_ns(1),
        gate_enter_count=1,
        gate_leave_count=1,
        gate_statistic=30.0,
        gap_m=1.5,
        gap_yaw=0.0,
        applied_translation=m.vector3((0.6, 0.8, 0.0)),
        applied_yaw=0.05,
    )
    view.update("nav/correction_status", m.NavCorrectionStatus(state="holding", **status))
    why = view.snapshot()["output_explanation"]
    assert "held" in why and "1.00 m" in why and "2 declared reset" in why
    view.update("nav/correction_status", m.NavCorrectionStatus(state="odometry", **status))
    assert "odometry alone" in view.snapshot()["output_explanation"]
