"""``oasis import`` against ROS 2 and ROS 1 bags written here with rosbags' writers."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from drivers.record.bag_import import import_bag, list_topics, parse_mapping
from drivers.record.bag_types import import_typestore, ros1_typestore
from onboard.bus import types as msgs
from onboard.bus.recording import RecordingReader
from onboard.cli.main import main as oasis_main
from onboard.config import OasisConfig
from onboard.frames import quat_from_rpy, rot_from_quat, rpy_from_rot

T0 = 1_690_000_000 * 1_000_000_000
BEARINGS = np.linspace(-0.5, 0.5, 8)


class Builder:
    """Message constructors for one typestore (ROS 2 or ROS 1 field conventions)."""

    def __init__(self, ts, ros1: bool) -> None:
        self.ts, self.ros1 = ts, ros1
        self.T = ts.types

    def header(self, t_ns: int, frame: str = "base_link"):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def v3(self, x, y, z):
        return self.T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def quat(self, wxyz):
        w, x, y, z = (float(v) for v in wxyz)
        return self.T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)

    def pose(self, p, q):
        return self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]), orientation=self.quat(q)
        )

    def image(self, t):
        img = np.zeros((48, 64, 3), np.uint8)
        img[10:20, 30:40] = (255, 0, 0)  # red in RGB
        step = 64 * 3 + 8  # padded rows
        data = np.zeros((48, step), np.uint8)
        data[:, : 64 * 3] = img.reshape(48, -1)
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(t, "camera"),
            height=48,
            width=64,
            encoding="rgb8",
            is_bigendian=0,
            step=step,
            data=data.reshape(-1),
        )

    def compressed(self, t, color=(0, 255, 0)):
        img = np.zeros((48, 64, 3), np.uint8)
        img[:] = color
        ok, jpg = cv2.imencode(".jpg", img)
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(t, "camera"), format="jpeg", data=np.frombuffer(jpg.tobytes(), np.uint8).copy()
        )

    def camera_info(self, t):
        k = np.array([400.0, 0, 32, 0, 401.0, 24, 0, 0, 1])
        p = np.array([400.0, 0, 32, 0, 0, 401.0, 24, 0, 0, 0, 1, 0])
        fields = dict(
            header=self.header(t, "camera"),
            height=48,
            width=64,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        fields.update(zip(names, (np.array([-0.1, 0.01, 0, 0, 0]), k, np.eye(3).reshape(-1), p)))
        return self.T["sensor_msgs/msg/CameraInfo"](**fields)

    def imu(self, t, q_enu_flu):
        cov = np.diag([0.01, 0.02, 0.03]).reshape(-1)
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(t, "imu_link"),
            orientation=self.quat(q_enu_flu),
            orientation_covariance=cov,
            angular_velocity=self.v3(0.1, 0.2, 0.3),
            angular_velocity_covariance=cov,
            linear_acceleration=self.v3(0.0, 0.5, 9.8),
            linear_acceleration_covariance=cov,
        )

    def odometry(self, t):
        pose_cov = np.diag([1.0, 4.0, 9.0, 0.1, 0.2, 0.3]).reshape(-1)
        return self.T["nav_msgs/msg/Odometry"](
            header=self.header(t, "odom"),
            child_frame_id="base_link",
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose((1.0, 2.0, -3.0), quat_from_rpy(0, 0, math.pi / 2)), covariance=pose_cov
            ),
            twist=self.T["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.T["geometry_msgs/msg/Twist"](linear=self.v3(0.5, 0.1, 0.2), angular=self.v3(0.0, 0.0, 0.05)),
                covariance=np.eye(6).reshape(-1),
            ),
        )

    def projected_sonar(self, t, pkg="marine_acoustic_msgs"):
        ranges = (np.arange(20) + 0.5) * 0.05
        dirs = [self.v3(0.0, -math.sin(b), math.cos(b)) for b in BEARINGS]  # UW-APL convention
        data = (np.arange(20 * 8) % 256).astype(np.uint8)
        info = self.T[f"{pkg}/msg/PingInfo"](
            rx_frame_id="",
            ping_no=42,
            tx_geometry=0,
            rx_geometry=0,
            tx_steering_angles=np.zeros(0, np.uint8),
            rx_steering_angles=np.zeros(0, np.uint8),
            frequency=1.2e6,
            sound_speed=1480.0,
            sample_rate=0.0,
            tx_pulse_width=0.0,
            tx_beamwidths=np.zeros(0, np.float32),
            rx_beamwidths=np.zeros(0, np.float32),
        )
        img = self.T[f"{pkg}/msg/SonarImageData"](is_bigendian=False, dtype=0, beam_count=8, data=data)
        return self.T[f"{pkg}/msg/ProjectedSonarImage"](
            header=self.header(t, "sonar"),
            ping_info=info,
            beam_directions=dirs,
            ranges=ranges.astype(np.float32),
            image=img,
        )

    def oculus_ping(self, t):
        img = (np.arange(20 * 8).reshape(20, 8) % 200).astype(np.uint8)  # 20 ranges x 8 beams
        ok, png = cv2.imencode(".png", img)
        fire = self.T["sonar_oculus/msg/OculusFire"](
            header=self.header(t),
            mode=1,
            gamma=127,
            flags=0,
            range=10.0,
            gain=40.0,
            speed_of_sound=1500.0,
            salinity=0.0,
        )
        ping = self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(t), format="png", data=np.frombuffer(png.tobytes(), np.uint8).copy()
        )
        return self.T["sonar_oculus/msg/OculusPing"](
            header=self.header(t, "sonar"),
            fire_msg=fire,
            ping_id=7,
            part_number=0,
            start_time=0,
            bearings=np.round(np.degrees(BEARINGS) * 100).astype(np.int16),
            range_resolution=0.05,
            num_ranges=20,
            num_beams=8,
            ping=ping,
        )

    def wl_dvl(self, t, valid=True):
        beam = self.T["waterlinked_a50_ros_driver/msg/DVLBeam"]
        beams = [beam(id=i, velocity=0.1, distance=2.0, rssi=-40.0, nsd=-90.0, valid=valid) for i in range(4)]
        return self.T["waterlinked_a50_ros_driver/msg/DVL"](
            header=self.header(t, "dvl"),
            time=50.0,
            velocity=self.v3(0.3, 0.1, 0.0),
            fom=0.002,
            altitude=2.1 if valid else -1.0,
            beams=beams,
            velocity_valid=valid,
            status=0,
            form="json_v3",
        )

    def marine_dvl(self, t):
        z4 = np.zeros(4)
        return self.T["marine_acoustic_msgs/msg/Dvl"](
            header=self.header(t, "dvl"),
            velocity_mode=1,
            dvl_type=1,
            velocity=self.v3(0.2, -0.1, 0.01),
            velocity_covar=np.diag([1e-4, 2e-4, 3e-4]).reshape(-1),
            altitude=3.0,
            course_gnd=0.0,
            speed_gnd=0.2,
            num_good_beams=4,
            sound_speed=1500.0,
            beam_ranges_valid=True,
            beam_velocities_valid=True,
            beam_unit_vec=[self.v3(0, 0, 1)] * 4,
            range=z4,
            range_covar=z4.astype(np.float32),
            beam_quality=z4.astype(np.float32),
            beam_velocity=z4.astype(np.float32),
            beam_velocity_covar=z4.astype(np.float32),
        )

    def string(self, text):
        return self.T["std_msgs/msg/String"](data=text)


def _write_ros2(path, storage=StoragePlugin.MCAP):
    ts = import_typestore()
    b = Builder(ts, ros1=False)
    topics = {
        "/camera/image_raw": ("sensor_msgs/msg/Image", lambda t: b.image(t)),
        "/camera/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", lambda t: b.compressed(t)),
        "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", lambda t: b.camera_info(t)),
        "/imu/data": ("sensor_msgs/msg/Imu", lambda t: b.imu(t, quat_from_rpy(0, 0, math.pi / 2))),  # facing north
        "/bar30/pressure": (
            "sensor_msgs/msg/FluidPressure",
            lambda t: ts.types["sensor_msgs/msg/FluidPressure"](
                header=b.header(t), fluid_pressure=110000.0, variance=4.0
            ),
        ),
        "/odometry": ("nav_msgs/msg/Odometry", lambda t: b.odometry(t)),
        "/usbl/fix": (
            "geometry_msgs/msg/PoseWithCovarianceStamped",
            lambda t: ts.types["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=b.header(t, "map"),
                pose=ts.types["geometry_msgs/msg/PoseWithCovariance"](
                    pose=b.pose((10.0, 20.0, -5.0), (1, 0, 0, 0)), covariance=np.eye(6).reshape(-1)
                ),
            ),
        ),
        "/oculus/sonar_image": ("marine_acoustic_msgs/msg/ProjectedSonarImage", lambda t: b.projected_sonar(t)),
        "/dvl/data": ("waterlinked_a50_ros_driver/msg/DVL", lambda t: b.wl_dvl(t, valid=(t // 10**8) % 5 != 4)),
        "/chatter": ("std_msgs/msg/String", lambda t: b.string("hello")),
    }
    with Writer2(path, version=9, storage_plugin=storage) as w:
        conns = {topic: w.add_connection(topic, mt, typestore=ts) for topic, (mt, _) in topics.items()}
        for i in range(5):
            t = T0 + i * 100_000_000
            for topic, (mt, make) in topics.items():
                w.write(conns[topic], t + 1000, ts.serialize_cdr(make(t), mt))
        bad = b.image(T0)
        bad.data = bad.data[:100]  # a truncated image: must be a counted failure
        w.write(conns["/camera/image_raw"], T0 + 999_000_000, ts.serialize_cdr(bad, "sensor_msgs/msg/Image"))


@pytest.fixture(scope="module")
def ros2_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "dive_ros2"
    _write_ros2(path)
    return path


def _read(path) -> dict[str, list]:
    out: dict[str, list] = {}
    with RecordingReader(path) as r:
        for stream, t, msg in r.decoded():
            assert t == msgs.stamp_ns(msg)
            out.setdefault(stream, []).append(msg)
    return out


def test_ros2_plan_maps_by_type_and_reports_the_rest(ros2_bag) -> None:
    plans = {p.topic: p for p in list_topics([ros2_bag])}
    assert plans["/camera/image_raw"].stream == "camera/image"  # 6 messages against 5
    assert plans["/camera/image_raw/compressed"].stream is None
    assert "already from /camera/image_raw" in plans["/camera/image_raw/compressed"].note
    assert plans["/camera/camera_info"].stream == "camera/info"
    assert plans["/imu/data"].stream == "autopilot/imu"
    assert plans["/bar30/pressure"].stream == "autopilot/pressure"
    assert plans["/odometry"].stream == "nav/odometry"
    assert plans["/usbl/fix"].stream == "nav/fix"
    assert plans["/oculus/sonar_image"].stream == "sonar/ping"
    assert plans["/dvl/data"].stream == "dvl/velocity"
    assert plans["/chatter"].stream is None and "unknown type" in plans["/chatter"].note


def test_ros2_import_converts_units_and_frames(ros2_bag, tmp_path) -> None:
    out = tmp_path / "imported.mcap"
    report = import_bag([ros2_bag], out, config=OasisConfig())
    got = _read(out)
    assert report.written == sum(len(v) for v in got.values()) == 8 * 5  # 8 mapped topics x 5
    assert len(got["camera/image"]) == 5 and got["camera/image"][0].format == "jpeg"
    img = cv2.imdecode(np.asarray(got["camera/image"][0].data), cv2.IMREAD_COLOR)
    assert img.shape == (48, 64, 3)
    b, g, r = img[15, 35]
    assert r > 200 and g < 60 and b < 60  # rgb8 with row padding decoded right
    assert msgs.stamp_ns(got["autopilot/imu"][2]) == T0 + 200_000_000  # header stamp, not bag time

    imu = got["autopilot/imu"][0]
    acc = (imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z)
    assert acc == pytest.approx((0.0, -0.5, -9.8))  # FLU -> FRD
    q = np.array([imu.orientation.w, imu.orientation.x, imu.orientation.y, imu.orientation.z])
    assert rpy_from_rot(rot_from_quat(q)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)  # ENU yaw 90 = north = NED yaw 0

    odo = got["nav/odometry"][0]
    p = odo.pose.pose.position
    assert (p.x, p.y, p.z) == pytest.approx((2.0, 1.0, 3.0))  # ENU (1, 2, -3) -> NED
    assert np.diag(odo.pose.covariance.reshape(6, 6))[:3] == pytest.approx([4.0, 1.0, 9.0])
    v = odo.twist.twist.linear
    assert (v.x, v.y, v.z) == pytest.approx((0.5, -0.1, -0.2))
    assert odo.header.frame_id == "world" and odo.child_frame_id == "body"

    fix = got["nav/fix"][0].pose.pose.position
    assert (fix.x, fix.y, fix.z) == pytest.approx((20.0, 10.0, 5.0))
    assert got["autopilot/pressure"][0].fluid_pressure == 110000.0
    info = got["camera/info"][0]
    assert info.k[0] == 400.0 and info.width == 64 and list(info.d[:2]) == pytest.approx([-0.1, 0.01])

    ping = got["sonar/ping"][0]
    assert (ping.n_ranges, ping.n_beams, ping.bytes_per_sample, ping.ping_id) == (20, 8, 1, 42)
    np.testing.assert_allclose(ping.bearings_rad, BEARINGS, atol=1e-6)  # + starboard
    assert ping.range_resolution_m == pytest.approx(0.05) and ping.range_m == pytest.approx(1.0)
    assert ping.speed_of_sound_mps == pytest.approx(1480.0)
    assert list(ping.image[:10]) == list(range(10))  # range-major, untouched

    dvl = got["dvl/velocity"]
    assert dvl[0].valid and dvl[0].source == "a50" and dvl[0].header.frame_id == "body"
    v0 = dvl[0].velocity
    assert (v0.x, v0.y, v0.z) == pytest.approx((0.3, 0.1, 0.0))  # default mount: body = dvl axes
    assert dvl[0].covariance[0] == pytest.approx(0.01**2)
    assert not dvl[4].valid and dvl[4].covariance[0] == pytest.approx(10.0**2)  # lock loss is data

    plans = {t.topic: t for t in report.topics}
    assert plans["/camera/image_raw"].failed == 1 and "ValueError" in plans["/camera/image_raw"].first_error
    assert plans["/camera/image_raw/compressed"].converted == 0  # not mapped (ambiguous)


def test_explicit_mapping_and_bad_messages(ros2_bag, tmp_path) -> None:
    out = tmp_path / "raw_images.mcap"
    mapping = parse_mapping(["/camera/image_raw/compressed=camera/image", "/camera/image_raw=none", "/odometry=none"])
    report = import_bag([ros2_bag], out, mapping=mapping)
    plans = {t.topic: t for t in report.topics}
    assert plans["/camera/image_raw/compressed"].converted == 5 and plans["/camera/image_raw"].converted == 0
    got = _read(out)
    assert "nav/odometry" not in got
    original = bytes(Builder(import_typestore(), ros1=False).compressed(T0).data)
    assert bytes(got["camera/image"][0].data) == original  # JPEG passed through byte for byte
    with pytest.raises(ValueError, match="not a stream"):
        parse_mapping(["/x=camera/nope"])
    bad = import_bag([ros2_bag], tmp_path / "x.mcap", mapping=parse_mapping(["/imu/data=camera/image"]))
    assert "carries" in {t.topic: t for t in bad.topics}["/imu/data"].note  # type mismatch refused


def test_ros2_sqlite_bag_without_definitions(tmp_path) -> None:
    path = tmp_path / "dive_db3"
    _write_ros2(path, storage=StoragePlugin.SQLITE3)
    report = import_bag([path], tmp_path / "o.mcap")
    assert {t.stream for t in report.topics if t.converted} >= {"sonar/ping", "dvl/velocity", "camera/image"}


@pytest.fixture(scope="module")
def ros1_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "dive.bag"
    ts = ros1_typestore()
    b = Builder(ts, ros1=True)
    topics = {
        "/sonar_oculus_node/M750d/ping": ("sonar_oculus/msg/OculusPing", b.oculus_ping),
        "/camera/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", b.compressed),
        "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", b.camera_info),
        "/sonar_oculus_node/image": ("sensor_msgs/msg/Image", b.image),  # a sonar rendering, not the camera
        "/imu": ("sensor_msgs/msg/Imu", lambda t: b.imu(t, quat_from_rpy(0, 0, 0))),  # facing east
        "/dvl": ("marine_acoustic_msgs/msg/Dvl", b.marine_dvl),
    }
    with Writer1(path) as w:
        conns = {topic: w.add_connection(topic, mt, typestore=ts) for topic, (mt, _) in topics.items()}
        for i in range(4):
            t = T0 + i * 200_000_000
            for topic, (mt, make) in topics.items():
                w.write(conns[topic], t + 5000, ts.serialize_ros1(make(t), mt))
    return path


def test_ros1_bag_with_sonar_oculus_pings(ros1_bag, tmp_path) -> None:
    out = tmp_path / "from_ros1.mcap"
    report = import_bag([ros1_bag], out)
    plans = {t.topic: t for t in report.topics}
    assert plans["/sonar_oculus_node/image"].stream is None and "sonar" in plans["/sonar_oculus_node/image"].note
    got = _read(out)
    ping = got["sonar/ping"][0]
    assert (ping.n_ranges, ping.n_beams, ping.ping_id, ping.master_mode) == (20, 8, 7, 1)
    np.testing.assert_allclose(ping.bearings_rad, np.radians(np.round(np.degrees(BEARINGS) * 100) / 100), atol=1e-6)
    assert ping.frequency_hz == 750e3 and ping.gain_percent == 40.0 and ping.range_m == 10.0
    img = np.asarray(ping.image).reshape(20, 8)
    np.testing.assert_array_equal(img, (np.arange(160).reshape(20, 8) % 200).astype(np.uint8))
    info = got["camera/info"][0]
    assert info.k[4] == 401.0 and info.p[0] == 400.0  # ROS 1 K/P fields
    imu = got["autopilot/imu"][0]
    q = np.array([imu.orientation.w, imu.orientation.x, imu.orientation.y, imu.orientation.z])
    assert rpy_from_rot(rot_from_quat(q))[2] == pytest.approx(math.pi / 2)  # ENU east = NED yaw +90 deg
    dvl = got["dvl/velocity"][0]
    assert dvl.valid and dvl.source == "bag" and dvl.covariance[4] == pytest.approx(2e-4)
    assert len(got["camera/image"]) == 4


def test_oasis_import_cli(ros1_bag, tmp_path, capsys) -> None:
    out = tmp_path / "cli.mcap"
    assert oasis_main(["import", str(ros1_bag), str(out), "--map", "/dvl=none"]) == 0
    text = capsys.readouterr().out
    assert "sonar/ping" in text and "wrote" in text
    assert "dvl/velocity" not in _read(out)
    assert oasis_main(["import", str(ros1_bag), "--list"]) == 0
    assert "/sonar_oculus_node/M750d/ping" in capsys.readouterr().out
