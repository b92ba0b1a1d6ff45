"""Build script of the cd_control ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = 'cd_control'

# Executables are added here only once they really work (see README, 'Executables').
CONSOLE_SCRIPTS = [
    'plant_sim = cd_plant_sim.node:main',
    'design = cd_design.node:main',
    'svd_controller = cd_control.controller_node:main',
    'mpc_controller = cd_control.mpc_node:main',
    'bringup = cd_control.bringup:main',
    'demo = cd_control.demo:main',
    'record = cd_control.record_node:main',
    'analyze = cd_control.analyze:main',
    'cd_monitor = cd_control.monitor_node:main',
    'bump_test = cd_control.bump_test_node:main',
    'identify = cd_control.identify_cli:main',
    'predict = cd_control.predict:main',
    'beam_svd_controller = cd_control.beam_controller_node:main',
]

setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    packages=find_packages(include=['cd_core', 'cd_core.*', 'cd_plant_sim', 'cd_plant_sim.*',
                                    'cd_design', 'cd_design.*',
                                    'cd_identify', 'cd_identify.*',
                                    'cd_control', 'cd_control.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml']),
        ('share/' + PACKAGE_NAME + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE_NAME + '/config/models', glob('config/models/*.yaml')),
        ('share/' + PACKAGE_NAME + '/config/scenarios', glob('config/scenarios/*.yaml')),
        ('share/' + PACKAGE_NAME + '/config/plotjuggler', glob('config/plotjuggler/*.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='cd_control maintainers',
    maintainer_email='maintainers@cd-control.invalid',
    description='Robust cross-directional control of sheet and film processes on ROS 2.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
