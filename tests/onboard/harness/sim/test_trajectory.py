"""Ground-truth motion: constant speed along the flown path, smooth kinematics, a seamless live loop."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.harness.sim.scenario import load_scenario
from onboard.harness.sim.trajectory import Trajectory


@pytest.mark.parametrize("name", ["run4", "run5"])
def test_speed_is_constant_along_the_offset_path_and_acceleration_stays_physical(name):
    sc = load_scenario(name, ["trajectory.sway_amplitude_m=0"])
    tr = Trajectory(sc)
    st = tr.state(np.arange(0.0, tr.duration_s, 0.01))
    speed = np.linalg.norm(st.velocity_world[:, :2], axis=1)
    cruising = (st.t > tr.t_move0 + tr.ta + 0.5) & (st.t < tr.t_cruise_end - 0.5)
    # laps flown 0.2-0.45 m outside or inside the base loop: the arcs are longer or shorter, not faster
    assert np.allclose(speed[cruising], sc.trajectory.speed_mps, atol=0.003)
    assert np.abs(st.accel_world).max() < 0.2  # centripetal v^2 / r plus heave; no spikes where arcs meet straights
    # with the default sway the worst single-sample kink stays small (an IMU sees no 10 g spikes)
    st = Trajectory(load_scenario(name)).state(np.arange(0.0, tr.duration_s, 0.01))
    assert np.abs(st.accel_world).max() < 3.0


def test_at_rest_the_vehicle_is_still_and_ends_where_it_started():
    tr = Trajectory(load_scenario("run3"))
    st = tr.state(np.array([0.0, 0.5, tr.duration_s - 0.01]))
    assert np.abs(st.velocity_world).max() < 5e-3 and np.abs(st.omega_body).max() < 5e-3  # the wobble fades in and out
    p0, r0 = tr.pose(0.0)
    assert r0[0, 0] == pytest.approx(0.0, abs=1e-9) and r0[0, 1] == pytest.approx(0.0, abs=1e-9)  # no wobble at rest
    assert p0[0, 2] == pytest.approx(load_scenario("run3").trajectory.depth_m)


@pytest.mark.parametrize("name", ["run3", "run5"])
def test_looping_dive_is_continuous_across_repetitions(name):
    sc = load_scenario(name)
    tr = Trajectory(sc, loop=True)
    T = tr.period_s
    assert T == pytest.approx(Trajectory(sc).duration_s)
    p, rpy = tr.pose(np.array([T - 1e-6, T + 1e-6, 2 * T + 3.0, 3.0]))
    assert np.abs(p[0] - p[1]).max() < 1e-4
    assert np.allclose(p[2], p[3]) and np.allclose(rpy[2], rpy[3])  # the same dive again
    R = tr.state(np.array([T - 1e-6, T + 1e-6])).R
    assert np.abs(R[0] - R[1]).max() < 1e-4  # headings differ by whole turns only
    st = tr.state(np.arange(T - 3.0, T + 3.0, 0.01))  # the glide back and the restart
    assert np.abs(st.accel_world).max() < 1.0 and np.abs(st.omega_body).max() < 0.1
    # without looping the vehicle holds its last pose
    held = Trajectory(sc).pose(np.array([T, T + 50.0]))[0]
    assert np.allclose(held[0], held[1])
