from setuptools import find_packages, setup

package_name = 'fish_sim'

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
    description='Simulated school (paper section 4.1): publishes /school/centroid (and /clock) '
                'in place of camera and tracker.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_node = fish_sim.sim_node:main',
        ],
    },
)
