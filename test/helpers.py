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


def write_lines(path, lines, *changes):
    """Write ``lines`` (a line each, a final newline) to ``path``; return it.

    ``changes``: dicts line index → new text (the damaged lines, the unusual ones), applied
    to ``lines`` in place first.
    """
    for change in changes:
        for k, line in change.items():
            lines[k] = line
    path.write_text('\n'.join(lines) + '\n')
    return path


def tail_messages(n=100, **fields):
    """``n`` CAN messages 1 µs apart, identifier 0x123, data byte = index modulo 256.

    Eight data bytes each, the last one byte: a log of them ends with a line shorter than
    the fixed path's window. ``fields``: more Message arguments (``is_extended_id``).
    """
    import can
    return [can.Message(timestamp=1_700_000_000 + i * 1e-6, arbitration_id=0x123,
                        data=bytes([i % 256] * (8 if i < n - 1 else 1)), channel=0, **fields)
            for i in range(n)]


def assert_last_line_read(got, report, taken, n=100, byte=99):
    """All ``n`` lines read by the fixed path, the last one's single data ``byte`` right."""
    assert report.bad_lines == 0 and fixed_path_count(taken) == n
    assert got.data[-1].tolist() == [byte, 0, 0, 0, 0, 0, 0, 0] and got.dlc[-1] == 1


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


def fixed_rows_fixture(module):
    """A pytest fixture ``fixed_rows``: :func:`spy_fixed_path` of ``module`` for each test."""
    import pytest

    @pytest.fixture
    def fixed_rows(monkeypatch):
        """List of the frames (FastRows) the fixed path read, per call."""
        return spy_fixed_path(monkeypatch, module)
    return fixed_rows


def fixed_path_count(taken):
    """Lines the fixed-offset path read (:func:`spy_fixed_path`'s list)."""
    return sum(len(r.line) for r in taken)


def assert_every_length_and_width(taken):
    """The fixed path read every classic length 0-8 and both identifier widths.

    ``taken``: :func:`spy_fixed_path`'s list.
    """
    dlc = np.concatenate([r.dlc for r in taken])
    ext = np.concatenate([r.is_extended for r in taken])
    assert sorted(set(dlc.tolist())) == list(range(9)) and ext.any() and not ext.all()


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


def online_steps(pt, t, v, s, n=None):
    """Online estimator steps over (the first ``n`` samples of) a profile.

    Returns (the output rows, the estimator).
    """
    from energy_models import OnlineEstimator
    est = OnlineEstimator(pt)
    rows = [est.step(t[k], v[k], s[k]).outputs for k in range(len(t) if n is None else n)]
    return [r for r in rows if r is not None], est


def assert_same_rows(a, b):
    """The same output rows: names in the same order, of the same types, values bit for bit."""
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert [(k, type(val)) for k, val in x.items()] == [(k, type(val)) for k, val in y.items()]
        assert x == y


def numba_or_skip(kernel):
    """Skip the test unless the kernels of module ``kernel`` compile (Numba installed)."""
    import pytest
    if not kernel.warm_up():
        pytest.skip('Numba not available')


def assert_fused_step_equals_chain(kernel, make, profile, python, monkeypatch):
    """The fused step of kernel module ``kernel`` = the element-wise chain, bit for bit.

    ``make()``: a new powertrain; ``profile``: (t, v, slope). ``python``: the kernel runs as
    Python (its compiled kernels removed), else compiled (the test is skipped without
    Numba). Every interval must take the kernel, compiled or not as asked; the rows
    (:func:`assert_same_rows`), the state file and the summary equal the chain's
    (``fused = False``). Returns (the chain's rows, the chain's powertrain) for the case's
    own checks.
    """
    import json
    if not python:
        numba_or_skip(kernel)
    chain = make()
    chain.fused = False
    a, ea = online_steps(chain, *profile)
    if python:
        monkeypatch.setattr(kernel, '_COMPILED', dict.fromkeys(kernel.KERNELS))
    fused = make()
    fused._online_key = lambda: None        # the powertrain's own step (not the vectors')
    calls = []
    real = fused._run_step
    fused._run_step = lambda *x: calls.append(x[1]) or real(*x)
    b, eb = online_steps(fused, *profile)
    assert len(calls) == len(b) and set(calls) == {not python}    # every interval, kernel
    assert_same_rows(a, b)
    assert json.dumps(ea.state.to_dict()) == json.dumps(eb.state.to_dict())
    assert ea.summary() == eb.summary()
    assert_vector_steps_equal(a, ea, make, profile, not python, monkeypatch)
    return a, chain


def assert_vector_steps_equal(rows, est, make, profile, compiled, monkeypatch):
    """The online step on preallocated vectors = ``rows`` and ``est`` (the chain's) bit for bit.

    ``compiled``: every interval must take the vectors' compiled call
    (:class:`energy_models.step_vectors.StepVectors`), else none may. Compares the rows
    (:func:`assert_same_rows`), the state file, the summary and the totals.
    """
    import json
    from energy_models import step_vectors
    runs = []
    real = step_vectors.StepVectors.run
    monkeypatch.setattr(step_vectors.StepVectors, 'run',
                        lambda self, *x: runs.append(1) or real(self, *x))
    c, ec = online_steps(make(), *profile)
    monkeypatch.setattr(step_vectors.StepVectors, 'run', real)
    assert len(runs) == (len(c) if compiled else 0)
    assert_same_rows(rows, c)
    assert json.dumps(est.state.to_dict()) == json.dumps(ec.state.to_dict())
    assert est.summary() == ec.summary()
    assert list(est.state.totals.items()) == list(ec.state.totals.items())


def assert_batch_loop_equals_step_and_chain(pt, profile):
    """The batch's compiled loop = the fused steps bit for bit; = the numpy batch to 1e-12.

    ``profile``: (t, v, slope). The batch must take ``pt._run_rows``; its outputs equal the
    online steps' rows (the int8 source codes against the steps' ints), and the element-wise
    batch (``fused = False``) has the same outputs in the same order and dtypes. Returns
    (the loop's result, the element-wise result, the estimator after the steps) for the
    state checks.
    """
    from energy_models import simulate
    calls = []
    real = pt._run_rows
    pt._run_rows = lambda *x: calls.append(1) or real(*x)
    fused = simulate(pt, *profile)
    del pt._run_rows
    assert calls
    rows, est = online_steps(pt, *profile)
    assert set(fused.outputs) == set(rows[0])
    for key, arr in fused.outputs.items():
        col = np.array([r[key] for r in rows])
        assert arr.dtype == col.dtype or (arr.dtype == np.int8 and col.dtype.kind == 'i'), key
        np.testing.assert_array_equal(arr, col, err_msg=key)
    pt.fused = False
    chain = simulate(pt, *profile)
    assert list(chain.outputs) == list(fused.outputs)
    for key, arr in chain.outputs.items():
        assert arr.dtype == fused.outputs[key].dtype, key
        np.testing.assert_allclose(fused.outputs[key], arr, rtol=1e-12, atol=1e-9, err_msg=key)
    return fused, chain, est


def assert_measured_and_wind_take_the_chain(pt, v0, v1, measured, output, source):
    """A plain interval (``v0`` → ``v1`` m/s in 1 s) takes ``pt``'s kernel; others do not.

    With ``measured`` (one name: value) the element-wise chain runs and publishes the value
    as ``output`` with ``source`` = measured power; a wind profile also takes the chain.
    Returns (the plain interval, the initial state) for the case's own checks.
    """
    from energy_models.profile import intervals, one_interval
    from energy_models.vehicle import SOURCE_MEASURED_POWER
    state = pt.initial_state()
    plain = one_interval(0.0, v0, 0.0, 1.0, v1, 0.0)
    assert pt._fused(plain, state) is not None
    iv = one_interval(0.0, v0, 0.0, 1.0, v1, 0.0, measured)
    assert pt._fused(iv, state) is None
    out, _ = pt.run(iv, state)
    assert out[output] == next(iter(measured.values()))
    assert out[source] == SOURCE_MEASURED_POWER
    wind = intervals(np.arange(5.0), np.full(5, v0), wind_mps=np.full(5, 2.0))
    assert pt._fused(wind, state) is None
    return plain, state


def assert_fused_runs_as_python_without_numba(kernel, config, cycle_name, scale=1.0, n=400):
    """``VEHICLE_ENERGY_NUMBA=0`` (a subprocess): Numba not imported, no compiled kernel.

    The first ``n`` online steps of ``config`` on ``cycle_name`` (speeds × ``scale``) take
    the fused step of kernel module ``kernel`` as Python on every interval and give the
    element-wise chain's rows.
    """
    code = (
        f'from energy_models import {kernel.__name__.rsplit(".", 1)[1]} as k, jit\n'
        'from helpers import cycle, online_steps, powertrain\n'
        'assert jit.numba_module() is None and k.compiled(k.KERNELS[0]) is None\n'
        'import sys; assert "numba" not in sys.modules\n'
        f't, v, s = cycle("{cycle_name}")\n'
        f'profile = (t, {scale!r} * v, s)\n'
        'rows, calls = [], []\n'
        'for fused in (True, False):\n'
        f'    pt = powertrain("{config}"); pt.fused = fused\n'
        '    real = pt._run_step\n'
        '    pt._run_step = lambda *x: calls.append(x[1]) or real(*x)\n'
        f'    rows.append(online_steps(pt, *profile, n={n})[0])\n'
        'assert rows[0] == rows[1] and len(calls) == len(rows[0]) and set(calls) == {False}\n'
        'print("ok")\n')
    run_without_numba(code)


def assert_fused_python_batch_equal(config, profile, n, monkeypatch):
    """Fused (compiled) step = the step in Python (``fused`` off) = the batch, over ``n``.

    ``config``: the :func:`powertrain` arguments; ``profile``: (t, v, slope). The rows of
    the two online paths are equal with the same value types, the batch's outputs equal them
    to 1e-12. Returns (the fused step's rows, the batch's outputs) for the case's own checks.
    """
    from energy_models import OnlineEstimator, simulate
    t, v, s = profile
    runs = []
    for python in (False, True):
        if python:
            monkeypatch.setattr(type(powertrain(*config)), 'fused', False)
        est = OnlineEstimator(powertrain(*config))
        runs.append([est.step(t[k], v[k], s[k]).outputs for k in range(n)][1:])
    for a, b in zip(*runs):
        assert a == b
        assert [(k, type(x)) for k, x in a.items()] == [(k, type(x)) for k, x in b.items()]
    batch = simulate(powertrain(*config), t[:n], v[:n], s[:n]).outputs
    for key in runs[0][0]:
        got = np.array([row[key] for row in runs[0]], dtype=float)
        np.testing.assert_allclose(np.asarray(batch[key], dtype=float), got, rtol=1e-12,
                                   atol=1e-9, err_msg=key)
    return runs[0], batch


def latency_row(config, p99, seq=0, rnd=0, rate=100.0, last=None, stalls=0, lost=0):
    """A result row of ``bench_node_latency.run_case`` with the fields its summaries read."""
    r = {'config': config, 'rate_hz': rate, 'executor': 'single', 'round': rnd, 'seq': seq,
         'input_reliability': 'best_effort (default)', 'lost': lost,
         'latency_p99_us': float(p99), 'latency_median_us': 500.0, 'driver_stalls': stalls,
         'load_average_1min': [0.2, 0.2], 'last_topic': None}
    if last is not None:
        r.update(last_topic='battery/state', last_latency_p99_us=float(last))
    return r
