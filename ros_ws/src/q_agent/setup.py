from setuptools import find_packages, setup

package_name = 'q_agent'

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
    description='Q-learning agent node of the paper: state, reward, epsilon-greedy Q-learning, '
                'baseline policies, checkpoints (on the fish_core model).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'agent_node = q_agent.agent_node:main',
        ],
    },
)
