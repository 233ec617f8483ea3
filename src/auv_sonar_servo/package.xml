<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>auv_sonar_servo</name>
  <version>0.3.0</version>
  <description>Sliding-mode acoustic servoing: a gated Kalman range estimator and a sliding-mode position controller with integral action and anti-windup, as pure cores and ROS 2 nodes (the onboard package: no simulation, no tools).</description>
  <maintainer email="maintainers@auv-sonar-servo.invalid">AUV sonar servo maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>auv_msgs_util</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <!-- Python dependencies (rosdep keys of rosdistro's rosdep/python.yaml; pinned for pip in
       requirements/runtime.txt and requirements/test.txt) -->
  <exec_depend>python3-numpy</exec_depend>
  <test_depend>python3-filterpy-pip</test_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
