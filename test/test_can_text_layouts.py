"""TRC lines read by the layout of their prefix, CSV base64 read into words: equal python-can."""
import base64

import numpy as np

import pytest

can = pytest.importorskip('can')

from nodes.can import fixedcols, logs, textlog, trc  # noqa: E402
from nodes.can.logreport import LogReport  # noqa: E402
from nodes.can.textscan import Lines  # noqa: E402
from helpers import write_can_log  # noqa: E402

FIELDS = ('timestamp', 'arbitration_id', 'is_extended', 'dlc', 'data', 'is_error', 'is_remote')


def _traffic(seed, n):
    """Standard and extended identifiers, every classic length, times over four decades."""
    rng = np.random.default_rng(seed)
    out, t = [], 1_700_000_000.0
    for i in range(n):
        ext = rng.random() < 0.3
        t += float(rng.random()) * (2e-4 if i < 300 else 2e-3)
        out.append(can.Message(timestamp=t, is_extended_id=ext,
                               arbitration_id=int(rng.integers(0, 1 << (29 if ext else 11))),
                               data=rng.integers(0, 256, int(rng.integers(0, 9)))
                               .astype(np.uint8).tobytes(), channel=0))
    return out


def _frames(path, report=None):
    return logs.read_log_channels(path, LogReport() if report is None else report)


def _assert_frames_equal(got, ref):
    width = max(ref.width, got.width)
    got, ref = got.widened(width), ref.widened(width)
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(got, field), getattr(ref, field), err_msg=field)


@pytest.mark.parametrize('block_bytes', [3000, 1 << 20])
def test_trc_prefix_layouts_equal_python_can(tmp_path, monkeypatch, block_bytes):
    monkeypatch.setattr(textlog, 'BLOCK_BYTES', block_bytes)
    monkeypatch.setattr(textlog, 'READER_THREADS', 1)
    path = write_can_log(tmp_path / 'mixed.trc', _traffic(4, 2500))
    ref, ref_channel = logs.python_can_frames(path)
    report = LogReport()
    got, channel = _frames(path, report)
    _assert_frames_equal(got, ref)
    assert list(channel) == list(ref_channel)
    assert report.bad_lines == 0 and report.per_line == 0


def test_trc_prefix_layouts_read_every_length_of_a_block(tmp_path):
    # classic data lines (standard and extended identifiers, 0 to 8 bytes, a time gaining
    # a digit) are read by the prefix layouts, lines without data too
    messages = _traffic(5, 1500)
    path = write_can_log(tmp_path / 'one.trc', messages)
    text = path.read_bytes().splitlines(True)
    first = next(i for i, line in enumerate(text) if not line.startswith(b';'))
    block = b''.join(text[first + 1100:])
    state = trc._State(path.read_bytes(), LogReport())
    lines = Lines(block)
    ok = np.zeros(len(lines), dtype=bool)
    parts = []
    left = trc._prefix_layouts(lines, 0, state, parts, ok)
    no_data = [i for i, m in enumerate(messages[1100:]) if len(m.data) == 0]
    # every line but those of layouts with too few rows for a matrix
    assert ok[no_data].sum() > len(no_data) // 2
    assert len(left) < 2 * fixedcols.MIN_ROWS
    assert len(parts) >= 3                  # 4- and 8-digit standard and extended identifiers
    assert not ok[left].any() and ok.sum() == len(lines) - len(left)
    got = textlog.concat_rows(parts)
    want = [m for i, m in enumerate(messages[1100:]) if ok[i]]
    assert got.line.tolist() == np.flatnonzero(ok).tolist()
    assert got.arbitration_id.tolist() == [m.arbitration_id for m in want]
    assert got.is_extended.tolist() == [m.is_extended_id for m in want]
    assert got.dlc.tolist() == [len(m.data) for m in want]
    assert [bytes(r[:len(m.data)]) for r, m in zip(got.data, want)] == [m.data for m in want]
    assert not any(r[len(m.data):].any() for r, m in zip(got.data, want))


def test_trc_damaged_lines_of_a_prefix_layout_are_bad_lines(tmp_path):
    messages = _traffic(6, 600)
    path = write_can_log(tmp_path / 'bad.trc', messages)
    text = path.read_text().splitlines(True)
    first = next(i for i, line in enumerate(text) if not line.startswith(';'))
    eight = [i for i, m in enumerate(messages) if len(m.data) == 8 and i > 350]
    four = [i for i, m in enumerate(messages) if len(m.data) == 4 and i > 350]
    bad = {}
    k = first + eight[0]                    # a data digit that is not hex
    bad[k] = text[k][:-6] + 'G' + text[k][-5:]
    k = first + eight[1]                    # the blank between two data bytes replaced
    bad[k] = text[k][:-4] + 'x' + text[k][-3:]
    k = first + four[0]                     # a blank in place of a digit of the time
    bad[k] = text[k][:16] + ' ' + text[k][17:]
    k = first + eight[2]                    # lowercase hex: python-can reads it
    lower = text[k][:-24] + text[k][-24:].lower()
    for i, line in bad.items():
        text[i] = line
    text[k] = lower
    path.write_text(''.join(text))
    report = LogReport()
    got, _ = _frames(path, report)
    # the reference: python-can's line code on every line it can parse
    state = trc._State(path.read_bytes(), LogReport())
    want, numbers = [], []
    for number, line in enumerate(text, 1):
        if number <= first:
            continue
        try:
            msg = state.parse(line)
        except ValueError:
            numbers.append(number)
            continue
        if msg is not None:
            want.append(msg)
    assert [b['line'] for b in report.bad] == numbers
    assert numbers == sorted(i + 1 for i in bad)
    from nodes.can import frames as frames_mod
    _assert_frames_equal(got, frames_mod.from_messages(want))
    at = eight[2] - sum(i - first < eight[2] for i in bad)
    assert got.data[at].tobytes() == messages[eight[2]].data


def _csv(path, rows):
    path.write_text('timestamp,arbitration_id,extended,remote,error,dlc,data\n'
                    + ''.join(f'{r}\n' for r in rows))
    return path


def test_csv_base64_words_equal_python_can(tmp_path):
    rng = np.random.default_rng(7)
    rows = []
    for i in range(3000):
        n = int(rng.integers(0, 9))
        data = base64.b64encode(rng.integers(0, 256, n).astype(np.uint8).tobytes()).decode()
        ext, remote = int(rng.random() < 0.3), int(rng.random() < 0.05)
        rows.append(f'{1700000000 + i * 0.001:.6f},0x{int(rng.integers(0, 2048)):x},'
                    f'{ext},{remote},0,{n},{data}')
    path = _csv(tmp_path / 'b64.csv', rows)
    ref, _ = logs.python_can_frames(path)
    report = LogReport()
    got, _ = _frames(path, report)
    _assert_frames_equal(got, ref)
    assert report.per_line == 0 and report.bad_lines == 0


@pytest.mark.parametrize('data', ['AQID*A==', 'AQ==AQID', 'AQI', 'AQIDBA=A', '=AQIDBA', 'A==='])
def test_csv_odd_base64_goes_to_python_can(tmp_path, data):
    # a field the word decoder does not take is python-can's: decoded by its line code, or
    # a bad line with its number when that raises
    rows = [f'{1700000000 + i * 0.01:.2f},0x10{i % 10},0,0,0,8,AQIDBAUGBwg=' for i in range(60)]
    rows[40] = f'1700000000.40,0x10,0,0,0,4,{data}'
    path = _csv(tmp_path / 'odd.csv', rows)
    report = LogReport()
    got, _ = _frames(path, report)
    try:
        want = base64.b64decode(data)
    except ValueError:
        want = None
    if want is None:
        assert [b['line'] for b in report.bad] == [42]
        assert len(got) == 59
    else:
        assert report.bad_lines == 0
        assert got.data[40, :got.dlc[40]].tobytes() == want[:got.dlc[40]]
        assert int(got.dlc[40]) == min(len(want), 4) if want else int(got.dlc[40]) == 0
    assert got.data[0].tobytes() == bytes(range(1, 9))
