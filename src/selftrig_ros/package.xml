<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>selftrig_ros</name>
  <version>0.1.0</version>
  <description>Optimal self-triggered feedback for a unicycle robot (Tolic, Fierro, Ferrari) by approximate dynamic programming, with a particle filter for intermittent noisy measurements.</description>
  <maintainer email="maintainers@users.noreply.example">selftrig_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key below is a ROS package or a key in ros/rosdistro rosdep/python.yaml that resolves
       on Ubuntu noble (Jazzy) and Debian bookworm; evidence per key in docs/dependencies.md. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- launch/selftrig.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- python3-pytorch-pip: the rosdistro key that replaces python-pytorch-pip (EOL 2025-04-30).
       rosdep installs it with pip (packages torch, torchvision; unpinned). -->
  <exec_depend>python3-pytorch-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-filterpy-pip</test_depend>

  <!-- pip only, no rosdep key in ros/rosdistro (not declared above):
         rosbags             recorder node (bag writer, selftrig_ros.bagio)
         mcap                bag reader: selftrig report, streams.check_streams, tests
         mcap-ros2-support   bag reader (mcap_ros2.decoder): same users as mcap
       They come from requirements.txt (`make setup`, which also pins torch and filterpy);
       rosdep install does not provide them. -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
