"""Small shared helpers for the tests (configs, cycles, CAN logs)."""
import numpy as np

from energy_models import build_powertrain
from nodes.common.config import load_config
from nodes.common.cycles import load_cycle


def powertrain(name, *overrides):
    """Powertrain of a bundled config with ``key=value`` overrides."""
    return build_powertrain(load_config(name, list(overrides)))


def cycle(name):
    """(t, v, slope) of a bundled cycle."""
    _, t, v, s = load_cycle(name)
    return t, v, s


def ramp_profile(n=200, dt=0.5, seed=0):
    """A random but smooth speed profile with stops, accelerations and braking [m/s]."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    a = np.convolve(rng.normal(0, 0.8, n), np.ones(8) / 8, mode='same')
    v = np.clip(np.cumsum(a) * dt + 8.0, 0.0, 35.0)
    v[:5] = 0.0
    v[-5:] = 0.0
    return t, v


def write_can_log(path, messages):
    """Write ``messages`` with python-can's writer for the suffix of ``path``; return it."""
    import can
    with can.Logger(str(path)) as writer:
        for msg in messages:
            writer.on_message_received(msg)
    return path


#: Frame array fields compared between a reader and python-can's messages.
CAN_FRAME_FIELDS = ('timestamp', 'arbitration_id', 'is_extended', 'dlc', 'data', 'is_error',
                    'is_remote')


def spy_fixed_path(monkeypatch, module):
    """Spy on ``module._fixed`` (a text reader's fixed-offset path): the FastRows it read."""
    taken = []
    fixed = module._fixed

    def spy(*args):
        got = fixed(*args)
        assert len(got[0].line) == int(got[1].sum())
        taken.append(got[0])
        return got
    monkeypatch.setattr(module, '_fixed', spy)
    return taken


def fixed_path_count(taken):
    """Lines the fixed-offset path read (:func:`spy_fixed_path`'s list)."""
    return sum(len(r.line) for r in taken)


def assert_frames_equal(got, want):
    """Two frame arrays equal in every field of :data:`CAN_FRAME_FIELDS`."""
    width = max(want.width, got.width)
    want, got = want.widened(width), got.widened(width)
    for field in CAN_FRAME_FIELDS:
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)


def read_like_reference(path, want_msgs, want_bad):
    """Read ``path`` with the product's reader and compare with python-can's reading.

    ``want_msgs``: python-can's messages of the file, ``want_bad``: the line numbers its line
    code rejects. Checks the bad-line count and numbers, every frame field and the channels;
    returns (frames, channels, report).
    """
    from nodes.can import frames as frames_mod, logs
    from nodes.can.logreport import LogReport
    report = LogReport()
    got, channels = logs.read_log_channels(path, report)
    assert report.bad_lines == len(want_bad)
    assert [b['line'] for b in report.bad] == want_bad[:len(report.bad)]
    want = frames_mod.from_messages(want_msgs)
    assert len(got) == len(want)
    assert_frames_equal(got, want)
    assert channels.tolist() == [m.channel for m in want_msgs]
    return got, channels, report


def run_without_numba(code):
    """Run Python ``code`` in a subprocess with ``VEHICLE_ENERGY_NUMBA=0``; it must print ok."""
    import os
    import subprocess
    import sys
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, VEHICLE_ENERGY_NUMBA='0',
               PYTHONPATH=os.pathsep.join([root, os.path.join(root, 'test')]))
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                         cwd=root, check=False, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'ok'


def steps_with_restart(pt, t, v, s, state_cls, at=300):
    """Online steps over a profile, the estimator restarted from its JSON state at ``at``.

    Returns (the output rows, the last estimator).
    """
    import json
    from energy_models import OnlineEstimator
    from energy_models.estimator import EstimatorState
    est = OnlineEstimator(pt)
    rows = []
    for k in range(len(t)):
        if k == at:
            saved = json.loads(json.dumps(est.state.to_dict()))
            est = OnlineEstimator(pt, EstimatorState.from_dict(saved, state_cls))
        r = est.step(t[k], v[k], s[k])
        if r.outputs is not None:
            rows.append(r.outputs)
    return rows, est
