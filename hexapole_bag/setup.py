from setuptools import find_packages, setup

package_name = 'hexapole_bag'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        # ament index marker, so that ROS tools find the package
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='hexapole developers',
    maintainer_email='dev@hexapole.org',
    description='Hexapole bags: rosbag2 (MCAP) recorder and player without ros2cli, bag reading and recovery.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'record = hexapole_bag.recorder_node:main',
            'play = hexapole_bag.player_node:main',
        ],
    },
)
