<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fish_vision</name>
  <version>0.1.0</version>
  <description>fishrig's vision library (never imports rclpy): the tracker's background model, colour classifier and LUT and pipeline, frame sources (files, devices, GenICam cameras through Aravis and pylon), the display's renderer and default sprite, ArUco markers and their detection, the simulated camera view.</description>
  <maintainer email="dev@fishrig.org">fishrig developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>fish_core</exec_depend>
  <!-- finds the installed default sprite (share/fish_vision); not rclpy -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <!-- only to train the classifier (train_svm); the tracker evaluates models with numpy -->
  <exec_depend>python3-sklearn</exec_depend>
  <!-- the exact foreground test's compiled loop (pipeline) -->
  <exec_depend>python3-numba</exec_depend>
  <!-- machine-vision cameras (scripts/setup with the cameras option): Aravis through GObject
       introspection (the typelib is a local rosdep key, requirements/rosdep.yaml), Basler's pylon -->
  <exec_depend>aravis</exec_depend>
  <exec_depend>gir1.2-aravis</exec_depend>
  <exec_depend>python3-gi</exec_depend>
  <exec_depend>python3-pypylon-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
