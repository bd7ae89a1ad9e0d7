"""Console-script entry points (:mod:`nodes.entry`): Ctrl-C at any moment is one line, exit 130."""
import ast
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

from conftest import REPO

from nodes import entry

# a module whose import takes long: a stand-in for rclpy + numpy + the compiled kernels
SLOW_MODULE = '''
import sys, time
print('importing', flush=True)
time.sleep(60)


def main():
    return 0
'''

CALL = 'import sys; from nodes.entry import run; sys.exit(run("prog", {module!r}))'


def _env(extra_path):
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(REPO), str(extra_path)])
    return env


def _interrupt_when(proc, line, timeout_s=60.0):
    """Send SIGINT to ``proc`` once it printed ``line``; returns (rc, stdout, stderr)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = proc.stdout.readline()
        if line in got:
            break
        if not got and proc.poll() is not None:
            break
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    return proc.returncode, out, err


def test_ctrl_c_during_the_import_is_one_line_and_exit_130(tmp_path):
    (tmp_path / 'slow_import_mod.py').write_text(SLOW_MODULE)
    proc = subprocess.Popen([sys.executable, '-c', CALL.format(module='slow_import_mod')],
                            env=_env(tmp_path), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    rc, _, err = _interrupt_when(proc, 'importing')
    assert rc == 130, err
    assert 'Traceback' not in err
    assert err.strip() == 'prog: interrupted'


def test_ctrl_c_inside_a_command_that_does_not_handle_it(tmp_path):
    (tmp_path / 'slow_main_mod.py').write_text(
        'import time\n\n\ndef main():\n    print("running", flush=True)\n'
        '    time.sleep(60)\n    return 0\n')
    proc = subprocess.Popen([sys.executable, '-c', CALL.format(module='slow_main_mod')],
                            env=_env(tmp_path), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    rc, _, err = _interrupt_when(proc, 'running')
    assert (rc, err.strip()) == (130, 'prog: interrupted')


def test_the_wrapped_function_s_exit_code_is_returned(tmp_path, monkeypatch):
    (tmp_path / 'rc_mod.py').write_text('def main():\n    return 7\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    assert entry.run('prog', 'rc_mod') == 7


def test_every_console_script_goes_through_the_wrapper(monkeypatch):
    """setup.py's console scripts name nodes.entry functions that wrap the programs' mains."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    scripts = next(ast.literal_eval(kw.value)['console_scripts'] for node in ast.walk(tree)
                   if isinstance(node, ast.Call) for kw in node.keywords
                   if kw.arg == 'entry_points')
    targets = dict(s.replace(' ', '').split('=') for s in scripts)
    assert set(targets) == {'vehicle-energy', 'energy_estimator', 'can_bridge'}
    for name, target in targets.items():
        module, function = target.split(':')
        assert module == 'nodes.entry'
        assert callable(getattr(entry, function)), name
    wrapped = {'vehicle-energy': 'nodes.cli.main', 'energy_estimator': 'nodes.estimator_node',
               'can_bridge': 'nodes.can_bridge'}
    monkeypatch.setattr(entry, 'run', lambda program, module: (program, module))
    for name, module in wrapped.items():
        function = targets[name].split(':')[1]
        assert getattr(entry, function)() == (name, module)
        assert Path(REPO, *module.split('.')).with_suffix('.py').is_file()


@pytest.mark.ros
def test_ctrl_c_while_the_node_starts_never_prints_a_traceback():
    """The real node interrupted in its first moments (imports or main): no traceback."""
    pytest.importorskip('rclpy')
    proc = subprocess.Popen([sys.executable, '-c', 'import sys; print("start", flush=True); '
                             'from nodes.entry import energy_estimator; '
                             'sys.exit(energy_estimator())'],
                            env=_env(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == 'start'
    time.sleep(0.2)                 # inside the imports (about a second)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert 'Traceback' not in err + out
    assert proc.returncode in (0, 130), err
