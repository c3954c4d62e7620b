"""setuptools script for the ament_python package space_stable_ins.

Works both under colcon (ROS 2 Jazzy, see setup.cfg) and with plain
`pip install .` / `pip install -e .` in a venv. Exact version pins live only
in requirements.txt; install_requires lists names only.
"""
from glob import glob

from setuptools import find_packages, setup

package_name = 'space_stable_ins'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'bench.*']),
    data_files=[
        ('share/ament_index/resource_index/packages',
            ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/msg_defs', glob('msg_defs/*.msg')),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
    ],
    install_requires=[
        'numpy',
        'scipy',
        'numba',
        'pyyaml',
        'threadpoolctl',
        'rosbags',
        'ruamel.yaml.clib',
        'apsw',
        'mcap',
        'matplotlib',
        'dask',
        'distributed',
        'pyarrow',
        'h5py',
    ],
    python_requires='>=3.10',
    zip_safe=False,
    maintainer='space_stable_ins maintainers',
    maintainer_email='maintainers@example.org',
    description=('Simulator of a K-Rb-21Ne comagnetometer space-stable INS, '
                 'after Cai et al., Sensors 2018, 18, 670'),
    license='Apache-2.0',
    entry_points={
        'pytest11': ['ssins = space_stable_ins.pytest_plugin'],
        'console_scripts': [
            'ssins = space_stable_ins.cli:main',
            'sensor_simulator = space_stable_ins.nodes.entry:sensor_simulator',
            'gimbal_controller = space_stable_ins.nodes.entry:gimbal_controller',
            'mechanization = space_stable_ins.nodes.entry:mechanization',
            'error_monitor = space_stable_ins.nodes.entry:error_monitor',
            'bag_recorder = space_stable_ins.nodes.entry:bag_recorder',
            'bag_replay = space_stable_ins.nodes.entry:bag_replay',
            'bag_play = space_stable_ins.nodes.entry:bag_play',
        ],
    },
)
