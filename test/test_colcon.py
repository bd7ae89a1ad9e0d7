"""The colcon path: ``colcon build`` and ``colcon test`` of the package in a temporary workspace.

The package source is copied to ``<tmp>/ws/src/vehicle_energy`` and built with the colcon of
the interpreter running the tests (the venv's, pinned in requirements.txt), once as a plain
install and once with ``--symlink-install`` (which runs ``setup.py develop``). The tests then
check what a ROS user relies on: the installed ``share/`` files (package.xml, config/, launch/,
the ament index marker), the executables in ``lib/vehicle_energy`` that ``ros2 run`` finds, the
installed ``vehicle-energy`` console script run in the workspace environment (``setup.bash``)
finding the bundled configs through the ament index, and ``colcon test`` running the fast suite
against the install with a non-zero test count.

The inner ``colcon test`` runs a smoke subset (``INNER_TESTS``: physics, config, CLI and the
environment check below) to stay fast; ``VEHICLE_ENERGY_COLCON_PYTEST_ARGS`` replaces its
pytest arguments, e.g. ``-m "not colcon and not ros and not slow and not linter"`` for the
whole fast suite. Recursion guard: the inner run sets ``VEHICLE_ENERGY_INNER_COLCON=1`` and
deselects ``colcon``/``slow``/``ros``/``linter`` tests; every outer test here skips when that
variable is set.
"""
import configparser
import json
import os
from pathlib import Path
import shlex
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = 'vehicle_energy'
SOURCES = ('package.xml', 'setup.py', 'setup.cfg', 'README.md', 'resource', 'energy_models',
           'nodes', 'config', 'launch', 'test')
EXECUTABLES = ('vehicle-energy', 'energy_estimator', 'can_bridge')
INNER_ENV = 'VEHICLE_ENERGY_INNER_COLCON'
INNER_INSTALL_ENV = 'VEHICLE_ENERGY_INNER_INSTALL'
INNER_ARGS_ENV = 'VEHICLE_ENERGY_COLCON_PYTEST_ARGS'
INNER_MARKERS = 'not colcon and not ros and not slow and not linter'
# The inner run is a smoke test of the colcon test path (the outer suite runs everything):
# these modules, where they exist, cover the physics, the config loader and the CLI.
INNER_TESTS = ('test/test_colcon.py', 'test/test_config.py', 'test/test_cli.py',
               'test/test_profile.py', 'test/test_road_load.py', 'test/test_battery.py',
               'test/test_estimator.py')
# Variables of an outer ROS/colcon environment that would leak into the temporary workspace.
SCRUB = ('PYTHONPATH', 'AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'CMAKE_PREFIX_PATH',
         'PYTEST_ADDOPTS', 'COLCON_CURRENT_PREFIX', 'COLCON_DEFAULTS_FILE')
INNER = os.environ.get(INNER_ENV) == '1'


def _colcon():
    """The colcon next to this interpreter (the venv's), else the one on PATH, else None."""
    here = Path(sys.executable).parent / 'colcon'
    return str(here) if here.is_file() else shutil.which('colcon')


COLCON = _colcon()
OUTER_MARKS = (
    pytest.mark.colcon,
    pytest.mark.slow,
    pytest.mark.skipif(INNER, reason='inside the inner colcon test run (recursion guard)'),
    pytest.mark.skipif(COLCON is None,
                       reason='colcon not installed (pip install -r requirements.txt)'),
)


def outer(test):
    """Mark ``test`` as an outer colcon test (deselected and skipped inside colcon test)."""
    for mark in OUTER_MARKS:
        test = mark(test)
    return test


def _files(root):
    """Relative paths of every file under ``root`` (no caches)."""
    return sorted(str(p.relative_to(root)) for p in Path(root).rglob('*')
                  if p.is_file() and '__pycache__' not in p.parts)


def _env(ws):
    """Environment for colcon in ``ws``: no outer ROS/colcon paths, no user colcon defaults."""
    env = {k: v for k, v in os.environ.items() if k not in SCRUB}
    env['COLCON_HOME'] = str(ws / '.colcon_home')
    env['PATH'] = os.pathsep.join([str(Path(sys.executable).parent), env.get('PATH', '')])
    return env


def _run(cmd, ws, timeout=120, **kw):
    """Run ``cmd`` in ``ws``; fail the test with its output when it exits non-zero."""
    proc = subprocess.run(cmd, cwd=ws, env=kw.pop('env', None) or _env(ws), text=True,
                          capture_output=True, timeout=timeout, **kw)
    assert proc.returncode == 0, (f'{cmd} exited {proc.returncode}\n--- stdout\n{proc.stdout}'
                                  f'\n--- stderr\n{proc.stderr}')
    return proc


def _in_workspace(ws, install_base, script, timeout=60):
    """Run a bash ``script`` after sourcing ``<install_base>/setup.bash``, from outside ``ws``."""
    setup = ws / install_base / 'setup.bash'
    cmd = ['bash', '-c', f'. {shlex.quote(str(setup))} && cd {shlex.quote(str(ws.parent))} '
           f'&& {script}']
    return _run(cmd, ws, timeout=timeout)


# Imports the CLI with every subcommand and reports where each package module came from and
# which share directory the config loader uses.
PROBE = r'''
import json, sys
import nodes.cli.main, nodes.common.config
nodes.cli.main.build_parser()
mods = {m: getattr(sys.modules[m], '__file__', None) for m in sorted(sys.modules)
        if m.split('.')[0] in ('nodes', 'energy_models')}
print(json.dumps({'share': str(nodes.common.config.share_dir()), 'modules': mods}))
'''


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """A colcon workspace with a copy of the package source, built both ways."""
    ws = tmp_path_factory.mktemp('colcon') / 'ws'
    src = ws / 'src' / PKG
    src.mkdir(parents=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info', '.pytest_cache')
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        elif path.is_file():
            shutil.copy2(path, src / name)
    (src / 'launch').mkdir(exist_ok=True)
    _run([COLCON, 'build', '--base-paths', 'src'], ws)
    _run([COLCON, 'build', '--base-paths', 'src', '--symlink-install',
          '--build-base', 'build_symlink', '--install-base', 'install_symlink'], ws)
    return ws


@outer
@pytest.mark.parametrize('install_base', ['install', 'install_symlink'])
def test_installed_share_files(workspace, install_base):
    """package.xml, every config/ and launch/ file and the ament index marker are installed."""
    share = workspace / install_base / PKG / 'share'
    pkg_share = share / PKG
    assert (share / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    src = workspace / 'src' / PKG
    assert (pkg_share / 'package.xml').read_text() == (src / 'package.xml').read_text()
    assert _files(pkg_share / 'config') == _files(src / 'config')
    assert list((pkg_share / 'config').glob('*.yaml')), 'no vehicle YAML installed'
    assert list((pkg_share / 'config' / 'cycles').glob('*.csv')), 'no drive cycle installed'
    if _files(src / 'launch'):
        assert _files(pkg_share / 'launch') == _files(src / 'launch')
    if install_base == 'install_symlink':       # edits in the source show up without a rebuild
        assert (pkg_share / 'config' / 'bev_compact.yaml').resolve() == (
            src / 'config' / 'bev_compact.yaml').resolve()


@outer
def test_package_xml_is_valid_format_3(workspace):
    """The installed package.xml parses and validates (format 3, ament_python, test deps)."""
    catkin_pkg = pytest.importorskip('catkin_pkg.package')
    pkg = catkin_pkg.parse_package(str(workspace / 'install' / PKG / 'share' / PKG))
    pkg.validate()
    assert (pkg.name, pkg.package_format, pkg.get_build_type()) == (PKG, 3, 'ament_python')
    assert {'ament_flake8', 'ament_pep257', 'python3-pytest'} <= {d.name for d in
                                                                  pkg.test_depends}


@outer
@pytest.mark.parametrize('install_base', ['install', 'install_symlink'])
def test_executables_where_ros2_run_looks(workspace, install_base):
    """Every console script is an executable in lib/vehicle_energy (setup.cfg script dir)."""
    lib = workspace / install_base / PKG / 'lib' / PKG
    for name in EXECUTABLES:
        exe = lib / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe
        assert exe.read_text().startswith('#!'), exe
    cfg = configparser.ConfigParser()
    cfg.read(REPO / 'setup.cfg')
    assert cfg['install']['install_scripts'] == cfg['develop']['script_dir'] == '$base/lib/' + PKG


def _entry_points():
    """console_scripts name -> 'module:function' from setup.py (parsed, not executed)."""
    import ast
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            keys = [getattr(k, 'value', None) for k in node.keys]
            if 'console_scripts' in keys:
                items = ast.literal_eval(node.values[keys.index('console_scripts')])
                return dict(item.replace(' ', '').split('=', 1) for item in items)
    raise AssertionError('setup.py declares no console_scripts')


@outer
@pytest.mark.parametrize('install_base', ['install', 'install_symlink'])
def test_entry_point_targets_come_from_the_install(workspace, install_base):
    """The modules behind the scripts import from the workspace, never from the source tree.

    The venv holds an editable install of the repository whose import hook would otherwise
    hide a module missing from the installed package.
    """
    eps = _entry_points()
    assert set(EXECUTABLES) <= set(eps)
    script = '; '.join(
        ['import importlib.util, json', 'out = {}']
        + [f'm = importlib.util.find_spec({mod.split(":")[0]!r}); '
           f'out[{name!r}] = m and m.origin' for name, mod in eps.items()]
        + ['print(json.dumps(out))'])
    py = shlex.quote(sys.executable)
    out = json.loads(_in_workspace(workspace, install_base,
                                   f'{py} -c {shlex.quote(script)}').stdout)
    for name, target in eps.items():
        module = target.split(':')[0]
        if not (REPO / (module.replace('.', '/') + '.py')).is_file() and out[name] is None:
            continue                        # module not written yet: nothing to install
        assert out[name], f'{name}: {target} not importable from the install'
        assert Path(out[name]).resolve().is_relative_to(workspace), (name, out[name])


@outer
@pytest.mark.parametrize('install_base', ['install', 'install_symlink'])
def test_installed_cli_uses_share_directory(workspace, install_base):
    """The installed vehicle-energy runs in the workspace environment with the bundled files.

    Every package module loads from the workspace and ``share_dir()`` is the installed share
    directory found through the ament index (AMENT_PREFIX_PATH set by setup.bash).
    """
    prefix = workspace / install_base / PKG
    exe = shlex.quote(str(prefix / 'lib' / PKG / 'vehicle-energy'))
    help_text = _in_workspace(workspace, install_base, f'{exe} --help').stdout
    assert 'simulate' in help_text
    runs = {}
    for config in ('icev_compact', 'bev_compact'):
        out = _in_workspace(workspace, install_base,
                            f'{exe} simulate --config {config} --cycle udds --json').stdout
        runs[config] = json.loads(out)
    assert runs['icev_compact']['powertrain'] == 'icev'
    assert runs['icev_compact']['fuel_l_per_100km'] > 0
    assert runs['bev_compact']['powertrain'] == 'bev'
    assert runs['bev_compact']['kwh_per_100km'] > 0
    assert runs['bev_compact']['duration_s'] == runs['icev_compact']['duration_s'] > 1000
    # a ride with the bundled bicycle config takes the ride file's defaults in both installs
    # (with --symlink-install the bundled config is a link: it was taken for the user's own)
    ride = shlex.quote(str(prefix / 'share' / PKG / 'config' / 'rides' /
                           'mtb_lap_wahoo_power.fit'))
    rider = json.loads(_in_workspace(workspace, install_base,
                                     f'{exe} ride {ride} --json').stdout)['rider_and_bike']
    assert rider['critical_power']['source'] == 'ride mean-maximal power', rider
    assert 'cyclist.critical_power_w' in rider['applied'], rider
    py = shlex.quote(sys.executable)
    probe = json.loads(_in_workspace(workspace, install_base,
                                     f'{py} -c {shlex.quote(PROBE)}').stdout)
    assert Path(probe['share']) == prefix / 'share' / PKG
    assert probe['modules'], 'no package module imported'
    for module, path in probe['modules'].items():
        if path is not None:                # namespace packages have no file
            assert Path(path).resolve().is_relative_to(workspace), (module, path)


def _junit_counts(path):
    """(tests, failures, errors, skipped, testcase names by outcome) of a pytest junit XML."""
    root = ET.parse(path).getroot()
    suites = [root] if root.tag == 'testsuite' else root.findall('testsuite')
    totals = [sum(int(s.get(k, 0)) for s in suites)
              for k in ('tests', 'failures', 'errors', 'skipped')]
    outcome = {}
    for case in root.iter('testcase'):
        kind = next((c.tag for c in case if c.tag in ('failure', 'error', 'skipped')), 'passed')
        outcome.setdefault(kind, []).append(case.get('name'))
    return (*totals, outcome)


@outer
def test_colcon_test_runs_the_suite(workspace):
    """Colcon test finds pytest (setup.py test extra), runs > 0 tests, all pass in test-result."""
    env = _env(workspace)
    env[INNER_ENV] = '1'
    env[INNER_INSTALL_ENV] = str(workspace / 'install' / PKG)
    src = workspace / 'src' / PKG
    pytest_args = shlex.split(os.environ.get(INNER_ARGS_ENV, '')) or [
        '-m', INNER_MARKERS, *[p for p in INNER_TESTS if (src / p).is_file()]]
    cmd = [COLCON, 'test', '--packages-select', PKG, '--return-code-on-test-failure',
           '--pytest-args', *pytest_args]
    proc = subprocess.run(cmd, cwd=workspace, env=env, text=True, capture_output=True,
                          timeout=300)
    log = workspace / 'log' / 'latest_test' / PKG / 'stdout_stderr.log'
    assert proc.returncode == 0, (f'{cmd} exited {proc.returncode}\n{proc.stdout}\n'
                                  + (log.read_text()[-6000:] if log.is_file() else proc.stderr))
    result = _run([COLCON, 'test-result', '--verbose'], workspace, env=env)
    summary = [line for line in result.stdout.splitlines() if line.startswith('Summary:')]
    assert summary, result.stdout
    tests, failures, errors, skipped, outcome = _junit_counts(
        workspace / 'build' / PKG / 'pytest.xml')
    assert tests > 0 and failures == errors == 0, (summary, outcome)
    assert f'Summary: {tests} tests, 0 errors, 0 failures' in summary[0]
    assert 'test_inner_environment' in outcome.get('passed', []), outcome.get('skipped')
    assert tests - skipped > 10, summary


@pytest.mark.skipif(not INNER, reason='runs only inside the inner colcon test run')
def test_inner_environment():
    """Inside colcon test: the ament index and config loader point at the workspace install."""
    from ament_index_python.packages import get_package_share_directory

    from nodes.common.config import load_config, share_dir
    install = Path(os.environ[INNER_INSTALL_ENV])
    assert str(install) in os.environ['AMENT_PREFIX_PATH'].split(os.pathsep)
    assert Path(get_package_share_directory(PKG)) == install / 'share' / PKG
    assert share_dir() == install / 'share' / PKG
    assert load_config('bev_compact') is not None


@outer
@pytest.mark.ros
@pytest.mark.parametrize('how', ['--config', '--params-file'])
def test_installed_estimator_node_starts(workspace, how):
    """The installed energy_estimator runs in the workspace environment until interrupted.

    Started the ``ros2 run`` way: by name with ``--config``, or with the installed parameters
    file (``--ros-args --params-file share/vehicle_energy/config/bev_compact.yaml``).
    """
    import signal
    import threading
    import time
    if not (REPO / 'nodes' / 'estimator_node.py').is_file():
        pytest.skip('nodes/estimator_node.py not written yet')
    prefix = workspace / 'install' / PKG
    exe = shlex.quote(str(prefix / 'lib' / PKG / 'energy_estimator'))
    args = ('--config bev_compact' if how == '--config' else '--ros-args --params-file '
            + shlex.quote(str(prefix / 'share' / PKG / 'config' / 'bev_compact.yaml')))
    env = _env(workspace)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_PYTHON_CHECK_FIELDS='1')
    setup = shlex.quote(str(workspace / 'install' / 'setup.bash'))
    proc = subprocess.Popen(['bash', '-c', f'. {setup} && exec {exe} {args}'],
                            cwd=workspace.parent, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    lines = []

    def read_output():
        for line in proc.stdout:
            lines.append(line)

    reader = threading.Thread(target=read_output, daemon=True)
    reader.start()
    try:
        # interrupt only once the node has logged its start-up (a loaded machine can take
        # several seconds to import), then check it is still running
        deadline = time.monotonic() + 60.0
        while (time.monotonic() < deadline and proc.poll() is None
               and not any('bev' in line for line in list(lines))):
            time.sleep(0.1)
        time.sleep(0.5)
        assert proc.poll() is None, f'exited {proc.returncode}:\n{"".join(lines)}'
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=15)
        reader.join(timeout=5)
        out = ''.join(lines)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode in (0, -signal.SIGINT), f'exit {proc.returncode}:\n{out}'
    assert 'Traceback' not in out, out
    assert 'bev' in out, f'no start-up log naming the vehicle:\n{out}'


FAKE_PACKAGE_XML = '''<?xml version="1.0"?>
<package format="3">
  <name>{name}</name>
  <version>0.0.0</version>
  <description>stand-in for a ROS package installed into the venv</description>
  <maintainer email="nobody@example.invalid">nobody</maintainer>
  <license>Apache-2.0</license>
  <export><build_type>ament_python</build_type></export>
</package>
'''


def _colcon_list(ws, *base_paths):
    """Names of the packages ``colcon list`` finds under ``base_paths`` (run in ``ws``)."""
    out = _run([COLCON, 'list', '--names-only', '--base-paths', *map(str, base_paths)], ws)
    return sorted(out.stdout.split())


@pytest.mark.colcon
@pytest.mark.skipif(INNER, reason='inside the inner colcon test run (recursion guard)')
@pytest.mark.skipif(COLCON is None, reason='colcon not installed')
def test_colcon_ignores_the_venv_and_the_demo_output(tmp_path):
    """The Makefile's venv marker and the demo's output marker hide them from colcon.

    Both directories hold package-shaped content: the venv has the package.xml of every ROS
    package installed from PyPI, a demo output may hold a copy of anything. Crawled without
    the marker, colcon lists them; with it (made by the real Makefile rule and demo helper),
    nothing.
    """
    from nodes.cli.demo import make_output_dir
    venv, demo_out = tmp_path / 'clone' / '.venv', tmp_path / 'clone' / 'demo_out'
    for root, name in ((venv, 'rclpy_from_pypi'), (demo_out, 'copied_pkg')):
        (root / 'share' / name).mkdir(parents=True)
        (root / 'share' / name / 'package.xml').write_text(FAKE_PACKAGE_XML.format(name=name))
    assert _colcon_list(tmp_path, venv, demo_out) == ['copied_pkg', 'rclpy_from_pypi']
    make = shutil.which('make')
    if make is None:
        pytest.skip('make not installed')
    stamp = venv / '.installed'              # the venv counts as installed: only the marker
    stamp.touch()
    _run([make, '-C', str(REPO), f'VENV={venv}', '-o', str(stamp), f'{venv}/COLCON_IGNORE'],
         tmp_path)
    make_output_dir(demo_out)
    assert (venv / 'COLCON_IGNORE').is_file() and (demo_out / 'COLCON_IGNORE').is_file()
    assert _colcon_list(tmp_path, venv, demo_out) == []


@pytest.mark.colcon
@pytest.mark.skipif(INNER, reason='inside the inner colcon test run (recursion guard)')
@pytest.mark.skipif(COLCON is None, reason='colcon not installed')
def test_workspace_with_a_symlinked_clone_finds_exactly_this_package(tmp_path):
    """The README's set-up (``ln -s`` of the clone into ``ws/src``) finds one package.

    colcon follows the link, identifies the clone's root by its package.xml and does not
    descend into it (so a venv or outputs inside the clone are never crawled).
    """
    ws = tmp_path / 'ws'
    (ws / 'src').mkdir(parents=True)
    (ws / 'src' / PKG).symlink_to(REPO, target_is_directory=True)
    out = _run([COLCON, 'list', '--base-paths', 'src'], ws).stdout.split()
    assert out[:2] == [PKG, f'src/{PKG}'], out
    assert len(out) == 3, out                # name, path, build type: one package only
