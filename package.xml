<?xml version="1.0"?>
<!-- The robot description as a ROS 2 package, so that ROS tools (RViz, robot_state_publisher)
     resolve the URDFs' package://demolition_robot_description/meshes/... URIs: put this
     repository in a colcon workspace's src/ and build it with colcon (select the package
     demolition_robot_description). urdf/ and meshes/ are written by `python -m
     console.description`; the console itself is the Python project in pyproject.toml. -->
<package format="3">
  <name>demolition_robot_description</name>
  <version>0.1.0</version>
  <description>URDF and meshes of the demolition robot and its attachments (the paper's model)</description>
  <maintainer email="console@example.invalid">demolition console</maintainer>
  <license>Proprietary</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <exec_depend>urdf</exec_depend>
  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
