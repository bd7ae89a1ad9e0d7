"""Setup for the vehicle_energy ROS 2 (ament_python) package."""
from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE = 'vehicle_energy'


def _tree(src):
    """data_files entries installing every file under ``src`` to share/<pkg>/<src>."""
    entries = {}
    for path in glob(os.path.join(src, '**', '*'), recursive=True):
        if os.path.isfile(path):
            dest = os.path.join('share', PACKAGE, os.path.dirname(path))
            entries.setdefault(dest, []).append(path)
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['energy_models', 'energy_models.*', 'nodes', 'nodes.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml', 'README.md']),
        *_tree('config'),
        *_tree('launch'),
    ],
    install_requires=['setuptools', 'numpy', 'pyyaml'],
    extras_require={
        'test': ['pytest'],
        'plot': ['matplotlib'],
        'bag': ['rosbags'],
        'can': ['python-can', 'cantools'],
        'mf4': ['asammdf'],
        'fit': ['fitdecode'],
        'fast': ['numba'],          # compiles the hybrid EMS loop (optional)
        'fleet': ['dask[distributed]', 'distributed', 'pyarrow'],
    },
    tests_require=['pytest'],
    zip_safe=True,
    maintainer='vehicle_energy maintainers',
    maintainer_email='maintainers@vehicle-energy.invalid',
    description=('In-vehicle energy estimation (engine, motor, battery, hybrid, cyclist) '
                 'for ROS 2.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'vehicle-energy = nodes.entry:vehicle_energy',
            'energy_estimator = nodes.entry:energy_estimator',
            'can_bridge = nodes.entry:can_bridge',
        ],
    },
)
