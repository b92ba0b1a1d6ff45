<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cd_control</name>
  <version>0.1.0</version>
  <description>
    Robust cross-directional (CD) control of sheet and film processes: a paper-machine
    simulator, the SVD/IMC robust design with mu-analysis, and the SVD controller node.
  </description>
  <maintainer email="maintainers@cd-control.invalid">cd_control maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <!-- No rosdep key exists for python-control, slycot, rosbags or the QP solvers daqp, osqp
       and proxsuite (rosdistro's rosdep/python.yaml has none): they come from pip, see
       docs/deployment.md (pip install control==0.10.2 slycot==0.7.1 rosbags==0.11.9
       daqp==0.11.0 osqp==1.1.3 proxsuite==0.8.0). The nodes that need a QP solver check at
       start that it is installed (cd_core.qp.require_qp_solvers). -->

  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- The tests' independent MCAP reader, mcap==1.6.0, is pip-only as well. -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
