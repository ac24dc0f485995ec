from setuptools import find_packages, setup

package_name = 'hexapole_camera'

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
    description='Hexapole camera: image sources (OpenCV camera or stream, video file, TIFF stack, GenICam) publishing the tracker\'s images.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'camera = hexapole_camera.camera_node:main',
        ],
    },
)
