"""ament_python setup for ipid_controller (works with colcon and with plain pip)."""
from glob import glob
import os

from setuptools import find_packages, setup
from setuptools.command.install_scripts import install_scripts

package_name = 'ipid_controller'
# pip's console-script body: the function imported directly
PLAIN_SCRIPT = """# -*- coding: utf-8 -*-
import re
import sys
from {module} import {function}
if __name__ == '__main__':
    sys.argv[0] = re.sub(r'(-script\\.pyw|\\.exe)?$', '', sys.argv[0])
    sys.exit({function}())
"""


class InstallScripts(install_scripts):
    """
    Write the console scripts as pip writes them, for ``setup.py install`` (colcon's build).

    setuptools' own scripts find their function through ``importlib.metadata`` (a search of
    every path entry for the distribution, then its entry points): about 25 ms of CPU at every
    start of an executable here, a tenth of ``ipid_offline``'s start-up. The shebang stays
    setuptools'.
    """

    def write_script(self, script_name, contents, mode='t', *ignored):
        """Write one script; an entry-point script of this package with pip's body."""
        targets = dict(
            (part.strip() for part in entry.split('='))
            for entry in self.distribution.entry_points.get('console_scripts', ()))
        target = targets.get(script_name)
        if target is not None and 'EASY-INSTALL-ENTRY-SCRIPT' in contents:
            module, function = target.split(':')
            contents = (contents.split('\n', 1)[0] + '\n'
                        + PLAIN_SCRIPT.format(module=module, function=function))
        super().write_script(script_name, contents, mode, *ignored)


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
    cmdclass={'install_scripts': InstallScripts},
)
