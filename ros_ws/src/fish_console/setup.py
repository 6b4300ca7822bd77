import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'fish_console'
web = [f for f in glob('fish_console/web/**/*', recursive=True) if os.path.isfile(f)]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: [os.path.relpath(f, package_name) for f in web]},
    include_package_data=True,
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'README.md']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='fishrig developers',
    maintainer_email='dev@fishrig.org',
    description='The rig console: watch, set up and steer a run live in a browser.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'console_node = fish_console.console_node:main',
        ],
    },
)
