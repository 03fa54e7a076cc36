"""``--arm ros2`` against a fake ros2_control joint_trajectory_controller (written from the format).

Closed loop: an NBV goal on Zenoh → the arm bridge plans and streams setpoints → the ROS 2 driver
sends one-point JointTrajectory messages to ``/joint_trajectory_controller/joint_trajectory`` →
the fake controller moves and publishes ``/joint_states`` (joints in its own order) → the bridge
reports ``reached`` with the camera at the goal. Then the heartbeat: setpoints that stop during a
motion make the driver brake the controller and latch ``fault``.
"""

from __future__ import annotations

import threading
import time

import fake_ros2
import numpy as np
import pytest
from fake_ros2 import FakeJointTrajectoryController, FakeNode, FakeSubscriber, wait_graph

from conftest import Proc, console_script
from helpers import messages
from plantnbv.arm_bridge.config import load_bridge_config
from plantnbv.arm_bridge.drivers.ros2 import Ros2Arm
from plantnbv.arm_bridge.errors import ArmDriverError
from plantnbv.arm_bridge.kinematics import camera_pose_world, pose_error
from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, JOINT_NAMES, WamModel
from plantnbv.arm_bridge.node import ArmBridgeNode
from plantnbv.common import codec
from plantnbv.common.keys import Keys
from plantnbv.common.messages import ArmState
from plantnbv.common.session import SessionConfig, open_session

pytestmark = pytest.mark.slow
hub = fake_ros2.hub  # the fixture
CELL = "r2arm"


def _wait(pred, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        hit = pred()
        if hit:
            return hit
        time.sleep(0.02)
    pytest.fail(f"timed out waiting for {what}")


def test_bridge_drives_a_ros2_joint_trajectory_controller(hub):
    session, port = hub
    q0 = np.array(DEFAULT_START_Q_RAD)
    names = list(reversed(JOINT_NAMES))  # the controller's own joint order
    jtc = FakeJointTrajectoryController(session, names, q0[::-1])
    states: list[ArmState] = []
    lock = threading.Lock()

    def on_state(sample):
        with lock:
            states.append(codec.decode(sample.payload.to_bytes(), ArmState))

    sub = session.declare_subscriber(Keys(CELL).arm_state, on_state)
    node = ArmBridgeNode(
        load_bridge_config(None), SessionConfig.loopback(port), arm_kind="ros2", cell=CELL
    )
    runner = threading.Thread(target=node.run, daemon=True)
    runner.start()
    try:
        first = _wait(lambda: states[-1] if states else None, 60, "first ArmState")
        np.testing.assert_allclose(first.q_rad, q0, atol=1e-9)  # mapped back by joint name
        wam = WamModel()
        q_goal = q0 + np.array([0.1, -0.08, 0.1, 0.08, -0.1, 0.1, 0.2])
        T_goal = camera_pose_world(wam, q_goal)
        goal = messages.nbv_goal(
            T_goal, axis=np.array([0.0, 1.0, 0.0]), pivot_m=T_goal[:3, 3] + 0.2 * T_goal[:3, 2]
        )
        pub = session.declare_publisher(Keys(CELL).goal)
        _wait(lambda: pub.matching_status.matching, 30, "the bridge's goal subscriber")
        pub.put(codec.encode(goal))
        reached = _wait(
            lambda: next((m for m in states if m.status == "reached" and m.goal_seq == 1), None),
            90,
            "ArmState reached for goal 1",
        )
        assert any(m.status == "moving" and m.goal_seq == 1 for m in states)
        ep, er = pose_error(reached.T_world_camera, T_goal)
        assert ep < 2e-3 and er < 5e-3, (ep, er)
        # The controller got a stream of one-point trajectories in plantnbv's joint order.
        assert len(jtc.trajectories) > 20
        last = jtc.trajectories[-1]
        assert list(last.joint_names) == list(JOINT_NAMES) and len(last.points) == 1
        assert not jtc.sub.rejected
    finally:
        node.stop_event.set()
        runner.join(30)
        sub.undeclare()
        jtc.close()


def test_lost_heartbeat_brakes_the_controller_and_latches_fault(hub):
    session, port = hub
    q0 = np.array(DEFAULT_START_Q_RAD)
    jtc = FakeJointTrajectoryController(session, list(JOINT_NAMES), q0, max_velocity_rad_s=0.5)
    own = open_session(SessionConfig.loopback(port))
    arm = Ros2Arm(own, heartbeat_timeout_s=0.3)
    try:
        arm.connect()
        assert arm.wait_for_state(60).status == "idle"
        dq = np.full(7, 0.2)
        for k in range(5):  # a motion under way: setpoints moving away from the arm
            arm.command(q0 + 0.02 * (k + 1), dq, goal_seq=7)
            time.sleep(0.02)
        assert arm.state().status == "moving"
        r = _wait(
            lambda: (lambda s: s if s.status == "fault" else None)(arm.state()),
            30,
            "fault after the setpoints stopped",
        )
        assert "heartbeat" in r.message
        # the watchdog latches the fault, then sends the stop: under load the state may show the
        # fault a moment before the stop is counted
        _wait(lambda: arm.counters["stops"] == 1 or None, 30, "the stop counted")
        assert arm.counters["stops"] == 1
        stop = _wait(
            lambda: next(
                (t for t in jtc.trajectories if t.points and not np.any(t.points[0].velocities)),
                None,
            ),
            30,
            "the braking trajectory at the controller",
        )
        assert np.all(np.abs(np.asarray(stop.points[0].positions) - q0) < 0.2)
        with pytest.raises(ArmDriverError, match="fault"):
            arm.command(q0, np.zeros(7))
        arm.clear_fault()
        arm.command(arm.state().q_rad, np.zeros(7))  # accepted again after clear_fault
        with pytest.raises(ArmDriverError, match="joint limits"):
            arm.command(q0 + np.array([10.0, 0, 0, 0, 0, 0, 0]), np.zeros(7))
    finally:
        arm.close()
        own.close()
        jtc.close()


def test_arm_run_ros2_flag_publishes_the_robot_and_its_state(hub, tmp_path):
    """``plantnbv-arm run --arm sim --ros2``: URDF, /tf_static, /tf and joint states reach ROS 2."""

    session, port = hub
    proc = Proc(
        [
            console_script("plantnbv-arm"),
            "run",
            "--arm",
            "sim",
            "--ros2",
            "--cell",
            CELL,
            "--connect",
            f"tcp/127.0.0.1:{port}",
        ],
        tmp_path / "arm.log",
    )
    try:
        wait_graph(
            session,
            lambda g: (
                any(e["kind"] == "NN" and e["node"] == "arm" for e in g)
                and any(e["kind"] == "MP" and e.get("topic") == "/robot_description" for e in g)
            ),
            timeout_s=120,
        )
        late = FakeNode(session, "rviz")
        desc = FakeSubscriber(late, "/robot_description", "std_msgs/msg/String", latched=True)
        static = FakeSubscriber(late, "/tf_static", "tf2_msgs/msg/TFMessage", latched=True)
        js = FakeSubscriber(late, f"/plantnbv/{CELL}/joint_states", "sensor_msgs/msg/JointState")
        tf = FakeSubscriber(late, "/tf", "tf2_msgs/msg/TFMessage")
        assert f'<link name="{CELL}/camera">' in desc.wait(1)[0].data
        assert {t.child_frame_id for t in static.wait(1)[0].transforms} == {
            f"{CELL}/base",
            f"{CELL}/flange",
            f"{CELL}/camera",
        }
        np.testing.assert_allclose(js.wait(1)[0].position, DEFAULT_START_Q_RAD, atol=1e-6)
        msgs = tf.wait(3)
        ns = [
            m.transforms[0].header.stamp.sec * 10**9 + m.transforms[0].header.stamp.nanosec
            for m in msgs
        ]
        assert ns == sorted(ns) and len(msgs[0].transforms) == 7
    finally:
        code = proc.stop(timeout_s=20)
    assert code == 0, (tmp_path / "arm.log").read_text(errors="replace")
