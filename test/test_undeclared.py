"""An undeclared parameter is refused by name (rclpy's own reason lists ``[]``), both nodes."""
import os
import random

from ipid_controller.controller_node import IpidControllerNode
import pytest
import rclpy
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.parameter import Parameter
from sim_unicycle.sim_node import SimUnicycle

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


@pytest.mark.parametrize('node_class', [IpidControllerNode, SimUnicycle])
def test_an_undeclared_parameter_is_refused_with_its_name(node_class):
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=random.SystemRandom().randint(100, 230))
    node = node_class(context=context)
    try:
        with pytest.raises(ParameterNotDeclaredException, match=r"\['gains\.bogus'\]"):
            node.set_parameters([Parameter('gains.bogus', Parameter.Type.DOUBLE, 1.0)])
        # a declared one still goes through the nodes' own validation
        assert node.set_parameters([Parameter('rate_hz', Parameter.Type.DOUBLE, 50.0)])[0]
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
