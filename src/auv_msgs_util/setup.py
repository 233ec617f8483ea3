from setuptools import find_packages, setup

package_name = 'auv_msgs_util'

setup(
    name=package_name,
    version='0.3.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='AUV sonar servo maintainers',
    maintainer_email='maintainers@auv-sonar-servo.invalid',
    description='Generic ROS 2 plumbing, rosbag2-compatible MCAP recording, playback and repair.',
    license='Apache-2.0',
    entry_points={
        # entry: an interrupt while the modules import ends with one line (auv_msgs_util.entry)
        'console_scripts': [
            'record = auv_msgs_util.entry:record',
            'play = auv_msgs_util.entry:play',
            'foxglove_bridge = auv_msgs_util.entry:foxglove_bridge',
        ],
    },
)
