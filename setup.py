"""Build script of the ament_python package coman_valve_ros (colcon, ``ros2 run``, or pip)."""
from glob import glob
import os

from setuptools import Extension, find_packages, setup

PACKAGE = 'coman_valve_ros'

# One console script per executable; `ros2 run coman_valve_ros <name>` finds them in
# lib/coman_valve_ros/ (setup.cfg), pip puts them on the venv PATH.
EXECUTABLES = {
    'sim_node': 'coman_valve_ros.nodes.sim_node:main',
    'perception_node': 'coman_valve_ros.nodes.perception_node:main',
    'walking_node': 'coman_valve_ros.nodes.walking_node:main',
    'manipulation_node': 'coman_valve_ros.nodes.manipulation_node:main',
    'impedance_planner_node': 'coman_valve_ros.nodes.impedance_planner_node:main',
    'control_container': 'coman_valve_ros.nodes.control_container:main',
    'recorder_node': 'coman_valve_ros.nodes.recorder_node:main',
    'robot_state_node': 'coman_valve_ros.nodes.robot_state_node:main',
    'markers_node': 'coman_valve_ros.nodes.markers_node:main',
    'console_node': 'coman_valve_ros.nodes.console_node:main',
    'bag_replay': 'coman_valve_ros.tools.bag_replay:main',
    'bag_plot': 'coman_valve_ros.tools.bag_plot:main',
    'bag_tf': 'coman_valve_ros.tools.bag_tf:main',
    'coman-valve': 'coman_valve_ros.tools.cli:main',
}


# The numeric core of the impedance planner's cycle and its sensing, and of the manipulation CLIK step (plain C,
# loaded with ctypes by core/cycle_kernel.py). Optional: without a C compiler the build goes on and both use their
# numpy paths (same results, two to ten times the time).
CYCLE_KERNEL = Extension(
    PACKAGE + '.core._cycle_kernel',
    sources=[PACKAGE + '/core/' + f for f in ('_cycle_kernel.c', '_clik_kernel.c', '_sense_kernel.c')],
    depends=[PACKAGE + '/core/_chain.h'],
    extra_compile_args=['-O2', '-std=c99'], libraries=['m'], optional=True)


def tree(source: str, target: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing every file below ``source`` into ``target`` (keeping sub-folders)."""
    entries = []
    for folder, _dirs, files in os.walk(source):
        if files:
            rel = os.path.relpath(folder, source)
            entries.append((os.path.normpath(os.path.join(target, rel)),
                            [os.path.join(folder, f) for f in sorted(files)]))
    return entries


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    ext_modules=[CYCLE_KERNEL],
    package_data={'coman_valve_ros.console': ['static/*']},   # the web console's page, script and style
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml'))),
        *tree('sim', 'share/' + PACKAGE + '/sim'),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='coman_valve_ros developers',
    maintainer_email='dev@coman-valve.invalid',
    description='Compliant dual-arm valve turning for a COMAN-like humanoid, ROS 2 Jazzy.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={'console_scripts': [f'{name} = {target}' for name, target in EXECUTABLES.items()]},
)
