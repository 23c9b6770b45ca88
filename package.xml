<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fe_strategy_ros</name>
  <version>0.1.0</version>
  <description>Formula E race-strategy optimisation (ECMS, dynamic programming) with ROS 2 nodes: plant simulator, strategists, MCAP recorder.</description>
  <maintainer email="team@fe-strategy.dev">FE Strategy Team</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 (rosdep keys = package names) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>fe_strategy_msgs</exec_depend>

  <!-- Python libraries (rosdep keys of rosdistro's python.yaml) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- mcap, mcap-ros2-support, foxglove-sdk and websockets (the live relay) have no rosdep key
       (rosdistro rosdep/python.yaml): they come
       from pip, through setup.py install_requires / tools/requirements.txt. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
