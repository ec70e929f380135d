from glob import glob

from setuptools import find_packages, setup

package_name = 'dmdsm_common'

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
    description='Shared plumbing of the dmdsm graph: PointCloud2 to numpy structured arrays, QoS profiles, diagnostics counters, parameter descriptors and the multi-process test harness.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [

        ],
    },
)
