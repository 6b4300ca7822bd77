from setuptools import find_packages, setup

package_name = 'fish_node'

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
    description="fishrig's node skeleton: declarative parameter tables, start-up checks, "
                'one main() for every node.',
    license='Apache-2.0',
)
