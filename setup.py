import sys
from glob import glob

from setuptools import find_packages, setup

package_name = 'tsic_ros'
executables = ['controller', 'plant', 'recorder', 'analyze', 'experiment', 'demo', 'bench',
               'move', 'rig', 'calibrate', 'flood']
# colcon builds a ROS workspace with `setup.py install` or `setup.py develop`, and
# setup.cfg puts the scripts in lib/tsic_ros, where `ros2 run tsic_ros NAME` looks: there
# they keep the ROS names. pip (a wheel, editable or not: `make setup`) puts them on the
# environment's PATH, where a bare `plant` would say nothing: there they are `tsic-NAME`.
ros_layout = any(command in sys.argv[1:] for command in ('install', 'develop'))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/hw', glob('hw/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='tsic_ros engineers',
    maintainer_email='tsic@example.com',
    description='Torque-sensorless impedance control of one joint over SocketCAN.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            f'{name if ros_layout else "tsic-" + name} = tsic_ros.cli:{name}'
            for name in executables
        ],
    },
)
