"""ROS conventions of the package.

One time base per node, subscriptions per powertrain, declared dependencies, launch
arguments (the CAN bus failure logged at ERROR is checked in test_can_bridge.py).
"""
import ast
import sys
import xml.etree.ElementTree as ET

import pytest

from conftest import CONFIG_DIR, REPO
from nodes.common.config import config_path
from nodes.estimator.core import EstimatorCore, split_parameters
from nodes.estimator_node import config_params

CONFIGS = sorted(p.stem for p in CONFIG_DIR.glob('*.yaml')
                 if 'ros__parameters' in p.read_text())
# PyPI modules the code imports and the rosdep keys package.xml declares them under
# (None: optional, imported only by the command that needs it)
PYPI_MODULES = {'numpy': 'python3-numpy', 'yaml': 'python3-yaml',
                'matplotlib': 'python3-matplotlib', 'can': 'python3-can',
                'cantools': 'python3-cantools-pip', 'rosbags': 'python3-rosbags-pip',
                'fitdecode': None, 'pyarrow': None, 'tqdm': None, 'asammdf': None,
                'distributed': None, 'dask': None, 'bokeh': None, 'fsspec': None,
                'numba': None,     # numba: optional accelerator of the hybrid EMS loop
                'orjson': None,    # optional accelerator of the CSV text (pyarrow's fallback)
                'PIL': None,       # Pillow: installed with matplotlib (writes its PNGs)
                'isal': None,      # isal: optional faster inflate of BLF containers (zlib else)
                # rosbags' own dependencies (zstd: Python 3.14's compression.zstd or its
                # backport; lz4), installed with it: the damaged-bag salvage decompresses
                # chunks and frames with them
                'lz4': 'python3-rosbags-pip', 'backports': 'python3-rosbags-pip',
                'compression': 'python3-rosbags-pip'}


def _imports(*roots):
    """Top-level third-party modules imported by the Python files under ``roots``."""
    found = set()
    for root in roots:
        for path in (REPO / root).rglob('*.py'):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                found.update(n.split('.')[0] for n in names)
    return {m for m in found if m not in sys.stdlib_module_names
            and m not in ('nodes', 'energy_models')}


def test_package_xml_declares_every_imported_ros_package():
    root = ET.parse(REPO / 'package.xml').getroot()
    declared = {e.text.strip() for e in root if e.tag in ('exec_depend', 'depend')}
    missing = []
    for module in sorted(_imports('nodes', 'energy_models', 'launch')):
        key = PYPI_MODULES.get(module, module)       # a ROS package: its own name
        if key is not None and key not in declared:
            missing.append(f'{module} (exec_depend {key})')
    assert not missing, 'imported but not in package.xml: ' + ', '.join(missing)
    assert 'ament_index_python' in declared


@pytest.mark.parametrize('name', ['energy_estimator.launch.py',
                                  'estimator_with_can.launch.py'])
def test_launch_files_take_use_sim_time_for_every_node(name):
    tree = ast.parse((REPO / 'launch' / name).read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)]

    def called(node, fname):
        f = node.func
        return (f.id if isinstance(f, ast.Name) else getattr(f, 'attr', None)) == fname

    declared = {c.args[0].value for c in calls if called(c, 'DeclareLaunchArgument')}
    assert 'use_sim_time' in declared
    nodes = [c for c in calls if called(c, 'Node')]
    assert nodes
    for node in nodes:
        params = next(k.value for k in node.keywords if k.arg == 'parameters')
        keys = {k.value for d in ast.walk(params) if isinstance(d, ast.Dict)
                for k in d.keys if isinstance(k, ast.Constant)}
        assert 'use_sim_time' in keys, ast.unparse(node)[:80]


@pytest.mark.parametrize('config', CONFIGS)
def test_subscriptions_only_for_what_the_powertrain_has(config):
    vehicle, node, _ = split_parameters(config_params(str(config_path(config))))
    core = EstimatorCore(vehicle, node)
    pt = core.powertrain
    topics = set(core.measured_topics)
    cyclist = {'cyclist/power', 'cyclist/cadence'}
    assert (topics & cyclist) == (cyclist if pt.kind in ('bicycle', 'ebike') else set())
    if not pt.has_engine:
        assert not {t for t in topics if t.startswith('powertrain/engine_')}
        assert 'powertrain/fuel_rate' not in topics
    if not pt.has_battery:
        assert 'battery/power' not in topics
    if pt.kind in ('icev', 'bicycle'):
        assert not {t for t in topics if t.startswith('powertrain/motor_')}


@pytest.fixture
def harness(ros_context):
    pytest.importorskip('rclpy')
    from node_harness import Harness
    h = Harness(ros_context)
    yield h
    h.close()


@pytest.mark.ros
def test_battery_state_stamps_stay_in_the_samples_time_base(harness):
    """Idle re-publications carry the last sample's stamp, not the node clock."""
    from nodes.ros.msgs import stamp_to_s
    t0 = 1_000_000.0                          # a recorded drive: far from the wall clock
    node = harness.start('bev_compact', speed_type='twist', node__diagnostics_period_s=0.05)
    subscribed = {s.topic_name.rsplit('/', 2)[-2] + '/' + s.topic_name.rsplit('/', 1)[-1]
                  for s in node.subscriptions}
    assert 'cyclist/power' not in subscribed and 'cyclist/cadence' not in subscribed
    assert 'vehicle/speed' in subscribed
    for k in range(3):
        harness.send_speed(10.0, t0 + k)
    harness.settle()
    states = harness.received['battery/state']
    assert harness.spin(lambda: len(states) >= 6, 10.0), len(states)   # idle ones
    harness.send_speed(10.0, t0 + 3)
    assert harness.spin(lambda: stamp_to_s(states[-1].header.stamp) == t0 + 3, 10.0)
    stamps = [stamp_to_s(m.header.stamp) for m in states]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), stamps
    assert stamps[0] == t0 + 1                    # the first interval ends at the 2nd sample
    assert stamps.count(t0 + 2) >= 3              # re-published with its sample's stamp
