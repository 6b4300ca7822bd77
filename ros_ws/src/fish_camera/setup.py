from setuptools import find_packages, setup

package_name = 'fish_camera'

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
    description='Camera node: V4L2/UVC device, video file or image folder -> sensor_msgs/Image on '
                '/camera/image_raw.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'camera_node = fish_camera.camera_node:main',
        ],
    },
)
