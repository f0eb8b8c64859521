import glob

from setuptools import find_packages, setup

package_name = 'dsdm_driver'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # The parameter set lives once, in the repository's top-level config/ (symlinked here).
        ('share/' + package_name + '/config', sorted(glob.glob('config/*.yaml'))),
        # the Fast DDS profile of lockstep runs (dds_profile.py; README, "DDS tuning")
        ('share/' + package_name + '/config', ['config/fastdds_profile.xml']),
        # the ros2_control example (README, "ros2_control"): URDF/xacro and controllers
        ('share/' + package_name + '/config/ros2_control',
         sorted(glob.glob('config/ros2_control/*'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='DSDM ROS 2 team',
    maintainer_email='dsdm@example.com',
    description='DSDM actuator driver: model, shift controller, 1 kHz node, bag tools.',
    license='BSD-3-Clause',
    entry_points={
        'console_scripts': [
            'node = dsdm_driver.driver_node:main',
            'record = dsdm_driver.bag.record:main',
            'replay = dsdm_driver.bag.replay:main',
            'info = dsdm_driver.bag.info:main',
            'report = dsdm_driver.bag.report:main',
        ],
    },
)
