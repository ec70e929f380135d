from glob import glob

from setuptools import find_packages, setup

package_name = 'dmdsm_driver'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
        ('share/' + package_name + '/scenes', glob('scenes/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dmdsm maintainers',
    maintainer_email='maintainers@dmdsm.dev',
    description='DMDSM sensor driver: serial wire protocol, pyserial driver node, physics-grounded sensor simulator and virtual serial device, rosbag2 MCAP recorder and player.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'driver_node = dmdsm_driver.driver_node:main',
            'virtual_device = dmdsm_driver.virtual_device:main',
            'recorder_node = dmdsm_driver.recorder_node:main',
            'player_node = dmdsm_driver.player_node:main',
        ],
    },
)
