"""
Lockstep replay: feed a recorded run to a controller node one step at a time.

``ipid_bag play BAG --lockstep`` drives an ``ipid_controller`` node started with
``-p use_sim_time:=true -p measurement.type:=odom``. For every step of the recording (rebuilt
from ``/ipid/u`` and ``/ipid/measurement`` as :func:`ipid_controller.bag.rerun.recorded_steps`
does) the player publishes the measurement that step was given, as ``nav_msgs/Odometry`` on
``/odom`` (the recorded ``/odom`` message with that stamp if the bag has it, else one built from
``/ipid/measurement``: the stamp and position the controller used), then ``/clock`` at the
recorded step time, and waits for the node's ``/ipid/u`` of that step before the next one.

Why it repeats the live run exactly:

- the node's step timer ticks on the clock's grid of its period, live (it is created just after
  a multiple of the period) and under sim time (rcl anchors it at time 0), so a ``/clock`` at a
  recorded step time fires exactly one step at exactly that time;
- each measurement reaches the node before the ``/clock`` of its step (a short settle time,
  then the handshake on ``/ipid/u``), with its recorded stamp in the header;
- the first ``/clock`` is in the second the live node took as its time origin, so the core
  sees the same float times.

Why this is needed: with the robot out of the loop the i-PID (v integrated from xi, F estimated
from its own past inputs) does not forget a difference in its inputs: jittering the recorded
step times by 10 us moves the commands by 6-16 % (RMS) after 20 s, one missing measurement by
68-120 %, and a plain timed replay is 120-130 % off over the run (``bench/bench_replay.py``,
``bench/results/replay.md``), so a replay with its own timing cannot repeat the live commands.

A Pose2D has no header; under sim time the node stamps it on receipt, so a controller reading
``/pose`` cannot be fed its live stamps: the player refuses to run against one.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
import time
from typing import Any, Callable, Optional

from ipid_controller import topics as node_topics
from ipid_controller.bag import qos
from ipid_controller.bag.errors import BagError
from ipid_controller.bag.reader import BagReader, decode
from ipid_controller.bag.rerun import (compare_commands, Difference, find_recorded_params,
                                       recorded_steps, RecordedSteps, stamp_ns, Tick, TOLERANCE)
from ipid_controller.bag.rosqos import dict_to_profile
from ipid_controller.core.timebase import NS
from ipid_controller.topics import absolute, decode_measurement, decode_u

ODOM_TOPIC = absolute(node_topics.ODOM)
POSE_TOPIC = absolute(node_topics.POSE)
CLOCK_TOPIC = node_topics.CLOCK
U_TOPIC = absolute(node_topics.U)
MEAS_TOPIC = absolute(node_topics.MEASUREMENT)


def timer_period_ns(rate_hz: float) -> int:
    """Period (ns) of a timer of ``rate_hz``, rounded as rclpy's ``create_timer`` does."""
    return int(float(1.0 / rate_hz) * 1e9)


def first_unreachable_tick(stamps: list[int], period_ns: int) -> Optional[int]:
    """
    Index of the first step time a sim-time timer cannot fire at, None if it fires at all.

    Replays rcl's rule (``rcl_timer_call``): a timer created at time 0 fires when the clock
    reaches its next call time, which then moves on by one period, or to the first multiple
    of the period after now if it is behind. ``stamps`` are the ``/clock`` values in order.
    """
    next_call = period_ns
    for i, now in enumerate(stamps):
        if now < next_call:
            return i
        next_call += period_ns
        if next_call <= now:
            next_call += (1 + (now - next_call) // period_ns) * period_ns
    return None


@dataclass
class LockstepResult:
    """
    What a lockstep replay did and how the controller's commands compare with the recording.

    Attributes
    ----------
    steps : int
        Steps replayed (``/clock`` ticks answered by the controller).
    measurements : int
        Of those, steps given a measurement.
    synthesized : int
        Measurements built from ``/ipid/measurement`` because ``/odom`` of that stamp was not
        recorded.
    difference : Difference
        Largest |replayed - recorded| of xi, omega and v over the steps with a recorded
        ``/ipid/u``, and where.
    measurement_mismatches : int
        Steps where the controller's ``/ipid/measurement`` is not the recorded one (missing,
        extra, or other stamp or step time).
    seconds : float
        Wall time the replay took.

    """

    steps: int = 0
    measurements: int = 0
    synthesized: int = 0
    difference: Difference = Difference(0.0, 0.0, 0.0, 0, math.nan)
    measurement_mismatches: int = 0
    seconds: float = 0.0
    replayed_u: dict[int, tuple[float, float, float]] = field(default_factory=dict, repr=False)

    @property
    def identical(self) -> bool:
        """Tell whether the replay gave the recorded commands on the recorded measurements."""
        return (self.difference.max <= TOLERANCE and self.measurement_mismatches == 0
                and self.difference.compared > 0)


class LockstepPlayer:
    """
    Feed the steps of a recorded run to a controller node, one at a time.

    Parameters
    ----------
    node : rclpy.node.Node
        Node of the player (system clock); the player spins it itself.
    path : str or Path
        Bag of a run of the ``ipid_controller`` node (``/ipid/u`` and ``/ipid/measurement``).
    settle_s : float
        Wall time between a measurement and the ``/clock`` of its step.
    rate_hz : float, optional
        Rate of the controller's timer; default: the recorded parameters, else the median
        step interval.

    Raises
    ------
    BagError
        If the bag cannot be read, lacks the controller's topics, or its step times are not
        on the grid of a sim-time timer (recorded before the node aligned its timer).

    """

    def __init__(self, node: Any, path: str | os.PathLike[str], settle_s: float = 0.002,
                 rate_hz: Optional[float] = None) -> None:
        from geometry_msgs.msg import PointStamped, Vector3Stamped
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        if not settle_s >= 0.0:
            msg = f'settle time must be >= 0 s, not {settle_s}.'
            raise BagError(msg)
        self._node = node
        self.settle_s = settle_s
        with BagReader(path) as reader:
            self.steps: RecordedSteps = recorded_steps(reader)
            if not self.steps.n_measurements:
                msg = f'{path}: no step of the recording was given a measurement.'
                raise BagError(msg)
            self._odom = self._recorded_odom(reader)
            offers = (reader.topics[ODOM_TOPIC].offered_qos_profiles
                      if ODOM_TOPIC in reader.topics else None)
        self.period_ns = timer_period_ns(rate_hz or self._recorded_rate(path))
        self.schedule = self._schedule()
        bad = first_unreachable_tick([ns for ns, _tick in self.schedule], self.period_ns)
        if bad is not None:
            t = self.schedule[bad][0] / NS
            msg = (f'{path}: the step at {t:.6f} s is not on the {self.period_ns} ns grid of a '
                   'sim-time timer (the controller that recorded it did not align its timer), '
                   'so no /clock can repeat the recorded step times; use ipid_bag rerun.')
            raise BagError(msg)
        profile = dict_to_profile(qos.offer_for_playback(offers or [qos.make_profile()]))
        self._odom_pub = node.create_publisher(Odometry, ODOM_TOPIC, profile)
        self._clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, 10)
        self._replies: dict[int, tuple[float, float, float]] = {}
        self._measured: dict[int, float] = {}  # stamp (ns) -> step time the node passed it at
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self._subs = [node.create_subscription(Vector3Stamped, U_TOPIC, self._on_u, reliable),
                      node.create_subscription(PointStamped, MEAS_TOPIC, self._on_meas,
                                               reliable)]

    # ------------------------------------------------------------------ the recording
    @staticmethod
    def _recorded_odom(reader: BagReader) -> dict[int, bytes]:
        """Return the serialized ``/odom`` messages of the bag by header stamp (ns)."""
        if ODOM_TOPIC not in reader.topics:
            return {}
        out = {}
        for message in reader.messages([ODOM_TOPIC]):
            out[stamp_ns(decode(message).header.stamp)] = message.data
        return out

    def _recorded_rate(self, path: str | os.PathLike[str]) -> float:
        try:
            flat, _source = find_recorded_params(path)
            if 'rate_hz' in flat:
                return float(flat['rate_hz'])
        except BagError:
            pass
        stamps = [k.stamp_ns for k in self.steps.ticks]
        gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
        if not gaps:
            return 100.0
        return float(round(NS / gaps[len(gaps) // 2]))

    def _schedule(self) -> list[tuple[int, Optional[Tick]]]:
        """``/clock`` values to publish, with the recorded step each one fires (None: origin)."""
        ticks = self.steps.ticks
        origin_ns = self.steps.time_origin * NS
        out: list[tuple[int, Optional[Tick]]] = []
        if ticks[0].stamp_ns >= origin_ns + NS:
            # The node takes the second of its first step as its time origin: step once in
            # the live origin second (a step without a measurement only sets the step time).
            out.append((origin_ns, None))
        out += [(k.stamp_ns, k) for k in ticks]
        return out

    # ------------------------------------------------------------------ the controller
    def _on_u(self, msg: Any) -> None:
        self._replies[stamp_ns(msg.header.stamp)] = decode_u(msg)

    def _on_meas(self, msg: Any) -> None:
        self._measured[stamp_ns(msg.header.stamp)] = decode_measurement(msg)[2]

    def _spin(self, executor: Any, cond: Callable[[], bool], timeout_s: float,
              should_stop: Callable[[], bool]) -> bool:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if should_stop() or time.monotonic() > deadline:
                return cond()
            executor.spin_once(timeout_sec=0.01)
        return True

    def wait_for_controller(self, executor: Any, timeout_s: float,
                            should_stop: Callable[[], bool] = lambda: False) -> None:
        """
        Wait until a controller reads ``/odom`` and ``/clock`` and publishes ``/ipid/u``.

        Raises
        ------
        BagError
            On timeout, naming what is missing (a controller reading ``/pose`` is named).

        """
        def ready() -> bool:
            return (self._odom_pub.get_subscription_count() > 0
                    and self._clock_pub.get_subscription_count() > 0
                    and self._subs[0].get_publisher_count() > 0)

        if not self._spin(executor, ready, timeout_s, should_stop):
            if should_stop():
                return
            if self._node.count_subscribers(POSE_TOPIC) > 0 and \
                    self._odom_pub.get_subscription_count() == 0:
                msg = ('the controller reads /pose: a Pose2D has no stamp, so its live '
                       'measurement times cannot be replayed; start it with -p '
                       'measurement.type:=odom -p use_sim_time:=true.')
            else:
                msg = (f'no controller reading /odom and /clock and publishing /ipid/u within '
                       f'{timeout_s:g} s; start ipid_controller with the recorded parameters '
                       'and -p use_sim_time:=true -p measurement.type:=odom.')
            raise BagError(msg)
        # A best-effort reader drops what arrives before it matched the writer: give the
        # controller's side of the discovery time to finish.
        self._spin(executor, lambda: False, 0.5, should_stop)

    def _odom_message(self, tick: Tick) -> tuple[Any, bool]:
        from nav_msgs.msg import Odometry

        m = tick.measurement
        stamp = tick.measurement_stamp_ns
        if stamp in self._odom:
            return self._odom[stamp], False
        msg = Odometry()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, NS)
        msg.header.frame_id = node_topics.WORLD_FRAME
        msg.child_frame_id = node_topics.BODY_FRAME
        msg.pose.pose.position.x = m.x
        msg.pose.pose.position.y = m.y
        msg.pose.pose.orientation.w = 1.0
        return msg, True

    def play(self, executor: Any, step_timeout_s: float = 5.0,
             progress: Optional[Callable[[int, int], None]] = None,
             should_stop: Callable[[], bool] = lambda: False) -> LockstepResult:
        """
        Replay every recorded step and compare the controller's commands with the recorded ones.

        Raises
        ------
        BagError
            If the controller does not answer a step within ``step_timeout_s``.

        """
        from rosgraph_msgs.msg import Clock

        result = LockstepResult()
        started = last_progress = time.monotonic()
        for clock_ns, tick in self.schedule:
            if should_stop():
                break
            if tick is not None and tick.measurement is not None:
                msg, synthesized = self._odom_message(tick)
                self._odom_pub.publish(msg)
                result.synthesized += synthesized
                result.measurements += 1
                deadline = time.monotonic() + self.settle_s
                while time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=max(deadline - time.monotonic(), 0.0))
            clock = Clock()
            clock.clock.sec, clock.clock.nanosec = divmod(clock_ns, NS)
            self._clock_pub.publish(clock)
            # /clock is best effort: publish it again (the same time fires no second step)
            # until the step's /ipid/u is back.
            deadline = time.monotonic() + step_timeout_s
            while not self._spin(executor, lambda: clock_ns in self._replies,
                                 0.25, should_stop):
                if should_stop():
                    break
                if time.monotonic() > deadline:
                    msg = (f'the controller did not step at {clock_ns / NS:.6f} s within '
                           f'{step_timeout_s:g} s (is it running with -p use_sim_time:=true '
                           'and nothing else publishing /clock?).')
                    raise BagError(msg)
                self._clock_pub.publish(clock)
            if tick is not None:
                result.steps += 1
            if progress is not None and time.monotonic() - last_progress >= 1.0:
                last_progress = time.monotonic()
                progress(result.steps, len(self.steps.ticks))
        # the last /ipid/measurement may trail its /ipid/u
        self._spin(executor, lambda: False, 0.2, should_stop)
        result.seconds = time.monotonic() - started
        self._compare(result)
        return result

    def _compare(self, result: LockstepResult) -> None:
        result.difference = compare_commands(
            self.steps.ticks, [self._replies.get(k.stamp_ns) for k in self.steps.ticks])
        result.replayed_u = dict(self._replies)
        expected = {k.measurement_stamp_ns: k.t for k in self.steps.ticks
                    if k.measurement is not None}
        got = self._measured
        result.measurement_mismatches = sum(
            1 for ns in set(expected) | set(got) if expected.get(ns) != got.get(ns))

    def close(self) -> None:
        """Destroy the publishers and subscriptions."""
        for sub in self._subs:
            self._node.destroy_subscription(sub)
        self._node.destroy_publisher(self._odom_pub)
        self._node.destroy_publisher(self._clock_pub)
        self._subs.clear()


__all__ = ['first_unreachable_tick', 'LockstepPlayer', 'LockstepResult', 'timer_period_ns',
           'TOLERANCE']
