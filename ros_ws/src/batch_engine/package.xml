<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>batch_engine</name>
  <version>0.1.0</version>
  <description>The batch core's compiled engine, above the laws: traces the numpy batch, emits C, builds it with gcc and runs it (ctypes).</description>
  <maintainer email="maintainers@slipswarm.dev">slipswarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>formation_core</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
