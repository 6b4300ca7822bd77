"""Thin ROS wrapper of fish_sim (placeholder: starts, logs its parameter, spins until Ctrl-C)."""

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


class Placeholder(Node):
    def __init__(self):
        super().__init__('fish_sim')
        self.declare_parameter('rate', 10.0, ParameterDescriptor(
            description='centroid_rate_hz', floating_point_range=[FloatingPointRange(
                from_value=0.001, to_value=1000.0, step=0.0)]))
        self.get_logger().info(
            f"sim_node started (rate={self.get_parameter('rate').value}); placeholder, no work yet")


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = Placeholder()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
