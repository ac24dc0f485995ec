from setuptools import find_packages, setup

package_name = 'hexapole_common'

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
    description='Hexapole common: ROS conventions, node runner, diagnostics, parameter files, lock-step holds, image formats and messages, sensor geometry.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
    },
)
