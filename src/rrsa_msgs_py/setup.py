from setuptools import find_packages, setup

package_name = 'rrsa_msgs_py'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['scenarios/*.yaml', 'data/*.csv']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='RRSA HIL team',
    maintainer_email='lab@rrsa.invalid',
    description='Interface contract of the RRSA HIL graph: topics, message types, QoS and conversions (standard messages only).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [],
    },
)
