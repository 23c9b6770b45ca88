<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fe_strategy_ros</name>
  <version>0.1.0</version>
  <description>Formula E race-strategy optimisation (ECMS, dynamic programming) with ROS 2 nodes: plant simulator, strategists, MCAP recorder.</description>
  <maintainer email="team@fe-strategy.dev">FE Strategy Team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>fe_strategy_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
