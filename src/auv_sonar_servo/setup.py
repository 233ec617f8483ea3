from setuptools import find_packages, setup

package_name = 'auv_sonar_servo'

setup(
    name=package_name,
    version='0.3.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # the two nodes' parameter files (ros2 run ... --params-file); the scenarios are the
        # simulation's and install with the simulation package
        ('share/' + package_name + '/config',
         ['config/range_estimator.yaml', 'config/sliding_mode_controller.yaml']),
        # ros2 launch auv_sonar_servo servo.launch.py (generated: tools/launch_files.py)
        ('share/' + package_name + '/launch', ['launch/servo.launch.py']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='AUV sonar servo maintainers',
    maintainer_email='maintainers@auv-sonar-servo.invalid',
    description='Onboard: gated Kalman range estimator and sliding-mode controller, cores, nodes.',
    license='Apache-2.0',
    entry_points={
        # entry: an interrupt while the modules import ends with one line (auv_msgs_util.entry)
        'console_scripts': [
            'range_estimator = auv_sonar_servo.entry:range_estimator',
            'sliding_mode_controller = auv_sonar_servo.entry:sliding_mode_controller',
        ],
    },
)
