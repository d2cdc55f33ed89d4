cmake_minimum_required(VERSION 3.16)
project(uav_harvest_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/UavState.msg"
  "msg/DeviceState.msg"
  "msg/WorldState.msg"
  "msg/ActionRequest.msg"
  "msg/SafetyDecision.msg"
  "msg/SafetyDecisions.msg"
  "msg/Transition.msg"
  "msg/Scenario.msg"
  "msg/MissionDescription.msg"
  "msg/MissionMetrics.msg"
  "msg/PolicyWeights.msg"
  "msg/Observation.msg"
  "msg/DeviceReport.msg"
  "srv/StartMission.srv"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
