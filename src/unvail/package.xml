<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>unvail</name>
  <version>0.1.0</version>
  <description>
    UnVAIL command line, in-process runner, recorder node, bags, data sets, evaluation and
    report.
  </description>
  <maintainer email="unvail-ros@example.com">UnVAIL-ROS developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>unvail_model</exec_depend>
  <exec_depend>unvail_ros</exec_depend>
  <exec_depend>unvail_ue</exec_depend>
  <exec_depend>unvail_bs</exec_depend>
  <exec_depend>unvail_uav</exec_depend>
  <exec_depend>unvail_policy</exec_depend>
  <exec_depend>unvail_teleop</exec_depend>
  <!-- Run dependencies without a rosdep key, installed by pip from requirements.txt:
       rosbags, mcap, mcap-ros2-support, lz4 and backports.zstd (bag chunk decompression),
       foxglove-sdk (the live view, unvail.live). -->
  <!-- Optional, not a run dependency: ray, the pip extra of `unvail sweep` on the Ray backend
       (pip install ".[ray]", pinned in requirements-ray.txt). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
