"""Damaged and third-party-shaped bags, written here with rosbags (no corpus, no network).

Each test fails on the reader before this round's fixes: ROS 1 bags had every connection
skipped; a damaged SQLite page or zstd frame gave a traceback; a cut file was refused whole
(MCAP) or read with the page it ends in zero-filled (SQLite: other values, silently); a
message-compressed storage file read without metadata.yaml gave undecodable speeds. The
standard checked: a damaged record costs that record, every lost message is counted in
``bag_report.messages_lost`` and named in a note, errors are one line with exit 2, and
nothing is written next to the input. Independent check of what is read: the distance is
the trapezoid of the speeds written, over the stamps read.
"""
import json
from pathlib import Path
import shutil
import sqlite3

import numpy as np
import pytest

pytest.importorskip('rosbags')

from bench import bag_corpus as bc  # noqa: E402
from nodes.bags import bag_io  # noqa: E402

N = bc.N


def _listing(path):
    return bc._listing(path)


def _evaluate(path, *extra):
    """``vehicle-energy evaluate PATH --json`` in-process: (code, document or None, stderr)."""
    before = _listing(path)
    code, out, err = bc.run_evaluate(path, extra=extra)
    assert 'Traceback' not in err, err
    assert _listing(path) == before, 'the evaluation wrote next to its input'
    if code == 0:
        return code, json.loads(out), err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len([ln for ln in lines if 'error:' in ln]) == 1, err
    return code, None, err


def _float64_bag(path, n=N, storage='sqlite3', compression=None):
    """``/vehicle/speed`` and ``/vehicle/slope`` (Float64) at 10 Hz, via the bag writer."""
    t_ns, speed, slope, _ = bc._profile(n)
    with bag_io.BagWriter(path, storage, compression=compression) as w:
        w.write_series([('/vehicle/slope', bag_io.FLOAT64, t_ns - 20_000_000,
                         bag_io.encode_float64(slope)),
                        ('/vehicle/speed', bag_io.FLOAT64, t_ns, bag_io.encode_float64(speed))])
    return path, t_ns, speed


def _distance(t_ns, speed):
    t = (np.asarray(t_ns) - t_ns[0]) / 1e9
    return float(np.sum((speed[1:] + speed[:-1]) / 2.0 * np.diff(t)))


def _lost_ok(doc, total):
    rep = doc['bag_report']
    assert rep['messages_lost'] == total - rep['messages_read'], rep
    assert any(f'{rep["messages_lost"]} of the {total} messages' in n
               for n in rep['notes']), rep['notes']
    return rep


@pytest.mark.parametrize('compression', [None, 'lz4'])
def test_ros1_bag_is_read_like_rosbags(tmp_path, compression):
    path = bc.write_rosbags1(tmp_path / 'drive.bag',
                             bc._series('float64', 'imu', ('torque',)), compression)
    ref = bc.raw_read(path)
    ours, notes = bc.ours_read(path)
    assert not [n for n in notes if n.startswith('skipped topic')], notes
    assert set(ours) == set(ref)
    for topic, r in ref.items():
        assert ours[topic]['t'] == r['t'], topic
        assert bc._within_ulp(ours[topic]['values'], r['values']), topic
    code, doc, err = _evaluate(path)
    assert code == 0, err
    assert doc['bag_report']['samples_used'] == N
    assert doc['distance_m'] == pytest.approx(bc.expected_distance(path), rel=1e-6)


def test_ros1_odometry_and_custom_type(tmp_path):
    path = bc.write_rosbags1(tmp_path / 'odom.bag', bc._series('odometry', 'float64',
                                                               ('wheel',)))
    code, doc, err = _evaluate(path)
    assert code == 0, err
    assert doc['bag_report']['samples_used'] == N
    assert doc['distance_m'] == pytest.approx(bc.expected_distance(path), rel=1e-6)


def test_cut_mcap_without_summary_read_to_the_cut(tmp_path):
    path, t_ns, speed = _float64_bag(tmp_path / 'cut', storage='mcap')
    mcap = bag_io.bag_paths(path)[0]
    raw = mcap.read_bytes()
    mcap.write_bytes(raw[:int(len(raw) * 0.6)])
    code, doc, err = _evaluate(path)
    assert code == 0, err
    rep = _lost_ok(doc, 2 * N)
    assert 0 < rep['messages_read'] < 2 * N
    assert any('is damaged' in n and 'bytes are cut' in n for n in rep['notes'])
    k = rep['samples_used']
    assert doc['distance_m'] == pytest.approx(_distance(t_ns[:k], speed[:k]), rel=1e-6)


def _mcap_records(data, start=8):
    """(opcode, offset, end) of the records of an MCAP byte string from ``start``."""
    out, off = [], start
    while off + 9 <= len(data):
        end = off + 9 + int.from_bytes(data[off + 1:off + 9], 'little')
        out.append((data[off], off, end))
        if data[off] == 0x02:
            break
        off = end
    return out


def test_mcap_damaged_record_costs_the_rest_of_its_chunk_only(tmp_path):
    n = 60_000                  # 3 chunks of 1 MiB (uncompressed, no CRC: rosbags' writer)
    path, t_ns, speed = _float64_bag(tmp_path / 'chunks', n=n, storage='mcap')
    mcap = bag_io.bag_paths(path)[0]
    blob = bytearray(mcap.read_bytes())
    chunks = [(o, e) for op, o, e in _mcap_records(blob) if op == 0x06]
    assert len(chunks) >= 3
    o, e = chunks[1]
    n_comp = int.from_bytes(blob[o + 9 + 28:o + 9 + 32], 'little')
    inner = o + 9 + 40 + n_comp                       # first record inside the chunk
    recs = _mcap_records(blob[:e], inner)
    op, r_off, _ = recs[len(recs) // 2]               # a Message in the middle: its length
    assert op == 0x05
    blob[r_off + 1:r_off + 9] = (2**40).to_bytes(8, 'little')
    mcap.write_bytes(bytes(blob))
    code, doc, err = _evaluate(path)
    assert code == 0, err
    rep = _lost_ok(doc, 2 * n)
    lost = rep['messages_lost']
    assert 0 < lost < len(recs)                        # less than the damaged chunk holds
    assert rep['samples_used'] < n and rep['samples_used'] > n - len(recs)
    ours, _ = bc.ours_read(path)
    assert ours['/vehicle/speed']['t'][-1] == t_ns[-1]   # the chunks after it are read


def _damage_page(db, frac=0.6):
    """Zero the first table leaf page (type 0x0D) from ``frac`` of a .db3 (a bad sector)."""
    blob = bytearray(db.read_bytes())
    page = int.from_bytes(blob[16:18], 'big')
    at = (int(len(blob) * frac) // page) * page
    while blob[at] != 0x0D:
        at += page
    blob[at:at + page] = bytes(page)
    db.write_bytes(bytes(blob))
    return page


def test_sqlite_damaged_page_costs_its_rows(tmp_path):
    n = 5000
    path, t_ns, speed = _float64_bag(tmp_path / 'page', n=n)
    page = _damage_page(bag_io.bag_paths(path)[0])
    code, doc, err = _evaluate(path)
    assert code == 0, err
    rep = _lost_ok(doc, 2 * n)
    assert 0 < rep['messages_lost'] <= 2 * page // 20    # rows of one page (>= 20 B each)
    assert any('rows read' in note for note in rep['notes']), rep['notes']
    ours, _ = bc.ours_read(path)
    assert ours['/vehicle/speed']['t'][-1] == t_ns[-1]   # the pages after it are read


def test_cut_sqlite_file_is_not_read_zero_filled(tmp_path):
    path, t_ns, speed = _float64_bag(tmp_path / 'last')
    db = bag_io.bag_paths(path)[0]
    db.write_bytes(db.read_bytes()[:-1])
    assert bag_io.sqlite_cut(db) is not None
    ours, notes = bc.ours_read(path)
    assert any('is cut' in n for n in notes), notes
    got = np.array(ours['/vehicle/speed']['values'])
    idx = np.searchsorted(t_ns, ours['/vehicle/speed']['t'])
    np.testing.assert_array_equal(got, speed[idx])     # every value read is one written
    code, doc, err = _evaluate(path)
    assert code == 0, err
    rep = _lost_ok(doc, 2 * N)
    assert rep['messages_lost'] > 0


def test_cut_sqlite_with_nothing_left_is_one_line(tmp_path):
    path, _, _ = _float64_bag(tmp_path / 'tiny')
    db = bag_io.bag_paths(path)[0]
    db.write_bytes(db.read_bytes()[:4096 + 100])
    code, doc, err = _evaluate(path)
    assert code == 2 and ('cannot read bag' in err or 'no speed message' in err), err


def test_message_compressed_file_without_metadata(tmp_path):
    path, t_ns, speed = _float64_bag(tmp_path / 'msgz', compression='message')
    (path / 'metadata.yaml').unlink()
    code, doc, err = _evaluate(path)
    assert code == 0, err
    rep = doc['bag_report']
    assert rep['samples_used'] == N and rep['undecodable'] == 0
    assert any('zstd frames' in n for n in rep['notes']), rep['notes']
    assert doc['distance_m'] == pytest.approx(_distance(t_ns, speed), rel=1e-6)


def test_damaged_zstd_frame_costs_one_message(tmp_path):
    path, t_ns, speed = _float64_bag(tmp_path / 'frame', compression='message')
    db = bag_io.bag_paths(path)[0]
    con = sqlite3.connect(db)
    (rowid,) = con.execute("SELECT messages.id FROM messages JOIN topics ON topic_id = "
                           "topics.id WHERE name = '/vehicle/speed' ORDER BY timestamp "
                           "LIMIT 1 OFFSET 100").fetchone()
    con.execute('UPDATE messages SET data = ? WHERE id = ?',
                (b'\x28\xb5\x2f\xfd' + b'\x00' * 12, rowid))   # a zstd frame, garbled
    con.commit()
    con.close()
    code, doc, err = _evaluate(path)
    assert code == 0, err
    rep = _lost_ok(doc, 2 * N)
    assert rep['messages_lost'] == 1 and rep['samples_used'] == N - 1
    assert any('1 zstd frames do not decompress' in n for n in rep['notes'])


def test_file_compressed_cut_read_from_its_intact_prefix(tmp_path):
    n = 20_000
    path, t_ns, speed = _float64_bag(tmp_path / 'filez', n=n, compression='file')
    packed = bag_io.bag_paths(path)[0]
    assert packed.name.endswith('.db3.zstd')
    packed.write_bytes(packed.read_bytes()[:int(packed.stat().st_size * 0.7)])
    code, doc, err = _evaluate(path)
    assert code == 0, err
    rep = _lost_ok(doc, 2 * n)
    assert 0 < rep['messages_read'] < 2 * n


def test_stamps_looping_repeated_and_backwards(tmp_path):
    found = {label: p for label, p in bc.special_bags(tmp_path)}
    reports = {}
    for label, path in found.items():
        code, doc, err = _evaluate(path)
        assert code == 0, (label, err)
        reports[label] = doc['bag_report']
    loop = reports['header stamps loop (bag played twice)']
    assert loop['speed_samples'] == 2 * N and loop['samples_used'] == N
    assert loop['repeated_stamp'] == N             # the second pass: every stamp again
    twice = reports['every message stored twice']
    assert twice['samples_used'] == N and twice['repeated_stamp'] == N
    back = reports['bag time goes backwards (rows stored in reverse)']
    assert back['samples_used'] == N and back['messages_lost'] == 0


def test_nothing_written_beside_a_salvaged_bag(tmp_path):
    path, _, _ = _float64_bag(tmp_path / 'ro', storage='mcap')
    mcap = bag_io.bag_paths(path)[0]
    mcap.write_bytes(mcap.read_bytes()[:-100])
    shutil.copytree(path, tmp_path / 'copy')
    code, doc, err = _evaluate(path)
    assert code == 0, err
    assert sorted(p.name for p in path.iterdir()) == sorted(
        p.name for p in (tmp_path / 'copy').iterdir())
    assert Path(tmp_path / 'copy').exists()


@pytest.mark.parametrize('damage', ['cut', 'empty'])
def test_split_bag_with_a_damaged_file_reads_the_others(tmp_path, damage):
    path = bc.write_split(tmp_path / 'split', bc._series('float64', 'float64', ()))
    first = sorted(path.glob('*.db3'))[0]
    first.write_bytes(first.read_bytes()[:first.stat().st_size * 4 // 10]
                      if damage == 'cut' else b'')
    code, doc, err = _evaluate(path)
    assert code == 0, err
    rep = _lost_ok(doc, 2 * N)
    assert N // 2 <= rep['samples_used'] < N            # the intact second file, at least
    assert any('storage files read record by record' in n for n in rep['notes'])


def test_cut_ros1_bag_read_to_the_cut(tmp_path):
    # uncompressed chunks: a compressed chunk that is cut gives only its whole compressed
    # blocks (bz2: up to 900 kB, more than this bag holds)
    t_ns, speed, _, _ = bc._profile()
    path = bc.write_rosbags1(tmp_path / 'cut.bag', bc._series('float64', 'float64', ()))
    raw = path.read_bytes()
    path.write_bytes(raw[:int(len(raw) * 0.35)])       # the index at the end is gone
    code, doc, err = _evaluate(path)
    assert code == 0, err
    rep = doc['bag_report']
    assert 0 < rep['samples_used'] < N
    assert any('cut.bag is damaged' in n for n in rep['notes']), rep['notes']
    k = rep['samples_used']
    assert doc['distance_m'] == pytest.approx(_distance(t_ns[:k], speed[:k]), rel=1e-6)


def test_message_compressed_bag_reads_the_same_for_every_caller(tmp_path):
    # rosbag2 message compression is undone by the reader open_bag yields, one message at a
    # time: callers of reader.messages() (the FIT export) get CDR as from rosbags itself
    path, t_ns, speed = _float64_bag(tmp_path / 'mz', compression='message')
    with bag_io.open_bag(path) as reader:
        conns = [c for c in reader.connections if c.topic == '/vehicle/speed']
        raws = [raw for _, _, raw in reader.messages(connections=conns)]
        via = [raw for _, _, raw in bag_io.iter_messages(reader, conns)]
    np.testing.assert_array_equal(bag_io.decode_float64(raws), speed)
    assert raws == via
