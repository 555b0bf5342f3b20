cmake_minimum_required(VERSION 3.8)
project(tissue_force_msgs)

# Interface package of tissue_force_ros. Built into the project's venv from the PyPI ROS wheels
# by tools/build_msgs.sh (see docs/build.md); builds unchanged in a colcon workspace too.

if(CMAKE_COMPILER_IS_GNUCXX OR CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  add_compile_options(-Wall -Wextra -Wpedantic)
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(action_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Phase.msg"
  "msg/Event.msg"
  "msg/Finding.msg"
  "msg/Mismatch.msg"
  "srv/SetPreset.srv"
  "action/Identify.action"
  "action/Diagnose.action"
  DEPENDENCIES action_msgs builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
