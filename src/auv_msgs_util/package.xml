<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>auv_msgs_util</name>
  <version>0.3.0</version>
  <description>Generic ROS 2 plumbing: unit conversions, validation, parameter descriptors, node main and lifecycle helpers, rosbag2-compatible MCAP recording, playback, repair and a Foxglove live-view bridge.</description>
  <maintainer email="maintainers@auv-sonar-servo.invalid">AUV sonar servo maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- Python dependencies (rosdep keys of rosdistro's rosdep/python.yaml; pinned for pip in
       requirements/runtime.txt) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- key unconfirmed in rosdistro: pip installs zstandard from requirements/runtime.txt -->
  <exec_depend>python3-zstandard</exec_depend>
  <!-- key unconfirmed in rosdistro: pip installs lz4 from requirements/runtime.txt -->
  <exec_depend>python3-lz4</exec_depend>
  <!-- key unconfirmed in rosdistro: pip installs mcap from requirements/runtime.txt -->
  <exec_depend>python3-mcap-pip</exec_depend>
  <!-- key unconfirmed in rosdistro: pip installs foxglove-sdk from requirements/runtime.txt -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
