from setuptools import find_packages, setup

package_name = 'fish_vision'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'README.md', 'data/fish_sprite.png']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='fishrig developers',
    maintainer_email='dev@fishrig.org',
    description="fishrig's vision library (never imports rclpy): background model, colour classifier "
                'and LUT, tracker pipeline, frame sources, renderer and sprite, ArUco markers, '
                'simulated camera view.',
    license='Apache-2.0',
)
