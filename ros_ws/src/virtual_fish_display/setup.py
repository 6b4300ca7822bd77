from setuptools import find_packages, setup

package_name = 'virtual_fish_display'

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
    description='Virtual fish display: agent action -> virtual-fish motion (first-order lag), '
                'rendered to a window or /display/image.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'display_node = virtual_fish_display.display_node:main',
        ],
    },
)
