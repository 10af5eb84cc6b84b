# The robot description as a ROS 2 package (package.xml): installs urdf/ and meshes/ where
# package://demolition_robot_description/ resolves.
cmake_minimum_required(VERSION 3.8)
project(demolition_robot_description NONE)
find_package(ament_cmake REQUIRED)
install(DIRECTORY urdf meshes DESTINATION share/${PROJECT_NAME})
ament_package()
