cmake_minimum_required(VERSION 3.16)
project(creps_ros_interfaces NONE)

# Only the C and C++ type support libraries are compiled; no C++ code of our own.
enable_language(C CXX)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

set(interfaces
  "msg/PolicyCandidate.msg"
  "msg/Margin.msg"
  "msg/ConstraintValue.msg"
  "msg/GateVerdict.msg"
  "msg/Certificate.msg"
  "msg/CertificateEvent.msg"
  "msg/ActivePolicy.msg"
  "msg/UnsafeEvent.msg"
  "msg/EpisodeRecord.msg"
  "msg/ControllerState.msg"
  "msg/UpperPolicy.msg"
  "msg/LearnerProgress.msg"
  "srv/RequestPolicy.srv"
  "srv/Update.srv"
  "srv/ResetRobot.srv"
  "action/EvaluateCandidate.action"
  "action/LearnInSim.action"
  "action/RunEpisode.action"
)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${interfaces}
  DEPENDENCIES builtin_interfaces std_msgs
)

include("${CMAKE_CURRENT_SOURCE_DIR}/cmake/drop_missing_include_dirs.cmake")
drop_missing_include_dirs()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
