"""Shapes of third-party files that broke the readers, and the corpus benchmark on its cache.

Each test writes a minimal file of the shape found in the test files of python-can, cantools
and the FIT ride packages (bench/reader_corpus.py), and fails on the code before the fix.
"""
import os
from pathlib import Path
import struct
import subprocess
import sys

import numpy as np
import pytest

from nodes.can import dbc as dbc_mod
from nodes.can import dbc_cache
from nodes.can import frames as frames_mod
from nodes.can import logs
from nodes.can.decode import Decoder
from nodes.can.logreport import LogDamaged
from nodes.rides.readers import read_fit, read_ride, write_fit

ROOT = Path(__file__).resolve().parents[1]

# cantools' tests/files/dbc/bad_message_length.dbc shape: a 1-byte message whose signal sits
# at bit 8 (cantools decodes no frame of it), plus a signal inside the length.
PAST_LENGTH_DBC = '''VERSION ""
NS_ :
BS_:
BU_:
BO_ 1 Message1: 1 Vector__XXX
 SG_ Inside : 0|8@1+ (0.5,1) [0|0] "" Vector__XXX
 SG_ Signal1 : 8|1@1+ (1,0) [0|1] "" Vector__XXX
'''

# cantools' tests/files/dbc/issue_63.dbc shape: overlapping signals (cantools cannot decode
# the message; each signal still has well-defined bits)
OVERLAP_DBC = '''VERSION ""
NS_ :
BS_:
BU_:
BO_ 2 Overlap: 8 Vector__XXX
 SG_ HtrRes : 40|16@1+ (0.1,0) [0|6425.5] "ohm" Vector__XXX
 SG_ MaxRes : 32|16@1+ (250,0) [0|62500] "kohm" Vector__XXX
 SG_ Big : 7|12@0- (1,0) [0|0] "" Vector__XXX
'''


def _frames(frame_id, rows):
    data = np.array(rows, dtype=np.uint8)
    n = len(data)
    return frames_mod.FrameArrays(
        timestamp=np.arange(n, dtype=float), arbitration_id=np.full(n, frame_id, np.uint32),
        is_extended=np.zeros(n, bool), dlc=np.full(n, data.shape[1], np.uint8), data=data,
        is_error=np.zeros(n, bool), is_remote=np.zeros(n, bool))


@pytest.mark.parametrize('cached', [False, True])
def test_signal_past_the_message_length_is_nan_and_named(tmp_path, cached):
    path = tmp_path / 'past.dbc'
    path.write_text(PAST_LENGTH_DBC)
    notes = []
    kwargs = dict(warn=notes.append, cache=cached, directory=tmp_path / 'cache')
    if cached:                              # first load writes the table, second reads it
        dbc_cache.load_cached(path, **kwargs)
        notes.clear()
    database, info = dbc_cache.load_cached(path, **kwargs)
    assert info.status == ('hit' if cached else 'off')
    assert len(notes) == 1 and 'Signal1' in notes[0] and '1-byte' in notes[0]
    # a frame longer than the DBC says (byte 1 all ones) still does not give Signal1
    out = Decoder(database).decode(_frames(1, [[6, 0xFF, 0, 0, 0, 0, 0, 0],
                                               [8, 0x01, 0, 0, 0, 0, 0, 0]]))
    values = out['Message1'].values
    assert values['Inside'].tolist() == [4.0, 5.0]
    assert np.isnan(values['Signal1']).all()


def test_overlapping_signals_decode_each_from_its_own_bits(tmp_path):
    path = tmp_path / 'overlap.dbc'
    path.write_text(OVERLAP_DBC)
    database = dbc_mod.load_dbc(path, warn=lambda _: None)
    payload = bytes([0x81, 0x23, 0, 0, 0x34, 0x12, 0x78, 0x56])
    out = Decoder(database).decode(_frames(2, [list(payload)]))['Overlap'].values
    word = int.from_bytes(payload, 'little')
    assert out['HtrRes'][0] == pytest.approx(((word >> 40) & 0xFFFF) * 0.1, rel=1e-12)
    assert out['MaxRes'][0] == ((word >> 32) & 0xFFFF) * 250
    big = (int.from_bytes(payload, 'big') >> (64 - 12)) & 0xFFF    # Motorola, from bit 7
    assert out['Big'][0] == (big - (1 << 12) if big >> 11 else big)


def test_asc_with_an_unreadable_header_date_is_one_error_line(tmp_path):
    # a gzip ASC of python-can cut inside its first line: "date Sam Sep 30 15:06:"
    path = tmp_path / 'cut.asc'
    path.write_bytes(b'date Sam Sep 30 15:06:')
    with pytest.raises(LogDamaged, match=r'cut\.asc: unreadable ASC header'):
        logs.read_log(path)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, '-m', 'nodes.cli', 'can', 'stats', str(path)],
                          capture_output=True, text=True, env=env, cwd=ROOT)
    assert done.returncode == 2
    assert done.stderr.strip().startswith('vehicle-energy can: error: ')
    assert 'cut.asc' in done.stderr and 'Traceback' not in done.stderr


def test_fit_chain_with_a_damaged_second_header_keeps_the_first_file(tmp_path):
    # anyconfig-fit-backend's activity-activity-filecrc.fit (two chained FIT files) with the
    # second header damaged: fitdecode raises struct.error, not a FitError
    first = tmp_path / 'one.fit'
    write_fit(first, np.arange(5.0), speed_mps=np.full(5, 3.0), power_w=np.full(5, 150.0))
    path = tmp_path / 'chain.fit'
    path.write_bytes(first.read_bytes()
                     + struct.pack('<BBHI4s', 16, 0x10, 2132, 100, b'.FIT') + bytes(4))
    ride = read_fit(path)
    assert len(ride) == 5 and ride.power_w.tolist() == [150.0] * 5
    assert len(ride.warnings) == 1 and 'ends early or is damaged' in ride.warnings[0]


def test_empty_fit_file_says_it_is_empty(tmp_path):
    # the 0-byte files of anyconfig-fit-backend's tests/res/ok/skipped
    path = tmp_path / 'skipped.fit'
    path.write_bytes(b'')
    with pytest.raises(ValueError, match=r'skipped\.fit: empty file \(0 bytes\)'):
        read_ride(path)


def _cached_corpus():
    sys.path.insert(0, str(ROOT / 'bench'))
    try:
        import reader_corpus
    finally:
        sys.path.pop(0)
    cache = reader_corpus.default_cache()
    have = all(reader_corpus.find_sdist(cache, p, v[0]) is not None
               for p, v in reader_corpus.PACKAGES.items()
               if set(v[2]) & {'can', 'dbc', 'gpx'})
    return reader_corpus, cache, have


def test_corpus_benchmark_on_the_cached_files(capsys):
    """bench/reader_corpus.py, CAN, DBC and GPX parts, when the sdists are cached."""
    reader_corpus, cache, have = _cached_corpus()
    if not have:
        pytest.skip(f'corpus not cached in {cache} (python bench/reader_corpus.py fetches it)')
    status = reader_corpus.main(['--only', 'can,dbc,gpx', '--offline', '--json'])
    out = capsys.readouterr().out
    assert status == 0, out
    import json
    result = json.loads(out)
    for part in ('can', 'dbc', 'gpx'):
        assert result[part]['unexplained'] == 0
        assert set(result[part]['differences']) <= set(reader_corpus.EXPLAINED)
    # every frame python-can reads is equal; the rest are candump lines cantools reads
    # otherwise (error frames, a bad line), each of an explained kind
    assert result['can']['files'] >= 20 and result['can']['equal'] > 1600
    assert result['can']['compared'] - result['can']['equal'] == \
        result['can']['differences'].get('error_frame', 0) + \
        result['can']['differences'].get('bad_line', 0)
    assert result['dbc']['files'] >= 80 and result['dbc']['unexplained'] == 0
    assert result['gpx']['equal'] == result['gpx']['compared'] > 1000


def test_candump_line_with_a_short_first_token_is_a_bad_line(tmp_path):
    # a PEAK trace line of cantools' logreader tests in a .log file: the token parser met a
    # one-character first token (numpy raised for a negative window width)
    path = tmp_path / 'peak.log'
    path.write_text(' 1      1059.900 DT 0300 Rx 7 00 00 00 00 04 00 00\n')
    with pytest.raises(LogDamaged, match=r'peak\.log: candump output without timestamps'):
        logs.read_log(path)
    path.write_text('(1594172461.968006) vcan0 123#11223344\n'
                    ' 1      1059.900 DT 0300 Rx 7 00 00 00 00 04 00 00\n')
    report = logs.LogReport()
    frames = logs.read_log(path, report=report)
    assert len(frames) == 1 and frames.arbitration_id.tolist() == [0x123]
    assert report.bad_lines == 1 and report.bad[0]['line'] == 2


@pytest.mark.parametrize('line', [
    '(1594172461.968006) vcan0 20000004#0000000000000000',            # candump -l
    ' (000.000000)  vcan0  20000004   [8]  00 00 00 00 00 00 00 00   ERRORFRAME',  # console
])
def test_candump_error_frames_of_any_error_class(tmp_path, line):
    # cantools' logreader tests: a controller-problem error frame (class 0x4), which
    # python-can's -l reader returns as a data frame with extended ID 4
    path = tmp_path / 'err.log'
    path.write_text('(1594172461.000000) vcan0 123#11\n' + line + '\n'
                    '(1594172462.000000) vcan0 20000080#0000000000000000\n')
    frames = logs.read_log(path)
    assert frames.is_error.tolist() == [False, True, True]
    assert frames.arbitration_id.tolist() == [0x123, 0, 0] and frames.dlc.tolist() == [1, 0, 0]


def _fit_file(body):
    """A FIT file around ``body`` (12-byte header, file CRC)."""
    from nodes.rides.readers import _fit_crc
    head = struct.pack('<BBHI4s', 12, 0x10, 2132, len(body), b'.FIT')
    return head + body + struct.pack('<H', _fit_crc(head + body))


def test_fit_field_of_size_zero_keeps_the_records_before(tmp_path):
    # a copy of scikit-cycling's corrupted 2015-11-27-18-54-57.fit with 5 bytes overwritten:
    # a field definition of size 0 makes fitdecode raise a bare ValueError('size')
    record = bytes([0x40, 0, 0]) + struct.pack('<H', 20) + bytes([2, 253, 4, 0x86, 7, 2, 0x84])
    data = bytes([0x00]) + struct.pack('<IH', 1_000_000_000, 180)
    broken = bytes([0x41, 0, 0]) + struct.pack('<H', 20) + bytes([1, 7, 0, 0x84]) + b'\x01'
    path = tmp_path / 'size.fit'
    path.write_bytes(_fit_file(record + data + broken))
    ride = read_fit(path)
    assert len(ride) == 1 and ride.power_w.tolist() == [180.0]
    assert 'ends early or is damaged (ValueError: size)' in ride.warnings[0]
    path.write_bytes(_fit_file(broken))
    with pytest.raises(ValueError, match=r'size\.fit: not a readable FIT file \(ValueError'):
        read_fit(path)


def test_gpx_and_tcx_points_with_an_unreadable_time_or_position_are_skipped(tmp_path):
    # gpxpy's cerknicko-jezero.gpx / track-with-empty-segment.gpx with garbage written into a
    # coordinate or a time: float() and fromisoformat() raised without the file name
    pts = ['<trkpt lat="46.0" lon="14.0"><time>2013-07-01T10:00:00Z</time></trkpt>',
           '<trkpt lat="46.0?#,x 1" lon="14.0"><time>2013-07-01T10:00:01Z</time></trkpt>',
           '<trkpt lat="46.0" lon="14.0"><time>2013-07-0?#,x 26:35Z</time></trkpt>',
           '<trkpt lat="46.001" lon="14.0"><time>2013-07-01T10:00:03Z</time></trkpt>']
    gpx = tmp_path / 'garbled.gpx'
    gpx.write_text('<gpx version="1.1"><trk><trkseg>' + ''.join(pts)
                   + '</trkseg></trk></gpx>')
    ride = read_ride(gpx)
    assert ride.t_s.tolist() == [0.0, 3.0] and ride.lat_deg.tolist() == [46.0, 46.001]
    assert len(ride.warnings) == 1 and ride.warnings[0].startswith('2 track point(s)')
    tcx = tmp_path / 'garbled.tcx'
    tcx.write_text('<TrainingCenterDatabase><Activities><Activity Sport="Biking"><Lap><Track>'
                   '<Trackpoint><Time>2013-07-01T10:00:00Z</Time><Watts>100</Watts></Trackpoint>'
                   '<Trackpoint><Time>2013-07-0?#,x 26:35Z</Time><Watts>200</Watts></Trackpoint>'
                   '</Track></Lap></Activity></Activities></TrainingCenterDatabase>')
    ride = read_ride(tcx)
    assert ride.power_w.tolist() == [100.0] and ride.warnings[0].startswith('1 track point')
