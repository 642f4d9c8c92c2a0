"""
rosbag2-compatible MCAP recording, replay, inspection and recovery (``ipid_bag``).

Pure modules (no rclpy): :mod:`.writer`, :mod:`.reader`, :mod:`.recover`, :mod:`.metadata`,
:mod:`.qos`, :mod:`.typesupport`, :mod:`.topics`. ROS shells: :mod:`.recorder`,
:mod:`.player`, and the command line :mod:`.cli`.
"""
from __future__ import annotations

from ipid_controller.bag.errors import BagError
from ipid_controller.bag.topics import DEFAULT_TOPICS

__all__ = ['BagError', 'DEFAULT_TOPICS']
