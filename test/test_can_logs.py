"""Every python-can log format reads back into frame arrays with absolute timestamps."""
import gzip
import shutil
import threading

import numpy as np
import pytest

can = pytest.importorskip('can')

from nodes.can import logs, synth  # noqa: E402
from nodes.can.dbc import load_dbc  # noqa: E402
from nodes.can.offline import decode_frames, decode_log  # noqa: E402
from nodes.can.signal_map import load_map  # noqa: E402
from conftest import CONFIG_DIR  # noqa: E402

CAN_DIR = CONFIG_DIR / 'can'
T0 = 1_700_000_000.25
#: Timestamp resolution of each format as python-can writes it [s]
#: (ASC: header date in ms, relative times in µs; TRC: 0.1 µs offsets, start in days).
RESOLUTION = {'.asc': 1.5e-3, '.blf': 1e-6, '.trc': 1e-3, '.log': 1e-6, '.csv': 1e-6}


def _messages():
    """A small mixed log: standard, extended, short, CAN FD-less payloads, error/remote frames."""
    msgs = [can.Message(timestamp=T0 + 0.01 * i, arbitration_id=0x100 + i % 5,
                        is_extended_id=False, data=bytes((i * 7 + k) % 256 for k in range(8)))
            for i in range(40)]
    msgs += [can.Message(timestamp=T0 + 0.005 + 0.01 * i, arbitration_id=0x18FEF100 | i,
                         is_extended_id=True, data=bytes([i, 255 - i, 3]))
             for i in range(10)]
    msgs.append(can.Message(timestamp=T0 + 0.5, arbitration_id=0x7FF, is_extended_id=False,
                            data=b''))
    msgs.append(can.Message(timestamp=T0 + 0.6, is_error_frame=True, arbitration_id=0))
    msgs.append(can.Message(timestamp=T0 + 0.7, arbitration_id=0x123, is_remote_frame=True,
                            dlc=4))
    return sorted(msgs, key=lambda m: m.timestamp)


def _write(path, messages):
    with can.Logger(str(path)) as writer:
        for msg in messages:
            writer.on_message_received(msg)


@pytest.mark.parametrize('suffix', ['.asc', '.blf', '.trc', '.log', '.csv'])
def test_format_round_trip_keeps_frames_and_absolute_time(tmp_path, suffix):
    messages = _messages()
    if suffix == '.trc':      # python-can's TRC writer cannot write error or remote frames
        messages = [m for m in messages if not (m.is_error_frame or m.is_remote_frame)]
    path = tmp_path / f'log{suffix}'
    _write(path, messages)
    frames = logs.read_log(path)
    data = [m for m in messages if not (m.is_error_frame or m.is_remote_frame)]
    got = ~(frames.is_error | frames.is_remote)
    assert len(frames) == len(messages)
    assert int(frames.is_error.sum()) == sum(m.is_error_frame for m in messages)
    np.testing.assert_array_equal(frames.arbitration_id[got], [m.arbitration_id for m in data])
    np.testing.assert_array_equal(frames.is_extended[got], [m.is_extended_id for m in data])
    np.testing.assert_array_equal(frames.dlc[got], [len(m.data) for m in data])
    for row, msg in zip(frames.data[got], data):
        assert bytes(row[:len(msg.data)]) == bytes(msg.data)
        assert not row[len(msg.data):].any()          # zero padding
    np.testing.assert_allclose(frames.timestamp, [m.timestamp for m in messages], rtol=0,
                               atol=RESOLUTION[suffix])
    assert frames.timestamp[0] > 1.6e9                 # absolute, not relative to the file


def test_gzip_compressed_asc_keeps_absolute_time(tmp_path):
    plain = tmp_path / 'log.asc'
    _write(plain, _messages())
    packed = tmp_path / 'log.asc.gz'
    with open(plain, 'rb') as src, gzip.open(packed, 'wb') as dst:
        shutil.copyfileobj(src, dst)
    a, b = logs.read_log(plain), logs.read_log(packed)
    np.testing.assert_array_equal(a.timestamp, b.timestamp)
    np.testing.assert_array_equal(a.data, b.data)
    assert b.timestamp[0] > 1.6e9


def test_mf4_round_trip(tmp_path):
    pytest.importorskip('asammdf')
    path = tmp_path / 'log.mf4'
    messages = [m for m in _messages() if not m.is_remote_frame]
    _write(path, messages)
    frames = logs.read_log(path)
    assert len(frames) == len(messages)
    np.testing.assert_allclose(frames.timestamp, [m.timestamp for m in messages], atol=1e-5)


def test_mf4_without_asammdf_is_a_clear_error(tmp_path):
    try:
        import asammdf  # noqa: F401
        pytest.skip('asammdf installed')
    except ImportError:
        pass
    path = tmp_path / 'log.mf4'
    path.write_bytes(b'MDF     4.10    ')
    with pytest.raises(ValueError, match='asammdf'):
        logs.read_log(path)


def test_unknown_format_and_missing_file(tmp_path):
    bad = tmp_path / 'log.xyz'
    bad.write_text('x')
    with pytest.raises(ValueError, match='unknown CAN log format'):
        logs.read_log(bad)
    with pytest.raises(FileNotFoundError):
        logs.read_log(tmp_path / 'missing.asc')


@pytest.mark.parametrize('suffix', ['.blf', '.log', '.asc'])
def test_decoded_topics_equal_from_file_and_from_frames(tmp_path, suffix):
    db = load_dbc(CAN_DIR / 'j1939_minimal.dbc')
    bound = load_map(CAN_DIR / 'j1939_map.yaml').bind(db)
    traffic = synth.j1939_drive(db, duration_s=3.0)
    path = tmp_path / f'drive{suffix}'
    _write(path, traffic.messages())
    direct = decode_frames(traffic.frames(), db, bound)
    from_file = decode_log(path, db, bound)
    assert from_file.counts.as_dict() == direct.counts.as_dict()
    for topic, (t, v) in direct.topics.items():
        np.testing.assert_array_equal(from_file.topics[topic][1], v)
        np.testing.assert_allclose(from_file.topics[topic][0], t, atol=RESOLUTION[suffix])


def test_unknown_short_and_garbage_frames_are_counted_not_fatal(tmp_path):
    db = load_dbc(CAN_DIR / 'ev_example.dbc')
    good = db.get_message_by_name('HV_BATTERY')
    payload = good.encode({'PackVoltage': 400.0, 'PackCurrent': -12.5, 'PackSoC': 50,
                           'PackTemp': 20, 'PackPowerLimit': 10})
    messages = [
        can.Message(timestamp=T0, arbitration_id=good.frame_id, is_extended_id=False,
                    data=payload),
        can.Message(timestamp=T0 + 0.1, arbitration_id=good.frame_id, is_extended_id=False,
                    data=payload[:5]),                                   # short
        can.Message(timestamp=T0 + 0.2, arbitration_id=0x555, is_extended_id=False,
                    data=b'\x01'),                                       # unknown
        can.Message(timestamp=T0 + 0.3, arbitration_id=0x555, is_extended_id=False,
                    data=b''),                                           # unknown, empty
        can.Message(timestamp=T0 + 0.35, arbitration_id=good.frame_id, is_extended_id=True,
                    data=payload),                                       # same id, 29-bit
        can.Message(timestamp=T0 + 0.4, is_error_frame=True, arbitration_id=0),
    ]
    path = tmp_path / 'garbage.blf'
    _write(path, messages)
    result = decode_log(path, db)
    counts = result.counts.as_dict()
    assert counts['frames'] == 6
    assert counts['decoded_frames'] == 1
    assert counts['short_frames'] == 1
    assert counts['error_frames'] == 1
    assert counts['unknown_ids'] == {'0x555': 2, f'0x{good.frame_id:08X}': 1}
    assert result.decoded['HV_BATTERY'].values['PackCurrent'].tolist() == [-12.5]


def _j1939_drive_log(tmp_path):
    """A 6 s synthetic J1939 drive written as a candump log: (db, bound map, traffic, path)."""
    db = load_dbc(CAN_DIR / 'j1939_minimal.dbc')
    bound = load_map(CAN_DIR / 'j1939_map.yaml').bind(db)
    traffic = synth.j1939_drive(db, duration_s=6.0)
    path = tmp_path / 'drive.log'
    _write(path, traffic.messages())
    return db, bound, traffic, path


def test_chunked_log_decoding_equals_one_batch(tmp_path):
    db, bound, traffic, path = _j1939_drive_log(tmp_path)
    whole = decode_frames(traffic.frames(), db, bound)
    chunked = decode_log(path, db, bound, chunk_frames=53)       # cuts BAM transfers
    assert chunked.counts.as_dict() == whole.counts.as_dict()
    summary = chunked.summary()
    assert summary.pop('bad_lines') == 0
    assert summary.pop('log_read')['frames'] == len(traffic.frames())
    assert summary == whole.summary()
    for name, msg in whole.decoded.items():
        for signal, values in msg.values.items():
            np.testing.assert_array_equal(chunked.decoded[name].values[signal], values)
    for topic, (t, v) in whole.topics.items():
        np.testing.assert_array_equal(chunked.topics[topic][1], v)


def test_channel_filter(tmp_path):
    messages = [can.Message(timestamp=T0 + i * 0.01, arbitration_id=0x100 + i,
                            is_extended_id=False, data=bytes(8), channel=i % 2)
                for i in range(10)]
    path = tmp_path / 'two.blf'
    _write(path, messages)
    both = logs.read_log(path)
    one = logs.read_log(path, channel=1)
    assert len(both) == 10
    assert len(one) == 5
    assert set(one.arbitration_id.tolist()) == {0x101, 0x103, 0x105, 0x107, 0x109}


def test_threaded_reading_equals_serial_and_hands_over_the_readers_errors(tmp_path):
    """``decode_log`` reads in a worker thread one block ahead; nothing else changes."""
    from nodes.can import textlog
    from nodes.can.offline import prefetch
    db, bound, traffic, path = _j1939_drive_log(tmp_path)
    with open(path, 'a') as handle:
        handle.write('(1700000000.5) can0 garbled\n')
    saved = textlog.BLOCK_BYTES
    textlog.BLOCK_BYTES = 4096                              # many blocks, many hand-overs
    try:
        serial = decode_log(path, db, bound, chunk_frames=97, threads=False)
        threaded = decode_log(path, db, bound, chunk_frames=97)
    finally:
        textlog.BLOCK_BYTES = saved
    assert threaded.summary() == serial.summary()
    assert threaded.log.bad_lines == 1
    for topic, (t, v) in serial.topics.items():
        np.testing.assert_array_equal(threaded.topics[topic][0], t)
        np.testing.assert_array_equal(threaded.topics[topic][1], v)

    def failing():
        yield 1
        yield 2
        raise ZeroDivisionError('reader failed')
    got = []
    with pytest.raises(ZeroDivisionError, match='reader failed'):
        for item in prefetch(failing()):
            got.append(item)
    assert got == [1, 2]
    produced = []

    def endless():
        k = 0
        while True:
            produced.append(k)
            yield k
            k += 1
    items = prefetch(endless(), depth=2)
    assert [next(items), next(items)] == [0, 1]
    items.close()                                           # the consumer stops early
    assert all(t.name != 'can-log-reader' for t in threading.enumerate())
    assert len(produced) <= 6                               # the worker stopped as well
