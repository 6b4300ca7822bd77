<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fish_console</name>
  <version>0.1.0</version>
  <description>The rig console: a web page (ASGI server, websockets) that shows the camera, tracker, display,
    agent, health and protocol progress live, and sets up and steers the rig (calibration incl. ArUco,
    background, classifier, tracker tuning, agent mode, recording) with an access token.</description>
  <maintainer email="dev@fishrig.org">fishrig developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>fish_msgs</exec_depend>
  <exec_depend>fish_core</exec_depend>
  <exec_depend>fish_node</exec_depend>
  <!-- the tracker's own code (background median, classifier training and its LUT, ArUco
       detection), as tools/background and tools/train_classifier use it: one definition, never a copy -->
  <exec_depend>fish_vision</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <!-- from PyPI (requirements/rosdep.yaml defines the keys) -->
  <exec_depend>python3-starlette-pip</exec_depend>
  <exec_depend>python3-uvicorn-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
