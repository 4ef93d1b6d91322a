"""ament_python set-up of hev_ems (colcon on a Jazzy install, or pip in a venv)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'hev_ems'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'bench.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml', 'README.md']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/bags', glob('bags/*.mcap') + glob('bags/*.md')),
    ],
    install_requires=[
        'setuptools',
        'numpy',
        'highspy',
        'mcap',
        'mcap-ros2-support',
        'zstandard',
        'PyYAML',
        'matplotlib',
        'dask',
        'distributed',
        'pyarrow',
    ],
    extras_require={'fastsim': ['fastsim==3.1.0']},
    zip_safe=True,
    maintainer='hev_ems developers',
    maintainer_email='hev-ems@example.org',
    description='Fuel-optimal energy management of parallel HEVs with TB-LP (offline and ROS 2).',
    license='MIT',
    python_requires='>=3.10',
    tests_require=['pytest'],
    entry_points={
        # hev_ems._entry holds SIGINT back while the programs import (a Ctrl-C: one line).
        'console_scripts': [
            'hev-ems = hev_ems._entry:cli',
            'hev_ems_supervisor = hev_ems._entry:supervisor',
            'hev_ems_vehicle_sim = hev_ems._entry:vehicle_sim',
        ],
    },
)
