from glob import glob

from setuptools import find_packages, setup

package_name = 'tsic_ros'
executables = ['controller', 'plant', 'recorder', 'analyze', 'experiment', 'demo', 'bench']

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
            # `ros2 run tsic_ros NAME` finds NAME in lib/tsic_ros; `tsic-NAME` is the same
            # command in a plain Python environment.
            *[f'{name} = tsic_ros.cli:{name}' for name in executables],
            *[f'tsic-{name} = tsic_ros.cli:{name}' for name in executables],
        ],
    },
)
