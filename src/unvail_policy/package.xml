<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>unvail_policy</name>
  <version>0.1.0</version>
  <description>
    UnVAIL scheduling policies: registry, behavioural-cloning network (torch), features and
    training.
  </description>
  <maintainer email="unvail-ros@example.com">UnVAIL-ROS developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>unvail_model</exec_depend>
  <!-- Run dependency without a rosdep key, installed by pip from requirements.txt:
       gymnasium (unvail_policy.env, the scenario as a Gymnasium environment). -->
  <!-- Optional, not a run dependency: stable-baselines3, the pip extra `rl` of the PPO
       baseline (requirements-rl.txt). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
