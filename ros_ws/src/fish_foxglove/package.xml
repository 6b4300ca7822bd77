<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fish_foxglove</name>
  <version>0.1.0</version>
  <description>Foxglove WebSocket server for the live graph: every topic, ROS 2 schemas, CDR payloads.</description>
  <maintainer email="dev@fishrig.org">fishrig developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>fish_core</exec_depend>
  <exec_depend>fish_node</exec_depend>
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>python3-websockets</exec_depend>
  <!-- PyPI (requirements/python.txt): foxglove-sdk, websockets, rosbags -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
