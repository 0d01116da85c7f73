from setuptools import find_packages, setup

package_name = 'rrsa_bench_sim'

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
    description='Simulated hydraulic bench, RRSA electric model and power monitor of the RRSA HIL bench.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'bench_plant = rrsa_bench_sim.bench_plant_node:main',
            'bench_io = rrsa_bench_sim.bench_io_node:main',
            'power_monitor = rrsa_bench_sim.power_monitor_node:main',
        ],
    },
)
