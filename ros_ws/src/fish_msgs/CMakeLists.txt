cmake_minimum_required(VERSION 3.8)
project(fish_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AgentStep.msg"
  "msg/LockstepDone.msg"
  "msg/VirtualMotion.msg"
  "srv/SetMode.srv"
  DEPENDENCIES std_msgs
)

# A small pub/echo tool for the project's messages, for machines without ros2cli.
install(PROGRAMS scripts/msg_tool DESTINATION lib/${PROJECT_NAME})

ament_export_dependencies(rosidl_default_runtime)
ament_package()
