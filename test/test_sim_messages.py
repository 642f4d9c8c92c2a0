"""
What the simulator publishes each tick (serialized by ``ipid_controller.cdr``), field by field.

The node is built in-process with its publishers replaced by recorders (no DDS traffic); each
recorded message is read back with the bag tools' CDR reader (rosbags), as a recorder would.
"""
from __future__ import annotations

import math
import os
import random
from types import SimpleNamespace

from ipid_controller import topics
from ipid_controller.bag.typesupport import deserialize
import numpy as np
import pytest

DOMAIN = random.SystemRandom().randint(160, 169)


@pytest.fixture
def make_sim():
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    from rclpy.parameter import Parameter
    from sim_unicycle.sim_node import SimUnicycle
    made = []

    def make(**params):
        context = rclpy.context.Context()
        rclpy.init(context=context, domain_id=DOMAIN)
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        node = SimUnicycle(context=context, parameter_overrides=overrides)
        made.append((node, context))
        if node.ticker is not None:
            node.ticker.stop()  # its ticks would publish too
        sent = {}

        def recorder(name):
            return SimpleNamespace(publish=lambda m: sent.setdefault(name, []).append(
                deserialize(m, topics.TYPES[name])))

        node.pub_pose, node.pub_odom = recorder(topics.POSE), recorder(topics.ODOM)
        node.pub_truth = recorder(topics.GROUND_TRUTH)
        if node.pub_clock is not None:
            node.pub_clock = recorder(topics.CLOCK)
        return node, sent

    yield make
    for node, context in made:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _check_odometry(msg, ns, pose, v, omega):
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(ns, 10**9)
    assert msg.header.frame_id == topics.WORLD_FRAME
    assert msg.child_frame_id == topics.BODY_FRAME
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    assert (p.x, p.y, p.z) == (pose[0], pose[1], 0.0)
    assert (q.x, q.y) == (0.0, 0.0)
    assert q.z == math.sin(0.5 * pose[2]) and q.w == math.cos(0.5 * pose[2])
    assert topics.decode_odometry(msg)[2] == pytest.approx(pose[2], abs=1e-12)
    t = msg.twist.twist
    assert (t.linear.x, t.linear.y, t.linear.z) == (v, 0.0, 0.0)
    assert (t.angular.x, t.angular.y, t.angular.z) == (0.0, 0.0, omega)
    assert list(msg.twist.covariance) == [0.0] * 36


def test_pose_odom_and_ground_truth_of_a_tick(make_sim):
    node, sent = make_sim(**{'noise.std': [0.03, 0.04], 'noise.theta_std': 0.05})
    state = np.array([1.25, -0.5, 2.75])
    z = np.array([1.2, -0.45, 2.7])
    t = 1_700_000_000.015625
    for k in range(2):  # the covariance written once is kept in the next message
        node._publish(t + k, state, z, 0.75, -0.3)
    ns = int(round(t * 1e9))
    for k in range(2):
        pose = sent[topics.POSE][k]
        assert (pose.x, pose.y, pose.theta) == tuple(z)
        odom, truth = sent[topics.ODOM][k], sent[topics.GROUND_TRUTH][k]
        _check_odometry(odom, ns + k * 10**9, z, 0.75, -0.3)
        _check_odometry(truth, ns + k * 10**9, state, 0.75, -0.3)
        cov = np.zeros(36)
        cov[0], cov[7], cov[35] = 0.03 ** 2, 0.04 ** 2, 0.05 ** 2
        assert list(odom.pose.covariance) == cov.tolist()
        assert list(truth.pose.covariance) == [0.0] * 36


def test_the_clock_it_publishes_when_it_owns_time(make_sim):
    node, sent = make_sim(publish_clock=True, **{'noise.enabled': False})
    node._tick()
    node._tick()
    clocks = [(c.clock.sec, c.clock.nanosec) for c in sent[topics.CLOCK]]
    assert clocks == [(0, 10_000_000), (0, 20_000_000)]
    assert [(p.x, p.y, p.theta) for p in sent[topics.POSE]] == [(0.0, 0.0, 0.0)] * 2


def test_live_commands_are_taken_at_the_tick_and_act_from_their_arrival(make_sim):
    """
    Live, the tick takes the commands (no executor spins anything here), each from its arrival.

    A TwistStamped published on the node-specific remapped topic reaches the hidden node's
    reader; the next tick applies it from its arrival time, so the state at the tick is the
    command integrated over exactly the time since then.
    """
    import time

    from geometry_msgs.msg import TwistStamped
    import rclpy
    from rclpy.qos import qos_profile_sensor_data

    node, sent = make_sim(**{'noise.enabled': False, 'cmd_vel.stamped': True,
                             'cmd_timeout_s': 0.0})
    assert node.live and node._cmd_sub is not None
    assert not [s for s in node.subscriptions if s.topic_name == '/cmd_vel']
    pub_node = rclpy.create_node('cmd_source', context=node.context)
    try:
        pub = pub_node.create_publisher(TwistStamped, 'cmd_vel', qos_profile_sensor_data)
        infos = pub_node.get_subscriptions_info_by_topic('/cmd_vel')
        assert [i.node_name for i in infos] == ['_sim_unicycle_commands']
        deadline = time.monotonic() + 10.0
        while not pub.get_subscription_count():
            assert time.monotonic() < deadline
            time.sleep(0.01)
        node.model.reset(node.now_s())
        msg = TwistStamped()
        msg.twist.linear.x = 1.0
        pub.publish(msg)
        while True:
            time.sleep(0.02)
            t_before = node.now_s()
            node._tick()
            if node.n_cmd:
                break
            assert time.monotonic() < deadline
        t_after = node.now_s()
        assert node.n_cmd == 1
        arrived = node.last_cmd_t
        assert arrived < t_before  # its arrival, not the tick that took it
        x = sent[topics.GROUND_TRUTH][-1].pose.pose.position.x
        t_tick = node.model.t
        assert t_before <= t_tick <= t_after
        assert x == pytest.approx(t_tick - arrived, abs=1e-9)
    finally:
        pub_node.destroy_node()


def test_a_command_after_a_silence_finds_the_robot_stopped_at_the_timeout(make_sim):
    """A command arriving after more than cmd_timeout_s of silence: the stop came first."""
    from geometry_msgs.msg import Twist

    node, _sent = make_sim(**{'noise.enabled': False, 'cmd_timeout_s': 0.2})
    t0 = node.now_s() - 2.0
    node.model.reset(t0)
    drive = Twist()
    drive.linear.x = 1.0
    node._on_cmd(drive, int(round(t0 * 1e9)))
    # no tick in between (a stopped simulator, taking its commands when it goes on)
    node._on_cmd(drive, int(round((t0 + 1.0) * 1e9)))
    assert node.n_stale_stops == 1
    assert node.model.t == pytest.approx(t0 + 1.0)
    assert node.model.state[0] == pytest.approx(0.2, abs=1e-6)  # 1 m/s until the timeout
    assert (node.model.v, node.n_cmd) == (1.0, 2)  # then the new command, from its arrival
