<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>auv_plant_sim</name>
  <version>0.3.0</version>
  <description>Surge dynamics of the NPS AUV II with ocean current and thruster lag, and a noisy, faulty sonar model, as a pure numpy core and a ROS 2 node; and the simulation side and tools built on auv_sonar_servo: the closed-loop simulation, the auv-servo command (run, reproduce, analyze, reestimate, sweep, stability), paper reproduction and bag analysis.</description>
  <maintainer email="maintainers@auv-sonar-servo.invalid">AUV sonar servo maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>auv_msgs_util</exec_depend>
  <exec_depend>auv_sonar_servo</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <!-- Python dependencies (rosdep keys of rosdistro's rosdep/python.yaml; pinned for pip in
       requirements/runtime.txt) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- rosdistro defines python3-numba for Debian and older Ubuntu releases only; pip installs
       numba from requirements/runtime.txt -->
  <exec_depend>python3-numba</exec_depend>
  <!-- key unconfirmed in rosdistro: pip installs dask from requirements/runtime.txt -->
  <exec_depend>python3-dask</exec_depend>
  <!-- key unconfirmed in rosdistro: pip installs distributed from requirements/runtime.txt -->
  <exec_depend>python3-distributed</exec_depend>
  <!-- key unconfirmed in rosdistro: pip installs pyarrow from requirements/runtime.txt -->
  <exec_depend>python3-pyarrow-pip</exec_depend>
  <!-- key unconfirmed in rosdistro: pip installs optuna from requirements/runtime.txt -->
  <exec_depend>python3-optuna-pip</exec_depend>
  <!-- key unconfirmed in rosdistro: pip installs cmaes from requirements/runtime.txt -->
  <exec_depend>python3-cmaes-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
