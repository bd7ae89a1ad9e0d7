"""A newcomer's wrong inputs: one line naming the file and what is wrong, exit code 2.

Each case was met on a fresh clone: a directory, a binary file or a file of another kind
given where a file of one kind is expected; a CAN log that holds no frame; a mistyped
``--can-log``; the ride validation without a reachable package registry.
"""
import os
import subprocess
import sys
import time

import pytest

from nodes.cli.main import main

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RIDE_FIT = os.path.join(REPO, 'config', 'examples', 'ride.fit')


def one_error(capsys, argv):
    """Run the CLI in-process: exit code 2 and exactly one stderr line (returned)."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in err, err
    return lines[0]


def test_a_binary_file_as_a_cycle_or_a_fit_table_names_the_file(capsys):
    line = one_error(capsys, ['simulate', '--config', 'bev_compact', '--cycle', RIDE_FIT])
    assert f'{RIDE_FIT}: not a text CSV file' in line          # was the bare codec error
    line = one_error(capsys, ['fit', 'engine', RIDE_FIT])
    assert f'{RIDE_FIT}: not a text CSV file' in line


def test_a_directory_where_a_file_is_expected_says_so(tmp_path, capsys, monkeypatch):
    d = tmp_path / 'trip'
    d.mkdir()
    monkeypatch.chdir(tmp_path)
    cases = {
        ('simulate', '--config', 'trip', '--cycle', 'udds'): "config 'trip' is a directory",
        ('simulate', '--config', 'bev_compact', '--cycle', 'trip'): "cycle 'trip' is a directory",
        ('can', 'decode', 'trip', '--dbc', 'ev_example'): 'CAN log trip is a directory',
        ('can', 'stats', 'trip'): 'CAN log trip is a directory',
        ('can', 'stats', os.path.join(REPO, 'config', 'examples', 'drive.asc'), '--dbc',
         'trip'): 'trip: is a directory',
        ('ride', 'trip', '--config', 'bicycle'): 'ride file trip is a directory',
        ('fit', 'engine', 'trip'): 'trip: is a directory, not a CSV file',
        ('validate', 'epa', '--list', 'trip'): 'trip: is a directory',
    }
    for argv, text in cases.items():
        line = one_error(capsys, list(argv))
        assert text in line and 'not found' not in line and 'no such file' not in line, line


def test_can_decode_and_evaluate_of_a_log_without_any_frame_exit_2(tmp_path, capsys):
    empty = tmp_path / 'empty.asc'
    empty.write_text('')
    other = tmp_path / 'speeds.csv'                # a CSV, but not python-can's CAN CSV
    other.write_text('time,speed\n0,1\n1,2\n')
    out = tmp_path / 'signals.parquet'
    line = one_error(capsys, ['can', 'decode', str(empty), '--dbc', 'ev_example',
                              '--out', str(out)])
    assert line.endswith(f'{empty}: no CAN frame in the file (empty log)')
    assert not out.exists()                        # was exit 0 and an empty Parquet file
    line = one_error(capsys, ['can', 'decode', str(other), '--dbc', 'ev_example'])
    assert f'{other}: no CAN frame read (2 bad line(s), the first: line 2:' in line
    assert 'not a csv log of frames?' in line
    line = one_error(capsys, ['can', 'evaluate', str(empty), '--map', 'ev_example_map',
                              '--config', 'bev_compact'])
    assert 'no CAN frame in the file' in line      # was "map a vehicle speed signal"
    # statistics of an empty log stay a statistic
    assert main(['can', 'stats', str(empty), '--json']) == 0
    assert '"frames": 0' in capsys.readouterr().out


def test_stack_refuses_a_mistyped_can_log_before_any_node_starts(tmp_path, capsys):
    for log, text in ((tmp_path / 'typo.blf', 'CAN log not found'),
                      (RIDE_FIT, "unknown CAN log format '.fit'")):
        line = one_error(capsys, ['stack', '--config', 'bev_compact', '--can-map',
                                  'ev_example_map', '--can-log', str(log), '--duration', '1'])
        assert line.startswith('vehicle-energy stack: error: --can-log: ') and text in line


@pytest.mark.ros
def test_can_bridge_exits_2_on_a_missing_log_file(tmp_path, ros_context):
    from nodes.can_bridge import build_node, main as bridge_main
    with pytest.raises(FileNotFoundError, match='CAN log not found'):
        build_node(ros_context, {'map_file': 'ev_example_map',
                                 'log_file': str(tmp_path / 'typo.blf')})
    assert bridge_main(['can_bridge', '--ros-args', '-p', 'map_file:=ev_example_map', '-p',
                        f'log_file:={tmp_path / "typo.blf"}']) == 2


class _Refused:
    """``subprocess.run`` of a pip that finds no registry (as pip prints it)."""

    def __init__(self):
        self.calls = []

    def __call__(self, cmd, **kwargs):
        self.calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 1, '', (
            "WARNING: Retrying (Retry(total=0, connect=None, read=None, redirect=None, "
            "status=None)) after connection broken by 'NewConnectionError(\"HTTPConnection("
            "host='127.0.0.1', port=9): Failed to establish a new connection: [Errno 111] "
            "Connection refused\")': /simple/cycling-dynamics/\n"
            'ERROR: No matching distribution found for cycling-dynamics==0.0.11\n'))


def test_ride_validation_without_a_registry_stops_at_the_first_package(tmp_path, monkeypatch,
                                                                       capsys):
    from nodes.rides import validation
    refused = _Refused()
    monkeypatch.setattr(validation.subprocess, 'run', refused)
    monkeypatch.setattr(validation, 'fetch_sdist', lambda *a, **k: pytest.fail('no registry'))
    monkeypatch.setattr(validation, 'validate_ride', lambda *a, **k: pytest.fail('no ride'))
    with pytest.raises(validation.DownloadError, match='cycling-dynamics==0.0.11'):
        validation.run_validation(tmp_path, download=True)
    # one pip run, not two for each of the 35 rides to download (minutes of pip retries)
    assert len(refused.calls) == 1 and '--retries' in refused.calls[0]
    capsys.readouterr()
    assert validation.main(['--cache', str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith('validate rides: downloading cycling-dynamics==0.0.11')
    assert err[-1].startswith('python -m nodes.rides.validation: error: could not download '
                              'cycling-dynamics==0.0.11 with pip: the registry did not '
                              'answer (127.0.0.1:9): Failed to establish a new connection')
    assert '--offline' in err[-1] and len(err) == 2


def test_ride_validation_offline_still_lists_what_is_missing(tmp_path, monkeypatch, capsys):
    from nodes.rides import validation
    monkeypatch.setattr(validation.subprocess, 'run', lambda *a, **k: pytest.fail('offline'))
    monkeypatch.setattr(validation, 'validate_ride', lambda path, window_s: {'path': path})
    rows, indoor = validation.run_validation(tmp_path, download=False)
    found = [name for name, r in rows if isinstance(r, dict)]
    assert found == ['MTB lap A1 (Wahoo, generic)']            # the shipped ride
    assert all('not cached' in r for _, r in rows if not isinstance(r, dict))
    err = capsys.readouterr().err
    assert f'1 of {len(validation.RIDES)} rides found' in err and '[1/1] MTB lap A1' in err


def test_sdist_fetch_uses_pips_index_url(tmp_path, monkeypatch):
    import hashlib
    from nodes.rides import validation
    index = tmp_path / 'index'
    (index / 'pkg').mkdir(parents=True)
    sdist = tmp_path / 'pkg-1.0.tar.gz'
    sdist.write_bytes(b'sdist bytes')
    (index / 'pkg' / 'index.html').write_text(f'<a href="{sdist.as_uri()}">pkg-1.0.tar.gz</a>')
    monkeypatch.setitem(validation.SDIST_SHA256, 'pkg',
                        hashlib.sha256(b'sdist bytes').hexdigest())
    monkeypatch.setenv('PIP_INDEX_URL', index.as_uri())      # no trailing slash, as pip takes it
    out = tmp_path / 'sdists'
    out.mkdir()
    assert validation.fetch_sdist('pkg', '1.0', out).read_bytes() == b'sdist bytes'


def test_ride_validation_with_an_unreachable_index_is_quick_with_real_pip(tmp_path):
    """The real pip against a closed local port: one line, exit 2, in seconds (was > 5 min)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith('PIP_')}
    env.update(PIP_INDEX_URL='http://127.0.0.1:9/simple', PIP_CONFIG_FILE=os.devnull,
               PYTHONPATH=REPO)
    start = time.monotonic()
    run = subprocess.run([sys.executable, '-m', 'nodes.cli', 'validate', 'rides', '--cache',
                          str(tmp_path)], env=env, capture_output=True, text=True, timeout=240)
    assert run.returncode == 2, run.stderr
    assert time.monotonic() - start < 120
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith('vehicle-energy validate: error: could not download '), last
    assert 'Traceback' not in run.stderr and not run.stdout


@pytest.mark.ros
@pytest.mark.parametrize('program', ['energy_estimator', 'stack'])
def test_a_second_ctrl_c_while_the_state_is_saved_is_ignored(tmp_path, program):
    """Ctrl-C twice (or ``timeout -s INT``, which signals the process and its group).

    The second SIGINT landed in the final state write: a KeyboardInterrupt traceback and the
    state not saved. The script stops the node as the first Ctrl-C does and sends the second
    one from inside the state write.
    """
    state = tmp_path / 'bev_state.json'
    script = tmp_path / 'twice.py'
    script.write_text(
        'import os, signal, sys\n'
        'import nodes.estimator_node as node\n'
        'import nodes.estimator.state as st\n'
        'real = st.write_state_text\n'
        'def second_ctrl_c(*args, **kwargs):\n'
        '    os.kill(os.getpid(), signal.SIGINT)\n'
        '    return real(*args, **kwargs)\n'
        'st.write_state_text = second_ctrl_c\n'
        'def first_ctrl_c(*args, **kwargs):\n'
        '    raise KeyboardInterrupt\n'
        'node.spin = first_ctrl_c\n'
        + ('sys.exit(node.main(["energy_estimator", "--ros-args", "--params-file", '
           f'"{REPO}/config/bev_compact.yaml", "-p", "node.state_file:={state}"]))\n'
           if program == 'energy_estimator' else
           'from nodes.cli.main import main\n'
           f'sys.exit(main(["stack", "--config", "bev_compact", "--state-file", "{state}"]))\n'))
    env = dict(os.environ, PYTHONPATH=REPO, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, text=True,
                          capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr and 'KeyboardInterrupt' not in proc.stderr
    assert state.is_file() and '"soc"' in state.read_text()


def test_nodes_name_a_missing_or_directory_params_file_in_one_line(tmp_path, capsys):
    from nodes.can_bridge import main as bridge_main
    from nodes.estimator_node import main as estimator_main
    for path, text in ((tmp_path / 'car.yaml', 'no such file'), (tmp_path, 'is a directory')):
        for name, node_main in (('energy_estimator', estimator_main),
                                ('can_bridge', bridge_main)):
            assert node_main([name, '--ros-args', '--params-file', str(path)]) == 2
            err = capsys.readouterr().err.strip().splitlines()
            # was rcl's "[ERROR] [rcl]: Failed to parse global arguments" and "Couldn't parse
            # params file: ... Error opening YAML file, at /project/src/parser.c:271, ..."
            assert err == [f'{name}: error: --params-file {path}: {text}']


def test_fleet_vehicles_file_that_is_not_yaml_is_one_line(tmp_path, capsys):
    bad = tmp_path / 'vehicles.yaml'
    bad.write_text('vehicles: [van-ev\n')
    line = one_error(capsys, ['fleet', 'run', str(tmp_path), '--vehicles', str(bad),
                              '--out', str(tmp_path / 'ds')])
    assert line.startswith(f'vehicle-energy fleet: error: {bad}: not valid YAML (')  # was 8 lines


def test_a_bundled_config_installed_as_a_link_is_still_bundled(tmp_path, monkeypatch):
    """``colcon build --symlink-install``: share/.../config/bicycle.yaml is a link.

    The ride's file defaults (rider weight, CP/W' from the ride's power) were not applied,
    as if the bundled config were the user's own: ``vehicle-energy ride`` gave other numbers
    from a colcon workspace than from the venv (7 ride tests failed under ``colcon test``).
    """
    from nodes.common import config as config_mod
    from nodes.rides import evaluate
    share = tmp_path / 'install' / 'share' / 'vehicle_energy'
    (share / 'config').mkdir(parents=True)
    (share / 'config' / 'bicycle.yaml').symlink_to(os.path.join(REPO, 'config', 'bicycle.yaml'))
    monkeypatch.setattr(config_mod, 'share_dir', lambda: share)
    _, _, explicit = evaluate.config_with_fragments('bicycle')
    assert explicit == set()
    own = tmp_path / 'mine.yaml'
    own.write_text(open(os.path.join(REPO, 'config', 'bicycle.yaml')).read())
    _, _, explicit = evaluate.config_with_fragments(str(own))
    assert 'cyclist.body_mass_kg' in explicit                 # a user's copy stays explicit


@pytest.mark.ros
def test_ctrl_c_of_the_readme_node_prints_no_rosout_failure(tmp_path):
    """``energy_estimator ... # runs until Ctrl-C`` of the README: a clean stop.

    The final "state saved" line went to a logger of the node's name after rclpy's SIGINT
    handler had shut the context down: rcl printed "Failed to publish log message to rosout:
    publisher's context is invalid, at /project/src/rcl/publisher.c:423".
    """
    import signal
    state = tmp_path / 'bev_state.json'
    env = dict(os.environ, PYTHONPATH=REPO, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.Popen([sys.executable, '-m', 'nodes.estimator_node', '--ros-args',
                             '--params-file', os.path.join(REPO, 'config', 'bev_compact.yaml'),
                             '-p', f'node.state_file:={state}'], env=env, cwd=tmp_path,
                            stderr=subprocess.PIPE, text=True)
    import threading
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while not any('publishing' in ln for ln in lines) and time.monotonic() < deadline:
            time.sleep(0.1)                                    # started: spinning
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        reader.join(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = ''.join(lines)
    assert proc.returncode == 0, err
    assert f'state saved to {state}' in err
    assert 'rosout' not in err and 'Traceback' not in err, err


@pytest.mark.ros
def test_demo_output_is_its_own_lines_without_the_nodes_info(tmp_path):
    """``make demo``: "[INFO] [...] [vehicle_energy_replay_...]" lines interleaved its table."""
    env = dict(os.environ, PYTHONPATH=REPO, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    r = subprocess.run([sys.executable, '-m', 'nodes.cli.demo', '--out', str(tmp_path),
                        '--cycle', 'us06', '--configs', 'bev_compact', 'icev_compact',
                        '--no-fleet'], cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    assert '(agree)' in r.stdout
    assert '[INFO]' not in r.stderr + r.stdout, r.stderr
