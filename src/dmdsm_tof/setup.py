from glob import glob

from setuptools import find_packages, setup

package_name = 'dmdsm_tof'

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
    description='Time-of-flight estimation for the OA and US echoes of a DMDSM pulse (paper eq. 1-3) and per-modality surface points with covariance (eq. 2, 4).',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'tof_node = dmdsm_tof.tof_node:main',
        ],
    },
)
