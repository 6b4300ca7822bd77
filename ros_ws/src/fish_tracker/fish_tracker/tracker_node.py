"""Thin ROS wrapper of fish_tracker (placeholder: starts, logs its parameter, spins until Ctrl-C)."""

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


class Placeholder(Node):
    def __init__(self):
        super().__init__('fish_tracker')
        self.declare_parameter('threshold', 40.0, ParameterDescriptor(
            description='background_subtraction_threshold', floating_point_range=[FloatingPointRange(
                from_value=0.001, to_value=1000.0, step=0.0)]))
        self.get_logger().info(
            f"tracker_node started (threshold={self.get_parameter('threshold').value}); placeholder, no work yet")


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
