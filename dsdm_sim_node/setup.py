import glob

from setuptools import find_packages, setup

package_name = 'dsdm_sim_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # Scenario files live once, in the repository's top-level config/ (symlinked here).
        ('share/' + package_name + '/config/scenarios', sorted(glob.glob('config/scenarios/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='DSDM ROS 2 team',
    maintainer_email='dsdm@example.com',
    description='DSDM simulated plant, sim node and experiment runner.',
    license='BSD-3-Clause',
    entry_points={
        'console_scripts': [
            'node = dsdm_sim_node.sim_node:main',
            'spec_table = dsdm_sim_node.spec_table:main',
            'commander = dsdm_sim_node.commander_node:main',
            'experiment = dsdm_sim_node.experiment:main',
            'import_log = dsdm_sim_node.import_log:main',
            'validate = dsdm_sim_node.validate:main',
            'identify = dsdm_sim_node.identify:main',
            'crossvalidate = dsdm_sim_node.crossvalidate:main',
            'sensitivity = dsdm_sim_node.sensitivity:main',
        ],
    },
)
