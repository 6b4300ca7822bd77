<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fish_core</name>
  <version>0.1.0</version>
  <description>fishrig's pure-Python core (never imports rclpy): the paper's model (cells, reward, lags, simulated school, Q-learner, policies, reference and fast trainers, study, Gymnasium env), calibration, atomic writes, image conversion, timing, topic names, provenance.</description>
  <maintainer email="dev@fishrig.org">fishrig developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
