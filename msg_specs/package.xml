<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tissue_force_msgs</name>
  <version>0.1.0</version>
  <description>
    Messages and services of tissue_force_ros: insertion phase changes, insertion events
    (fracture, layer puncture, exit, reset, faults), preset selection, and the actions that
    identify and diagnose recorded bags (goal, feedback, typed result). SI units (REP 103).
  </description>
  <maintainer email="maintainers@tissue-force-ros.org">tissue_force_ros maintainers</maintainer>
  <license>Apache-2.0</license>
  <author>tissue_force_ros founding engineers</author>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>action_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
