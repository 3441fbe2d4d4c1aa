<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>formation_core</name>
  <version>0.1.0</version>
  <description>Pure laws of the slip-adaptive swarm (kinematics and slip, leader law, distributed observer, formation law, topology, metrics, numpy swarm model): numpy only, no rclpy.</description>
  <maintainer email="maintainers@slipswarm.dev">slipswarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
