from setuptools import find_packages, setup

package_name = 'fish_foxglove'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'README.md']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='fishrig developers',
    maintainer_email='dev@fishrig.org',
    description='Foxglove WebSocket server for the live graph: every topic, ROS 2 schemas, CDR payloads.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'foxglove_node = fish_foxglove.foxglove_node:main',
        ],
    },
)
