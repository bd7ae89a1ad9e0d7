"""The text log read at ``can decode`` start-up (nodes.can.preread) and its use by the readers."""
import json
import os
from pathlib import Path
import subprocess
import sys

from nodes.can import logs, preread
from nodes.cli.main import main

REPO = Path(__file__).resolve().parents[1]

_CSV = ('timestamp,arbitration_id,extended,remote,error,dlc,data\n'
        + ''.join(f'{1700000000 + k / 8},0x1a0,0,0,0,8,LYEHp/jlQVY=\n' for k in range(50)))


def test_log_argument_skips_options_and_their_values():
    assert preread.log_argument(['x.trc', '--dbc', 'a.dbc']) == 'x.trc'
    assert preread.log_argument(['--dbc', 'a.dbc', '--json', 'x.trc']) == 'x.trc'
    assert preread.log_argument(['--dbc=a.dbc', '--no-dbc-cache', 'x.csv']) == 'x.csv'
    assert preread.log_argument(['--out', 'o.csv', 'x.csv']) == 'x.csv'
    assert preread.log_argument(['--dbc']) is None
    assert preread.log_argument(['--', 'x.csv']) is None


def test_the_bytes_read_at_start_are_handed_out_once(tmp_path):
    path = tmp_path / 'drive.csv'
    path.write_text(_CSV)
    assert preread.start(str(path))
    assert preread.take(path) == path.read_bytes()
    assert preread.take(path) is None                       # once
    assert logs.read_bytes(path) == (path.read_bytes(), False)


def test_a_log_changed_after_the_read_is_read_again(tmp_path):
    path = tmp_path / 'drive.csv'
    path.write_text(_CSV)
    assert preread.start(str(path))
    preread._pending[os.path.realpath(path)]['done'].wait()
    path.write_text(_CSV + '1700000100.0,0x1a0,0,0,0,8,LYEHp/jlQVY=\n')
    os.utime(path, ns=(0, 12345))                           # another modification time
    data, _ = logs.read_bytes(path)                         # takes the entry, refuses it
    assert data == path.read_bytes() and data.endswith(b'100.0,0x1a0,0,0,0,8,LYEHp/jlQVY=\n')
    assert os.path.realpath(path) not in preread._pending


def test_only_regular_text_logs_are_read(tmp_path):
    (tmp_path / 'a.blf').write_bytes(b'LOGG')
    (tmp_path / 'd.trc').mkdir()
    assert not preread.start(str(tmp_path / 'a.blf'))
    assert not preread.start(str(tmp_path / 'd.trc'))
    assert not preread.start(str(tmp_path / 'missing.csv'))
    assert preread.take(tmp_path / 'missing.csv') is None


def test_preread_imports_no_numpy_and_the_process_decodes_as_in_process(tmp_path, capsys):
    path = tmp_path / 'drive.csv'
    path.write_text(_CSV + 'garbage line\n')
    env = dict(os.environ, PYTHONPATH=str(REPO), XDG_CACHE_HOME=str(tmp_path / 'cache'))
    code = 'import sys, nodes.can.preread; print("numpy" in sys.modules)'
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.stdout.strip() == 'False'
    proc = subprocess.run([sys.executable, '-m', 'nodes.cli', 'can', 'decode', str(path),
                           '--dbc', 'ev_example', '--json'], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert main(['can', 'decode', str(path), '--dbc', 'ev_example', '--json']) == 0
    here = json.loads(capsys.readouterr().out)
    there = json.loads(proc.stdout)
    for d in (here, there):
        d.pop('dbc_cache', None)
    assert there == here
    assert there['bad_lines'] == 1 and there['log_read']['bad_line_numbers'] == [52]
