from glob import glob

from setuptools import find_packages, setup

package_name = 'auv_plant_sim'

setup(
    name=package_name,
    version='0.3.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/config/scenarios', glob('config/scenarios/*.yaml')),
        # ros2 launch auv_plant_sim sim.launch.py (generated: tools/launch_files.py)
        ('share/' + package_name + '/launch', ['launch/sim.launch.py']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='AUV sonar servo maintainers',
    maintainer_email='maintainers@auv-sonar-servo.invalid',
    description='Simulation and tools: AUV surge dynamics, sonar model, plant node, closed-loop '
                'simulation, the auv-servo command, sweeps, paper reproduction, bag analysis.',
    license='Apache-2.0',
    entry_points={
        # entry: an interrupt while the modules import ends with one line (auv_msgs_util.entry)
        'console_scripts': [
            'plant_sim = auv_plant_sim.entry:plant_sim',
            'auv-servo = auv_plant_sim.entry:auv_servo',
        ],
    },
)
