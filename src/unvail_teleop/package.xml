<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>unvail_teleop</name>
  <version>0.1.0</version>
  <description>
    UnVAIL teleop node: a terminal UI with which a person flies the UAV (policy human) and
    demonstrates the scheduling; it shows the queues, the ring and the expert's choice.
  </description>
  <maintainer email="unvail-ros@example.com">UnVAIL-ROS developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>unvail_model</exec_depend>
  <exec_depend>unvail_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
