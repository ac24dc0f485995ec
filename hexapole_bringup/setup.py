from setuptools import find_packages, setup

package_name = 'hexapole_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        # ament index marker, so that ROS tools find the package
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', ['config/graph.yaml']),  # graph.graph_params_file() finds it
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='hexapole developers',
    maintainer_email='dev@hexapole.org',
    description='Hexapole bring-up: graph launcher, sessions, calibration runs, trap-and-move, operator tools, paper experiments, benchmarks.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'run-graph = hexapole_bringup.graph:main',
            'run-sim = hexapole_bringup.trap_and_move:main',
            'send-setpoint = hexapole_bringup.setpoint_publisher:main',
            'send-trajectory = hexapole_bringup.trajectory_publisher:main',
            'set-param = hexapole_bringup.parameter_client:main',
            'watch = hexapole_bringup.loop_monitor:main',
            'calibrate-z = hexapole_bringup.calibrate_z:main',
            'track-stack = hexapole_bringup.offline_tools:track_stack_main',
            'reproduce-paper = hexapole_bringup.reproduce:main',
            'benchmark-tracker = hexapole_bringup.benchmark_tracker:main',
            'benchmark-loop = hexapole_bringup.benchmark_loop:main',
            'benchmark-recorder = hexapole_bringup.benchmark_recorder:main',
            'benchmark-lost-frames = hexapole_bringup.benchmark_lost_frames:main',
        ],
    },
)
