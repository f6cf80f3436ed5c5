# tf2_msgs as released in ROS 2 Jazzy (ros2/geometry2), built here because no wheel carries it.
# The same definitions give the same type names and type hashes, so it interoperates with real tf2.
cmake_minimum_required(VERSION 3.5)
project(tf2_msgs)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  "srv/FrameGraph.srv"
  DEPENDENCIES builtin_interfaces geometry_msgs
)
ament_package()
