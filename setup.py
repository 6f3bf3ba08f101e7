from glob import glob

from setuptools import find_packages, setup

package_name = 'sprayer_control'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=['sprayer_control*', 'sprayer_sim*', 'msg_defs*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    # The ROS 2 runtime (rclpy, messages) comes from ROS or from requirements-ros.txt,
    # never from here: PyPI wheels would shadow an apt-installed ROS.
    install_requires=['setuptools', 'numpy', 'scipy', 'daqp', 'control', 'pyyaml', 'matplotlib',
                      'tqdm'],
    zip_safe=True,
    maintainer='Sprayer control maintainers',
    maintainer_email='maintainers@users.noreply.sprayercontrol.example',
    description='Flow (constrained GPC) and boom-height control for agricultural sprayers.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'flow_controller = sprayer_control.flow_controller_node:main',
            'flow_plant = sprayer_sim.flow_plant_node:main',
            'sim_clock = sprayer_sim.sim_clock_node:main',
            'sprayer-gpc-design = sprayer_control.gpc_design_cli:main',
            'sprayer-flow-demo = sprayer_sim.flow_demo:main',
            'boom_controller = sprayer_control.boom_controller_node:main',
            'boom_plant = sprayer_sim.boom_plant_node:main',
            'ultrasonic_sensor = sprayer_sim.ultrasonic_node:main',
            'sprayer-boom-analyze = sprayer_control.boom_cli:analyze_main',
            'sprayer-tune-boom = sprayer_control.boom_cli:tune_main',
            'sprayer-boom-demo = sprayer_sim.boom_demo:main',
        ],
    },
)
