"""ament_python build of aero_sysid (colcon build) and the pip route (pip install -e .)."""

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = 'aero_sysid'
# Shipped rosbag2 flights: each bag is a directory (metadata.yaml + storage file).
bag_files = [(f'share/{package_name}/bags/{bag.name}', sorted(glob(f'{bag}/*')))
             for bag in sorted(Path('bags').iterdir()) if bag.is_dir()]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.xml')),
        ('share/' + package_name + '/bags', glob('bags/*.json')),
    ] + bag_files,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='aero_sysid developers',
    maintainer_email='aero-sysid@example.com',
    description='Neural-network identification of aircraft aerodynamics with live derivatives',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'sampler = aero_sysid.nodes.sampler_node:main',
            'trainer = aero_sysid.nodes.trainer_node:main',
            'estimator = aero_sysid.nodes.estimator_node:main',
            'controller = aero_sysid.nodes.controller_node:main',
            'lateral_controller = aero_sysid.nodes.lateral_controller_node:main',
            'aero-sysid = aero_sysid.cli:main',
        ],
    },
)
