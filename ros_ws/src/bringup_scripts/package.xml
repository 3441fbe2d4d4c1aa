<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bringup_scripts</name>
  <version>0.1.0</version>
  <description>The swarm command line (run, check, record, replay, report, formation, ...), shipped topology files, bag I/O, figures, live view and the pytest plugin for bag assertions.</description>
  <maintainer email="maintainers@slipswarm.dev">slipswarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>formation_core</exec_depend>
  <exec_depend>batch_engine</exec_depend>
  <exec_depend>swarm_ros</exec_depend>
  <exec_depend>sim_robot</exec_depend>
  <exec_depend>leader_controller</exec_depend>
  <exec_depend>observer_node</exec_depend>
  <exec_depend>follower_node</exec_depend>
  <exec_depend>safety_filter</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <!-- swarm.launch.py, on a Jazzy install (no PyPI wheels: the venv does without) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>swarm_interfaces</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pytest</exec_depend>
  <!-- Also needed, from PyPI (no rosdep keys): mcap, mcap-ros2-support, rosbags (bags), foxglove-sdk
       (live view). See ros_ws/README.md. -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
