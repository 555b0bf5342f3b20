<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tissue_force_ros</name>
  <version>0.1.0</version>
  <description>
    Physically grounded tool-tissue insertion forces for ROS 2 (three-phase fracture model and a
    layered cohesive-derived profile), identification from MCAP bags, and discrepancy diagnosis.
  </description>
  <maintainer email="maintainers@tissue-force-ros.org">tissue_force_ros maintainers</maintainer>
  <license>Apache-2.0</license>
  <author>tissue_force_ros founding engineers</author>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>tissue_force_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- MCAP bags: the rosdep key mcap-ros2-support (pip) brings the mcap package with it.
       zstandard and lz4 (the Python packages; MCAP chunk compression) have no rosdep key in
       ros/rosdistro (rosdep/python.yaml, checked 2026-12 at 8468e88; the key `lz4` is the C
       library and tool): pip installs them from setup.py's install_requires. -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- tissue-force batch runs on Dask distributed (the PyPI packages dask and distributed):
       pip installs them from setup.py's install_requires; no rosdep key for them was checked,
       so none is listed here. -->
  <!-- tissue-force monitor (option foxglove) serves live topics with the PyPI package
       foxglove-sdk: pip installs it from setup.py's install_requires; no rosdep key for it
       was checked, so none is listed here. -->
  <!-- launch/*.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-jsonschema</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
