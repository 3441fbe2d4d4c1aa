<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>observer_node</name>
  <version>0.1.0</version>
  <description>Distributed observer of the leader's state from the neighbours' estimates.</description>
  <maintainer email="maintainers@slipswarm.dev">slipswarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>formation_core</exec_depend>
  <exec_depend>swarm_ros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>swarm_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
