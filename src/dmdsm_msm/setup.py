from glob import glob

from setuptools import find_packages, setup

package_name = 'dmdsm_msm'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
        ('share/' + package_name + '/training_scenes', glob('training_scenes/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dmdsm maintainers',
    maintainer_email='maintainers@dmdsm.dev',
    description='Material and structure mapping: BOSS classification of pulses, local noise filtering (paper eq. 7-8) and medium boundary search with PAM and SVM (eq. 9-13).',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'msm_node = dmdsm_msm.msm_node:main',
            'train_models = dmdsm_msm.train:main',
        ],
    },
)
