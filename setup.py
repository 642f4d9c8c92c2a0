"""ament_python setup for ipid_controller (works with colcon and with plain pip)."""
from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'ipid_controller'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'bench.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
    ],
    install_requires=['setuptools', 'numpy', 'pyyaml', 'matplotlib', 'mcap', 'mcap-ros2-support',
                      'rosbags'],
    zip_safe=True,
    maintainer='ipid_controller developers',
    maintainer_email='ipid-controller@example.org',
    description='i-PID model-free control of nonholonomic wheeled robots, with a unicycle '
                'simulator, offline reproduction and MCAP recording/replay.',
    license='BSD-3-Clause',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'ipid_offline = ipid_controller.offline:main',
            'ipid_tune = ipid_controller.tune:main',
            'ipid_controller = ipid_controller.controller_node:main',
            'sim_unicycle = sim_unicycle.sim_node:main',
            'ipid_run = ipid_controller.run:main',
            'ipid_bag = ipid_controller.bag.cli:main',
        ],
    },
)
