from glob import glob

from setuptools import find_packages, setup

package_name = 'dmdsm_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dmdsm maintainers',
    maintainer_email='maintainers@dmdsm.dev',
    description='The dmdsm command line (simulate, process, run, record, play, train, plot), the offline pipeline and the live graph runner with default parameter files.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'dmdsm = dmdsm_bringup.cli:main',
            'stages = dmdsm_bringup.stages:main',
        ],
    },
)
