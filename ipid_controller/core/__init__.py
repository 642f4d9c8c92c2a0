"""
The numeric core: numpy only, no ROS.

Differentiators, estimators, the i-PID law, references, the unicycle model and the offline
closed loop live here and are tested without ROS. Only ``*_node.py`` modules import rclpy.
"""
