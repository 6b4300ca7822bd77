from setuptools import find_packages, setup

package_name = 'fish_tracker'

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
    description='Real-fish tracker: camera image -> real-school centroid in viewport coordinates '
                '(paper section 5.1).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'tracker_node = fish_tracker.tracker_node:main',
        ],
    },
)
