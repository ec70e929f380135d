from glob import glob

from setuptools import find_packages, setup

package_name = 'dmdsm_fusion'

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
    description='Maximum-likelihood fusion of OA and US surface points (paper eq. 5-6) and Gaussian-process implicit-surface contour with a thin-plate kernel.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'fusion_node = dmdsm_fusion.fusion_node:main',
        ],
    },
)
