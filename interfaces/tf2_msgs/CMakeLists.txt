cmake_minimum_required(VERSION 3.16)
project(tf2_msgs NONE)

# Only tf2_msgs/msg/TFMessage, with the upstream definition (same fields, so the same type
# hash): what /tf and /tf_static carry. Built by the Makefile only where no ROS install
# provides tf2_msgs (README.md).
enable_language(C CXX)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

include("${CMAKE_CURRENT_SOURCE_DIR}/../creps_ros_interfaces/cmake/drop_missing_include_dirs.cmake")
drop_missing_include_dirs()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
