"""
One definition of the topics and of the step message layout (``ipid_controller.topics``).

The controller node fills its messages with the functions of ``topics``; ``ipid_bag rerun``
writes ``topics.step_messages``. These tests publish one step through the node (publishers
replaced by recorders, no DDS traffic) and compare every field with what a re-run bag holds
for the same step, after a CDR round trip; and check that the bag tools read back the values.
"""
from __future__ import annotations

import math
import os
import random
from types import SimpleNamespace

from ipid_controller import topics
from ipid_controller.bag.topics import DEFAULT_TOPICS, expected_types
from ipid_controller.bag.typesupport import deserialize, serialize
from ipid_controller.core.controller import Measurement, StepOutput
import numpy as np
import pytest

DOMAIN = random.SystemRandom().randint(60, 69)


def _step(status: str = 'ok') -> StepOutput:
    return StepOutput(t=1.25, v=0.75, omega=-0.3, xi=0.2, status=status, t_ref=1.2,
                      ref_p=np.array([1.5, -0.25]), est_p=np.array([1.49, -0.26]),
                      theta_hat=2.5, f_hat=np.array([0.01, -0.02]), alpha_index=2)


def _as_dict(msg) -> dict:
    """Return a message (rclpy or rosbags) as nested dicts of its fields."""
    if hasattr(msg, 'get_fields_and_field_types'):
        names = list(msg.get_fields_and_field_types())
    elif hasattr(msg, '__dataclass_fields__'):
        names = [n for n in msg.__dataclass_fields__ if n != '__msgtype__']
    elif hasattr(msg, 'tolist'):
        return msg.tolist()  # covariance arrays
    else:
        return list(msg) if isinstance(msg, (tuple, list)) else msg
    return {n: _as_dict(getattr(msg, n)) for n in names}


@pytest.mark.parametrize('status', ['ok', 'stopped', 'waiting', 'timeout', 'no_path'])
def test_step_messages_round_trip_and_decode(status):
    out = _step(status)
    step_ns = 1_700_000_123 * 1_000_000_000 + 456_789_000
    msgs = topics.step_messages(step_ns, out, 2_000_000)
    names = [m[0] for m in msgs]
    if status in topics.APPLY_STATUSES:
        assert names == ['/cmd_vel', '/ipid/u', '/reference', '/ipid/estimate', '/ipid/f_hat',
                         '/ipid/alpha_index']
    else:
        assert names == ['/cmd_vel', '/ipid/u']
    decoded = {name: deserialize(serialize(fields, typename), typename)
               for name, typename, fields in msgs}
    for name, typename, _fields in msgs:
        assert DEFAULT_TOPICS[name] == typename  # the recorder expects what is written
    assert topics.decode_u(decoded['/ipid/u']) == (0.2, -0.3, 0.75)
    assert topics.decode_cmd_vel(decoded['/cmd_vel']) == (0.75, -0.3)
    u_stamp = decoded['/ipid/u'].header.stamp
    assert (u_stamp.sec, u_stamp.nanosec) == (1_700_000_123, 456_789_000)
    if status in topics.APPLY_STATUSES:
        ref = decoded['/reference']
        assert (ref.header.stamp.sec, ref.header.stamp.nanosec) == (1_700_000_123, 458_789_000)
        assert topics.decode_reference(ref) == (1.5, -0.25)
        x, y, theta, v = topics.decode_odometry(decoded['/ipid/estimate'])
        assert (x, y, v) == (1.49, -0.26, 0.75) and math.isclose(theta, 2.5, abs_tol=1e-12)
        assert decoded['/ipid/estimate'].child_frame_id == topics.BODY_FRAME
        assert decoded['/ipid/alpha_index'].data == 2


def test_stamped_cmd_vel_is_stamped_with_the_step_time():
    msgs = topics.step_messages(5 * 10**9 + 7, _step(), 0, topics.TWIST_STAMPED, 'robot')
    name, typename, fields = msgs[0]
    assert (name, typename) == ('/cmd_vel', 'geometry_msgs/msg/TwistStamped')
    msg = deserialize(serialize(fields, typename), typename)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (5, 7,
                                                                                     'robot')
    assert topics.decode_cmd_vel(msg) == (0.75, -0.3)
    assert set(expected_types('/cmd_vel')) == {'geometry_msgs/msg/Twist',
                                               'geometry_msgs/msg/TwistStamped'}
    assert expected_types('/ipid/u') == ('geometry_msgs/msg/Vector3Stamped',)
    assert expected_types('/chatter') == ()


def test_measurement_and_apply_stamp():
    assert topics.measurement_point(1.0, 2.0, 3.5) == (1.0, 2.0, 3.5)
    assert topics.apply_stamp_ns(10**9, 0.0125) == 10**9 + 12_500_000
    assert topics.absolute('ipid/u') == '/ipid/u' and topics.absolute('/clock') == '/clock'


def test_the_node_publishes_the_layout_the_rerun_writes(monkeypatch):
    """The node's ``_publish`` for one step, field by field, against ``step_messages``."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    from ipid_controller.controller_node import IpidControllerNode
    from rclpy.parameter import Parameter

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    node = None
    try:
        node = IpidControllerNode(context=context, parameter_overrides=[
            Parameter('delay.command_s', Parameter.Type.DOUBLE, 0.015)])
        if node.ticker is not None:
            node.ticker.stop()  # its steps would publish too
        if node.timer is not None:
            node.timer.cancel()
        sent: dict[str, object] = {}

        def recorder(name):
            # the node publishes serialized messages (ipid_controller.cdr): read them with
            # the bag tools' own CDR reader (rosbags), as a recorder would
            return SimpleNamespace(publish=lambda m: sent.__setitem__(
                name, _as_dict(deserialize(m, topics.TYPES[name]))))

        for attr, name in (('pub_u', topics.U), ('pub_meas', topics.MEASUREMENT),
                           ('pub_ref', topics.REFERENCE), ('pub_est', topics.ESTIMATE),
                           ('pub_f', topics.F_HAT), ('pub_alpha', topics.ALPHA_INDEX)):
            monkeypatch.setattr(node, attr, recorder(name))
        monkeypatch.setattr(node.interfaces.cmd, 'publisher', recorder(topics.CMD_VEL))
        step_ns = 1_700_000_000 * 10**9 + 10_000_000
        meas_ns = 1_700_000_000 * 10**9 + 5_000_000
        out = _step()
        m = Measurement(0.005, 1.25, -0.5)
        node._publish(step_ns, 0.01, out, meas_ns, m)
        expected = {name: _as_dict(deserialize(serialize(fields, typename), typename))
                    for name, typename, fields in topics.step_messages(step_ns, out,
                                                                       15_000_000)}
        for name in (topics.CMD_VEL, topics.U, topics.REFERENCE, topics.ESTIMATE, topics.F_HAT,
                     topics.ALPHA_INDEX):
            assert sent[name] == expected[topics.absolute(name)], name
        meas = sent[topics.MEASUREMENT]
        assert meas['header']['stamp'] == {'sec': 1_700_000_000, 'nanosec': 5_000_000}
        assert meas['header']['frame_id'] == topics.WORLD_FRAME
        assert (meas['point']['x'], meas['point']['y'], meas['point']['z']) == \
            topics.measurement_point(1.25, -0.5, 0.01)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.fixture
def make_controller():
    """Return ``make(**kwargs)``: an ``IpidControllerNode`` in a context of its own domain."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    from ipid_controller.controller_node import IpidControllerNode
    import rclpy

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    made = []

    def make(**kwargs):
        made.append(IpidControllerNode(context=context, **kwargs))
        return made[-1]

    make.context = context
    try:
        yield make
    finally:
        for node in made:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_pose_stamps_follow_use_sim_time(make_controller):
    """Source stamps live; the ROS clock once use_sim_time is set at run time."""
    import time

    from geometry_msgs.msg import Pose2D
    from rclpy.parameter import Parameter

    node = make_controller()
    if node.ticker is not None:
        node.ticker.stop()
    src = time.time_ns() - 2_000_000
    node._on_pose(Pose2D(x=1.0, y=2.0, theta=0.5), {'source_timestamp': src})
    assert node._latest == (src, 1.0, 2.0, 0.5)
    before = time.time_ns()
    node._on_pose(Pose2D(x=1.5, y=2.0, theta=0.5), {'source_timestamp': before + 10**10})
    assert before <= node._latest[0] <= time.time_ns()  # a future source: receipt time
    assert node.set_parameters([Parameter('use_sim_time', value=True)])[0].successful
    node._latest = None
    node._on_pose(Pose2D(x=3.0, y=4.0, theta=0.0), {'source_timestamp': src + 1})
    assert node._latest == (0, 3.0, 4.0, 0.0)  # the ROS clock, no /clock yet


def test_live_measurements_are_taken_by_the_step_thread_on_the_remapped_topic(make_controller):
    """
    Live, no executor serves the measurement: the step thread takes it, stamped at its source.

    The subscription is on the hidden node, on the topic as the controller node resolves it
    (a node-specific remapping included); the controller node itself subscribes nothing on
    it, and nothing is spun here, yet the steps get every measurement.
    """
    import time

    from geometry_msgs.msg import Pose2D
    import rclpy
    from rclpy.qos import qos_profile_sensor_data

    node = make_controller(cli_args=['--ros-args', '-r', 'ipid_controller:pose:=/robot_7/pose'])
    assert node.live and node.ticker is not None
    assert not [s for s in node.subscriptions if s.topic_name in ('/pose', '/robot_7/pose')]
    pub_node = rclpy.create_node('pose_source', context=make_controller.context)
    try:
        pub = pub_node.create_publisher(Pose2D, '/robot_7/pose', qos_profile_sensor_data)
        infos = pub_node.get_subscriptions_info_by_topic('/robot_7/pose')
        assert [i.node_name for i in infos] == ['_ipid_controller_measurements']
        deadline = time.monotonic() + 10.0
        while not pub.get_subscription_count() and time.monotonic() < deadline:
            time.sleep(0.01)
        sent = []
        for k in range(30):
            before = time.time_ns()
            pub.publish(Pose2D(x=0.01 * k, y=-0.02 * k, theta=0.0))
            sent.append((before, time.time_ns()))
            time.sleep(0.01)
        while node._latest is None or node._latest[1] != 0.29:
            assert time.monotonic() < deadline, node._latest
            time.sleep(0.01)
        stamp = node._latest[0]
        assert sent[-1][0] <= stamp <= sent[-1][1]  # the write time, not the take time
        assert node._latest[1:3] == (0.29, -0.58)
        assert node.n_dropped == 0
    finally:
        pub_node.destroy_node()


def test_a_taken_pose_without_a_source_stamp_is_stamped_at_its_arrival(make_controller):
    """The receive stamp of a taken Pose2D is when its reader got it, not when it was taken."""
    import time

    from geometry_msgs.msg import Pose2D
    from rclpy.parameter import Parameter

    node = make_controller(parameter_overrides=[
        Parameter('measurement.pose_stamp', value='receive')])
    node.ticker.stop()
    arrived = time.time_ns() - 3_000_000
    node._on_pose(Pose2D(x=1.0, y=2.0, theta=0.5),
                  {'source_timestamp': arrived - 1_000_000, 'received_timestamp': arrived})
    assert node._latest == (arrived, 1.0, 2.0, 0.5)  # receive: not the source stamp
    before = time.time_ns()
    node._on_pose(Pose2D(x=1.5, y=2.0, theta=0.5), {'received_timestamp': before + 10**10})
    assert before <= node._latest[0] <= time.time_ns()  # a future arrival: now
