"""Build script of the cd_control ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = 'cd_control'

# Executables are added here only once they really work (README, 'Executables').
CONSOLE_SCRIPTS = [
    'plant_sim = cd_plant_sim.node:main',
    'design = cd_design.node:main',
    'svd_controller = cd_control.nodes.svd_controller:main',
    'mpc_controller = cd_control.nodes.mpc_controller:main',
    'bringup = cd_control.launch.bringup:main',
    'demo = cd_control.launch.demo:main',
    'record = cd_control.nodes.record:main',
    'analyze = cd_control.launch.analyze:main',
    'cd_monitor = cd_control.nodes.cd_monitor:main',
    'bump_test = cd_control.nodes.bump_test:main',
    'identify = cd_control.launch.identify:main',
    'predict = cd_control.launch.predict:main',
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
