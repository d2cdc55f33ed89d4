<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>uav_harvest</name>
  <version>0.1.0</version>
  <description>
    Multi-UAV IoT data harvesting with learned decentralized Double-DQN policies: a world simulator,
    one policy node per UAV, a safety controller, a central learner and an MCAP recorder.
  </description>
  <maintainer email="uav-harvest@users.noreply.github.com">uav_harvest developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every module uav_harvest imports at run time, by its rosdep key (test/test_package_manifest.py checks
       the imports against this list). `rosdep install` installs these. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>domain_coordinator</exec_depend>
  <exec_depend>uav_harvest_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-tensorboard-pip</exec_depend>
  <exec_depend>python3-pymavlink-pip</exec_depend>
  <exec_depend>python3-websockets</exec_depend>
  <!-- No rosdep key exists for onnx, safetensors, mcap, mcap-ros2-support, pettingzoo and foxglove-sdk (the
       foxglove Python module): requirements/ros-system.txt pip-installs them into the workspace's venv
       (docs/install.md), and so pins torch==2.13.0 over the system's python3-torch. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
