from glob import glob

from setuptools import find_packages, setup

package_name = 'rrsa_hil'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['config/scenarios/*.yaml', 'config/foxglove_layout.json']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/scenarios', glob('rrsa_hil/config/scenarios/*.yaml')),
        ('share/' + package_name, ['rrsa_hil/config/foxglove_layout.json']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='RRSA HIL team',
    maintainer_email='lab@rrsa.invalid',
    description='In-process engine, scenarios, CLI (rrsa), recorder and studies of the RRSA HIL bench.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = rrsa_hil.nodes.recorder:main',
            'bag_player = rrsa_hil.nodes.bag_player:main',
            'live_view = rrsa_hil.nodes.live_view:main',
            'graph = rrsa_hil.nodes.composed:main',
            'rrsa = rrsa_hil.cli.main:main',
        ],
    },
)
