from setuptools import find_packages, setup

package_name = 'hexapole_control'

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
    description='Hexapole control: force model, inverse model and current allocation, controllers and their nodes.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'controller = hexapole_control.controller_node:main',
            'coil_output = hexapole_control.coil_output_node:main',
        ],
    },
)
