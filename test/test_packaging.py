"""The ROS way: colcon builds the package, and package.xml declares what the code imports."""

import ast
import os
import pathlib
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent

# Python import -> the package.xml key that provides it (standard library omitted).
IMPORT_TO_KEY = {
    'rclpy': 'rclpy', 'rcl_interfaces': 'rcl_interfaces', 'geometry_msgs': 'geometry_msgs',
    'nav_msgs': 'nav_msgs', 'sensor_msgs': 'sensor_msgs', 'diagnostic_msgs': 'diagnostic_msgs',
    'std_srvs': 'std_srvs', 'tf2_msgs': 'tf2_msgs', 'serial': 'python3-serial',
    'ament_index_python': 'ament_index_python', 'launch': 'launch', 'launch_ros': 'launch_ros',
    'matplotlib': 'python3-matplotlib', 'psutil': 'python3-psutil',
}
PIP_ONLY = {'rosbags', 'mcap', 'mcap_ros2'}  # PyPI only (bag tools and their tests)


def imported_modules():
    names = set()
    for path in list((REPO / 'ros2_mecbot').glob('*.py')) + list((REPO / 'launch').glob('*.py')):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split('.')[0])
    return names


def test_package_xml_declares_every_ros_import():
    declared = {e.text for e in ElementTree.parse(REPO / 'package.xml').getroot()
                if e.tag in ('exec_depend', 'depend')}
    third_party = {n for n in imported_modules()
                   if n not in sys.stdlib_module_names and n != 'ros2_mecbot'}
    unknown = third_party - set(IMPORT_TO_KEY) - PIP_ONLY
    assert not unknown, 'imports with no package.xml mapping: %s' % sorted(unknown)
    missing = {IMPORT_TO_KEY[n] for n in third_party if n in IMPORT_TO_KEY} - declared
    assert not missing, 'package.xml lacks exec_depend for: %s' % sorted(missing)


@pytest.mark.skipif(shutil.which('colcon') is None, reason='colcon not installed')
def test_colcon_build_installs_the_ros_layout(tmp_path):
    (tmp_path / 'src').mkdir()
    (tmp_path / 'src' / 'mecbot').symlink_to(REPO)
    result = subprocess.run(['colcon', 'build', '--packages-select', 'mecbot'],
                            cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    prefix = tmp_path / 'install' / 'mecbot'
    for name in ('driver', 'teleop', 'record', 'plot'):  # ros2 run mecbot <name>
        assert os.access(prefix / 'lib' / 'mecbot' / name, os.X_OK), name
    share = prefix / 'share' / 'mecbot'
    assert (share / 'package.xml').exists()
    assert (share / 'launch' / 'driver.launch.py').exists()
    assert (share / 'config' / 'driver.yaml').exists()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'mecbot').exists()
    # What the launch file does to find its parameters, against the installed prefix.
    env = dict(os.environ, AMENT_PREFIX_PATH='%s:%s' % (prefix, sys.prefix))
    probe = ('from ament_index_python.packages import get_package_share_directory as g;'
             'print(g("mecbot"))')
    found = subprocess.run([sys.executable, '-c', probe], env=env, capture_output=True,
                           text=True, check=True).stdout.strip()
    assert pathlib.Path(found) == share
