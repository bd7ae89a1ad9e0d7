"""Bags written by third-party writers, and damaged copies, read by ours against rosbags.

The ``bags`` section of ``bench/reader_corpus.py``. No registry package ships a recorded
bag (the sdists and wheels of rosbags, mcap, mcap-ros2-support, mcap-ros1-support,
rosbags-dataframe, bagpy, importRosbag, pybag-sdk and the npm rosbag/mcap readers hold none),
so the corpus is *written* by the writers those packages ship, each with its own encoder:

* rosbags' rosbag2 writer: format versions 8 and 9, sqlite3 and mcap, no / file / message
  zstd compression; metadata.yaml rewritten to versions 4 to 7 (what older ``ros2 bag``
  releases wrote); a sqlite3 bag split in two files;
* rosbags' rosbag1 writer: ROS 1 ``.bag``, chunks uncompressed, bz2 and lz4;
* mcap-ros2-support's writer (its own CDR encoder from the schema text): zstd, lz4 and
  uncompressed chunks, small chunks; a custom type with its definition;
* the mcap writer with options ``ros2 bag`` never uses: no chunks, no message index, no
  summary at all (a recorder killed before closing the file); a channel without schema;
  a ROS 1 encoded mcap;
* pybag-sdk's writers (a second, independent CDR and ROS 1 encoder): ROS 2 mcap and ROS 1 .bag.

The sdists are downloaded with ``pip download`` into ``$VEHICLE_ENERGY_CACHE/corpus`` like the
other sections; the bags are built once under ``corpus/bags`` (rebuilt when
:data:`CORPUS_VERSION` changes). Every bag is read by our reader (``nodes.bags.bag_io.open_bag``,
the decoders of ``nodes.bags.topics``) and by a raw rosbags loop (``rosbags.rosbag2.Reader`` or
``rosbags.rosbag1.Reader``, definitions parsed here, values taken from the message objects):
topics, types, message counts, every timestamp and every decoded value of the topics the
estimator reads. Then ``vehicle-energy evaluate`` runs on it, and on damaged copies of it
(:func:`damaged_copies`): it must give a result or one error line (exit 2), never a traceback,
never a NaN total, never a file written next to the input.
"""
import contextlib
import io
import json
import math
from pathlib import Path
import shutil
import sqlite3
import sys
import tarfile

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: sdist -> (version, import roots inside it). Licences: mcap and mcap-ros2-support MIT,
#: pybag-sdk MIT. Nothing of them is stored in the repository.
BAG_PACKAGES = {
    'mcap': ('1.6.0', ('mcap-1.6.0',)),
    'mcap-ros2-support': ('0.6.0', ('mcap_ros2_support-0.6.0',)),
    'pybag-sdk': ('0.13.0', ('pybag_sdk-0.13.0/src',)),
}
CORPUS_VERSION = 1
N = 300                       # speed samples per bag (30 s at 10 Hz)
T0_NS = 1_700_000_000 * 10**9
DT_NS = 100_000_000
WHEEL_TYPE = 'acme_msgs/msg/WheelSpeed'
WHEEL_MSG = 'float64 left\nfloat64 right\nuint32 tick\n'

#: Deliberate, documented differences of the bags section (kind -> what it is).
EXPLAINED = {
    'skipped_schema': 'a connection whose schema cannot be used (no definition, foreign '
                      'encoding): left out with a note; the rest of the bag is read',
    'refused': 'a bag the reader cannot use (ROS 1 encoded mcap, a directory without its '
               'storage files): one error line',
    'damaged_read': 'damaged copy: the intact records read, the lost messages counted '
                    '(bag_report.messages_lost) and named in a note',
    'damaged_harmless': 'damaged copy whose damage lies in bytes the estimator does not use '
                        '(an index, an unused topic, padding): the same result as the intact '
                        'bag',
    'damaged_refused': 'damaged copy: refused with one error line',
    'value_ulp': 'Imu slope: the decoder takes -asin(2(wy - zx)) with numpy, the reference '
                 'with math.asin: equal to 2 units in the last place',
    'damaged_undetected': 'a flipped byte inside a message of a sqlite3 file, or of a zstd '
                          'frame without a content checksum: read as another value (the '
                          'formats carry no checksum there; MCAP chunk CRCs are checked)',
    'no_speed': 'bag without a speed topic the estimator reads: one error line naming what '
                'the bag has',
}


# ----------------------------------------------------------------- third-party writers

def _zstandard_shim(folder):
    """A ``zstandard`` module for mcap's and pybag's writers, backed by the standard zstd.

    mcap and pybag import ``zstandard``; rosbags already needs ``compression.zstd`` (Python
    3.14) or its backport, so the few calls they make are mapped onto that.
    """
    try:
        import zstandard  # noqa: F401
        return
    except ImportError:
        pass
    folder.mkdir(parents=True, exist_ok=True)
    (folder / 'zstandard.py').write_text(
        '"""Minimal zstandard API on compression.zstd (corpus builder only)."""\n'
        'try:\n    from compression import zstd as _z\n'
        'except ImportError:\n    from backports import zstd as _z\n\n\n'
        'def compress(data, level=3):\n    return _z.compress(bytes(data))\n\n\n'
        'def decompress(data, max_output_size=0):\n    return _z.decompress(bytes(data))\n\n\n'
        'class ZstdCompressor:\n    def __init__(self, *a, **k):\n        pass\n\n'
        '    def compress(self, data):\n        return _z.compress(bytes(data))\n\n\n'
        'class ZstdDecompressor:\n    def __init__(self, *a, **k):\n        pass\n\n'
        '    def decompress(self, data, max_output_size=0):\n'
        '        return _z.decompress(bytes(data))\n')
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))


def load_writers(cache, download=True):
    """Make the third-party writers importable (sdists fetched with pip); returns their dir."""
    from bench.reader_corpus import cached_sdist
    src = Path(cache) / 'bags' / 'src'
    for package, (version, roots) in BAG_PACKAGES.items():
        if not all((src / r).is_dir() for r in roots):
            with tarfile.open(cached_sdist(cache, package, version, download)) as tar:
                members = [m for m in tar.getmembers()
                           if m.isfile() and '..' not in Path(m.name).parts
                           and not m.name.startswith('/')]
                tar.extractall(src, members=members)
        for r in roots:
            info = src / r / f'{package.replace("-", "_")}-{version}.dist-info'
            if not info.is_dir():       # pybag reads its version from the metadata
                info.mkdir(parents=True)
                (info / 'METADATA').write_text(f'Name: {package}\nVersion: {version}\n')
            if str(src / r) not in sys.path:
                sys.path.insert(0, str(src / r))
    _zstandard_shim(src / 'shim')
    return src


def _profile(n=N):
    """Stamps [ns] and the signals written into every bag (smooth, positive speed)."""
    t_ns = T0_NS + DT_NS * np.arange(n, dtype=np.int64)
    t = (t_ns - T0_NS) / 1e9
    speed = 8.0 + 4.0 * np.sin(t / 5.0) + 0.125 * np.arange(n) % 3
    slope = 0.02 * np.sin(t / 9.0)
    torque = (40.0 * np.cos(t / 4.0)).astype(np.float32).astype(float)
    return t_ns, speed, slope, torque


def _header(store, t):
    h = store.types['std_msgs/msg/Header']
    time = store.types['builtin_interfaces/msg/Time']
    stamp = time(sec=int(t // 10**9), nanosec=int(t % 10**9))
    if 'seq' in h.__dataclass_fields__:                 # ROS 1
        return h(seq=0, stamp=stamp, frame_id='base')
    return h(stamp=stamp, frame_id='base')


def _vector(store, x=0.0, y=0.0, z=0.0):
    return store.types['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)


def _messages(store, kind, t_ns, values):
    """Message objects (rosbags typestore ``store``) of one topic kind."""
    ty = store.types
    out = []
    for t, v in zip(t_ns.tolist(), values.tolist()):
        if kind == 'float64':
            out.append(ty['std_msgs/msg/Float64'](data=v))
        elif kind == 'float32':
            out.append(ty['std_msgs/msg/Float32'](data=v))
        elif kind == 'twist':
            out.append(ty['geometry_msgs/msg/Twist'](linear=_vector(store, v),
                                                     angular=_vector(store)))
        elif kind == 'twist_stamped':
            out.append(ty['geometry_msgs/msg/TwistStamped'](
                header=_header(store, t + 3_000_000),
                twist=ty['geometry_msgs/msg/Twist'](linear=_vector(store, v),
                                                    angular=_vector(store))))
        elif kind == 'odometry':
            pose = ty['geometry_msgs/msg/PoseWithCovariance'](
                pose=ty['geometry_msgs/msg/Pose'](
                    position=ty['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=0.0),
                    orientation=ty['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0,
                                                                   w=1.0)),
                covariance=np.zeros(36))
            twist = ty['geometry_msgs/msg/TwistWithCovariance'](
                twist=ty['geometry_msgs/msg/Twist'](linear=_vector(store, v),
                                                    angular=_vector(store)),
                covariance=np.zeros(36))
            out.append(ty['nav_msgs/msg/Odometry'](header=_header(store, t + 1_000_000),
                                                   child_frame_id='base_link', pose=pose,
                                                   twist=twist))
        elif kind == 'imu':
            half = -v / 2.0                  # slope = -pitch: a rotation about y by -slope
            q = ty['geometry_msgs/msg/Quaternion'](x=0.0, y=math.sin(half), z=0.0,
                                                   w=math.cos(half))
            out.append(ty['sensor_msgs/msg/Imu'](
                header=_header(store, t), orientation=q,
                orientation_covariance=np.zeros(9), angular_velocity=_vector(store),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=_vector(store, z=9.81),
                linear_acceleration_covariance=np.zeros(9)))
        elif kind == 'navsatfix':
            st = ty['sensor_msgs/msg/NavSatStatus'](status=0, service=1)
            out.append(ty['sensor_msgs/msg/NavSatFix'](
                header=_header(store, t), status=st, latitude=48.1 + v * 1e-5,
                longitude=11.5, altitude=520.0, position_covariance=np.zeros(9),
                position_covariance_type=0))
        elif kind == 'battery':
            out.append(_battery(store, t, v))
        elif kind == 'wheel':
            out.append(ty[WHEEL_TYPE](left=v, right=v + 0.01, tick=int(t // DT_NS) % 2**32))
        else:
            raise ValueError(kind)
    return out


def _battery(store, t, v):
    b = store.types['sensor_msgs/msg/BatteryState']
    return b(header=_header(store, t), voltage=350.0 + v, temperature=25.0,
             current=-10.0 * v, charge=math.nan, capacity=math.nan,
             design_capacity=math.nan, percentage=0.8 - v * 1e-3, power_supply_status=2,
             power_supply_health=1, power_supply_technology=2, present=True,
             cell_voltage=np.zeros(0), cell_temperature=np.zeros(0), location='pack',
             serial_number='')


TYPES = {'float64': 'std_msgs/msg/Float64', 'float32': 'std_msgs/msg/Float32',
         'twist': 'geometry_msgs/msg/Twist', 'twist_stamped': 'geometry_msgs/msg/TwistStamped',
         'odometry': 'nav_msgs/msg/Odometry', 'imu': 'sensor_msgs/msg/Imu',
         'navsatfix': 'sensor_msgs/msg/NavSatFix', 'battery': 'sensor_msgs/msg/BatteryState',
         'wheel': WHEEL_TYPE}


def _store(ros1=False):
    from rosbags.typesys import get_types_from_msg, get_typestore, Stores
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(WHEEL_MSG, WHEEL_TYPE))
    return store


def _series(speed_kind='twist_stamped', slope_kind='float64', extra=('torque', 'fix', 'wheel'),
            n=N):
    """``[(topic, kind, t_ns, values)]`` of one bag, in the order they are interleaved."""
    t_ns, speed, slope, torque = _profile(n)
    out = [('/vehicle/slope', slope_kind, t_ns - 20_000_000, slope),
           ('/vehicle/speed', speed_kind, t_ns, speed)]
    if 'torque' in extra:
        out.append(('/powertrain/motor_torque', 'float32', t_ns - 10_000_000, torque))
    if 'battery' in extra:
        out.append(('/battery/state', 'battery', t_ns + 5_000_000, speed))
    if 'fix' in extra:
        out.append(('/gps/fix', 'navsatfix', t_ns[::5] + 7_000_000, speed[::5]))
    if 'wheel' in extra:
        out.append(('/acme/wheel', 'wheel', t_ns + 2_000_000, speed))
    return out


def _interleaved(series, store, encode):
    """``(topic, kind, t, bytes)`` of every message, sorted by time (stable)."""
    rows = []
    for topic, kind, t_ns, values in series:
        for t, msg in zip(t_ns.tolist(), _messages(store, kind, t_ns, values)):
            rows.append((t, topic, kind, encode(msg, TYPES[kind])))
    rows.sort(key=lambda r: r[0])
    return rows


def write_rosbags2(path, series, storage='sqlite3', version=9, compression=None):
    """rosbags' rosbag2 writer (CDR by rosbags)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    store = _store()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    w = Writer(path, version=version, storage_plugin=plugin)
    if compression:
        w.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    return _write_series(w, series, store, store.serialize_cdr, path)


def _write_series(w, series, store, serialize, path):
    """Open the rosbags writer ``w``, write ``series`` interleaved in time, close; ``path``."""
    w.open()
    conns = {}
    for topic, kind, _, _ in series:
        conns[topic] = w.add_connection(topic, TYPES[kind], typestore=store)
    for t, topic, kind, raw in _interleaved(series, store, serialize):
        w.write(conns[topic], t, raw)
    w.close()
    return path


def write_rosbags1(path, series, compression=None):
    """rosbags' rosbag1 writer (ROS 1 serialisation by rosbags)."""
    from rosbags.rosbag1 import Writer
    store = _store(ros1=True)
    w = Writer(path)
    if compression:
        w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    return _write_series(w, series, store, store.serialize_ros1, path)


def _msgdef(store, msgtype, ros_version=2):
    return store.generate_msgdef(msgtype, ros_version=ros_version)[0]


def _plain(msg):
    """A rosbags message object as the nested dict mcap-ros2-support's encoder takes."""
    if hasattr(msg, '__dataclass_fields__'):
        return {k: _plain(getattr(msg, k)) for k in msg.__dataclass_fields__
                if k != '__msgtype__'}
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    return msg


def write_mcap_ros2(path, series, compression='zstd', chunk_size=1024 * 1024):
    """mcap-ros2-support's writer: its own CDR encoder from the schema text."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer
    store = _store()
    with open(path, 'wb') as fh:
        w = Writer(fh, chunk_size=chunk_size,
                   compression=CompressionType[compression.upper()])
        schemas = {}
        rows = []
        for topic, kind, t_ns, values in series:
            if TYPES[kind] not in schemas:
                schemas[TYPES[kind]] = w.register_msgdef(TYPES[kind],
                                                         _msgdef(store, TYPES[kind]))
            for t, msg in zip(t_ns.tolist(), _messages(store, kind, t_ns, values)):
                rows.append((t, topic, schemas[TYPES[kind]], _plain(msg)))
        rows.sort(key=lambda r: r[0])
        for seq, (t, topic, schema, msg) in enumerate(rows):
            w.write_message(topic, schema, msg, log_time=t, publish_time=t - 1000,
                            sequence=seq)
        w.finish()
    return path


def write_mcap_raw(path, series, ros1=False, no_schema=(), **options):
    """The mcap writer with explicit options; CDR (or ROS 1) bytes by rosbags."""
    from mcap.writer import CompressionType, IndexType, Writer
    store = _store(ros1=ros1)
    encode = store.serialize_ros1 if ros1 else store.serialize_cdr
    opts = dict(compression=CompressionType.LZ4)
    if options.pop('no_index', False):
        opts.update(index_types=IndexType.NONE, use_summary_offsets=False)
    opts.update(options)
    with open(path, 'wb') as fh:
        w = Writer(fh, **opts)
        w.start(profile='ros1' if ros1 else 'ros2', library='bag_corpus')
        chans = {}
        for topic, kind, _, _ in series:
            mt = TYPES[kind]
            sid = 0 if topic in no_schema else w.register_schema(
                mt.replace('/msg/', '/') if ros1 else mt, 'ros1msg' if ros1 else 'ros2msg',
                _msgdef(store, mt, 1 if ros1 else 2).encode())
            chans[topic] = w.register_channel(topic, 'ros1' if ros1 else 'cdr', sid)
        for t, topic, kind, raw in _interleaved(series, store, encode):
            w.add_message(chans[topic], log_time=t, data=bytes(raw), publish_time=t)
        w.finish()
    return path


def strip_summary(src, dst):
    """Copy of an mcap without its summary section: data, DataEnd, an empty footer, magic."""
    raw = Path(src).read_bytes()
    footer = raw[-8 - 29:-8]
    assert footer[0] == 0x02, 'not an mcap footer'
    summary_start = int.from_bytes(footer[9:17], 'little')
    body = raw[:summary_start] if summary_start else raw[:-8 - 29]
    Path(dst).write_bytes(body + b'\x02' + (20).to_bytes(8, 'little') + bytes(20) + raw[-8:])
    return dst


def write_pybag(path, series, ros1=False):
    """pybag-sdk's writers (ROS 2 mcap, or ROS 1 .bag): its own encoders."""
    import importlib
    distro = 'pybag.ros1.noetic' if ros1 else 'pybag.ros2.humble'
    std = importlib.import_module(f'{distro}.std_msgs')
    geo = importlib.import_module(f'{distro}.geometry_msgs')
    builtin = None if ros1 else importlib.import_module(f'{distro}.builtin_interfaces')

    def header(t):
        if ros1:
            from pybag.types import Time
            return std.Header(seq=0, stamp=Time(secs=int(t // 10**9), nsecs=int(t % 10**9)),
                              frame_id='base')
        return std.Header(stamp=builtin.Time(sec=int(t // 10**9), nanosec=int(t % 10**9)),
                          frame_id='base')

    def make(kind, t, v):
        if kind == 'float64':
            return std.Float64(data=float(v))
        if kind == 'float32':
            return std.Float32(data=float(v))
        twist = geo.Twist(linear=geo.Vector3(x=float(v), y=0.0, z=0.0),
                          angular=geo.Vector3(x=0.0, y=0.0, z=0.0))
        return geo.TwistStamped(header=header(t + 3_000_000), twist=twist)

    rows = []
    for topic, kind, t_ns, values in series:
        for t, v in zip(t_ns.tolist(), values.tolist()):
            rows.append((t, topic, make(kind, t, v)))
    rows.sort(key=lambda r: r[0])
    if ros1:
        from pybag.bag_writer import BagFileWriter
        with BagFileWriter.open(path, compression='bz2') as w:
            for t, topic, msg in rows:
                w.write_message(topic, t, msg)
    else:
        from pybag.mcap_writer import McapFileWriter
        with McapFileWriter.open(path, chunk_compression='zstd') as w:
            for t, topic, msg in rows:
                w.write_message(topic, t, msg)
    return path


def _downgrade_metadata(bag, version):
    """Rewrite a version-8 bag's metadata.yaml in the shape of an older ``ros2 bag``."""
    import yaml
    meta_path = Path(bag) / 'metadata.yaml'
    doc = yaml.safe_load(meta_path.read_text())
    info = doc['rosbag2_bagfile_information']
    info['version'] = version
    for key in ('custom_data', 'ros_distro'):
        info.pop(key, None)
    if version < 5:
        info.pop('files', None)
    for topic in info['topics_with_message_count']:
        meta = topic['topic_metadata']
        meta.pop('type_description_hash', None)
        if version < 4:
            meta.pop('offered_qos_profiles', None)
    meta_path.write_text(yaml.safe_dump(doc, sort_keys=False))


def _old_sqlite_schema(bag):
    """Drop the tables and columns rosbag2 before Iron did not write (schema version 2-)."""
    db = next(Path(bag).glob('*.db3'))
    con = sqlite3.connect(db)
    con.executescript('DROP TABLE IF EXISTS schema; DROP TABLE IF EXISTS metadata;'
                      'DROP TABLE IF EXISTS message_definitions;'
                      'CREATE TABLE t2 AS SELECT id, name, type, serialization_format, '
                      'offered_qos_profiles FROM topics; DROP TABLE topics;'
                      'ALTER TABLE t2 RENAME TO topics;')
    con.commit()
    con.close()


def write_split(path, series):
    """A sqlite3 bag split in two storage files (``ros2 bag record --max-bag-size``)."""
    import yaml
    half = [(tp, k, t[:N // 2], v[:N // 2]) for tp, k, t, v in series if len(t) == N] + \
        [(tp, k, t[:len(t) // 2], v[:len(t) // 2]) for tp, k, t, v in series if len(t) != N]
    rest = [(tp, k, t[N // 2:], v[N // 2:]) for tp, k, t, v in series if len(t) == N] + \
        [(tp, k, t[len(t) // 2:], v[len(t) // 2:]) for tp, k, t, v in series if len(t) != N]
    tmp = Path(str(path) + '.parts')
    a = write_rosbags2(tmp / 'a', half, version=8)
    b = write_rosbags2(tmp / 'b', rest, version=8)
    path = Path(path)
    path.mkdir(parents=True)
    shutil.copy(a / 'a.db3', path / f'{path.name}_0.db3')
    shutil.copy(b / 'b.db3', path / f'{path.name}_1.db3')
    da = yaml.safe_load((a / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    db = yaml.safe_load((b / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in db['topics_with_message_count']}
    for t in da['topics_with_message_count']:
        t['message_count'] += counts.get(t['topic_metadata']['name'], 0)
    da['message_count'] += db['message_count']
    da['duration']['nanoseconds'] = (db['starting_time']['nanoseconds_since_epoch']
                                     + db['duration']['nanoseconds']
                                     - da['starting_time']['nanoseconds_since_epoch'])
    da['relative_file_paths'] = [f'{path.name}_0.db3', f'{path.name}_1.db3']
    files = []
    for name, d in ((f'{path.name}_0.db3', da), (f'{path.name}_1.db3', db)):
        files.append(dict(path=name, starting_time=d['starting_time'],
                          duration=d['duration'], message_count=d['message_count']))
    da['files'] = files
    (path / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': da},
                                                       sort_keys=False))
    shutil.rmtree(tmp)
    return path


def _twist_speed():
    return _series('twist_stamped', 'imu', ('torque', 'fix', 'wheel', 'battery'))


def corpus_recipes():
    """``name -> builder(path)``: every bag of the corpus (deterministic content)."""
    r = {}
    s_ts = _twist_speed()
    s_f = _series('float64', 'float64', ('torque', 'fix'))
    s_odom = _series('odometry', 'imu', ('torque', 'wheel'))
    for storage in ('sqlite3', 'mcap'):
        for version in (8, 9):
            r[f'rosbags_v{version}_{storage}'] = (
                lambda p, st=storage, v=version: write_rosbags2(p, s_ts, st, v))
        for comp in ('file', 'message'):
            r[f'rosbags_v9_{storage}_{comp}_zstd'] = (
                lambda p, st=storage, c=comp: write_rosbags2(p, s_ts, st, 9, c))
    r['rosbags_v9_mcap_odometry'] = lambda p: write_rosbags2(p, s_odom, 'mcap', 9)
    r['rosbags_v9_sqlite3_float64'] = lambda p: write_rosbags2(p, s_f, 'sqlite3', 9)
    r['rosbags_v9_twist'] = lambda p: write_rosbags2(
        p, _series('twist', 'float64', ('torque',)), 'sqlite3', 9)
    for version in (4, 5, 6, 7):
        def old(p, v=version):
            write_rosbags2(p, s_f, 'sqlite3', 8)
            _downgrade_metadata(p, v)
            if v < 6:
                _old_sqlite_schema(p)
            return p
        r[f'rosbags_metadata_v{version}_sqlite3'] = old
    r['rosbags_split_sqlite3'] = lambda p: write_split(p, s_f)
    for comp in (None, 'bz2', 'lz4'):
        r[f'rosbags_ros1_{comp or "none"}.bag'] = (
            lambda p, c=comp: write_rosbags1(p, _series('float64', 'imu', ('torque', 'fix')), c))
    r['rosbags_ros1_odometry.bag'] = lambda p: write_rosbags1(
        p, _series('odometry', 'float64', ('wheel',)))
    for comp in ('zstd', 'lz4', 'none'):
        r[f'mcap_ros2_{comp}.mcap'] = lambda p, c=comp: write_mcap_ros2(p, s_ts, c)
    r['mcap_ros2_small_chunks.mcap'] = lambda p: write_mcap_ros2(p, s_odom, 'zstd', 4096)
    r['mcap_unchunked.mcap'] = lambda p: write_mcap_raw(p, s_f, use_chunking=False)
    r['mcap_no_index.mcap'] = lambda p: write_mcap_raw(p, s_f, no_index=True)

    def no_summary(p):
        tmp = Path(str(p) + '.full')
        write_mcap_raw(tmp, s_ts, chunk_size=8192)
        strip_summary(tmp, p)
        tmp.unlink()
        return p
    r['mcap_no_summary.mcap'] = no_summary
    r['mcap_schemaless_channel.mcap'] = lambda p: write_mcap_raw(
        p, s_ts, no_schema=('/acme/wheel',))
    r['mcap_ros1_encoding.mcap'] = lambda p: write_mcap_raw(
        p, _series('float64', 'float64', ()), ros1=True)
    r['pybag_ros2.mcap'] = lambda p: write_pybag(p, _series('twist_stamped', 'float64',
                                                            ('torque',)))
    r['pybag_ros1_bz2.bag'] = lambda p: write_pybag(p, _series('twist_stamped', 'float64',
                                                               ('torque',)), ros1=True)
    r['rosbags_no_speed'] = lambda p: write_rosbags2(
        p, [s for s in s_f if s[0] != '/vehicle/speed'], 'mcap', 9)
    return r


@contextlib.contextmanager
def writers(cache, download=True):
    """:func:`load_writers` for the ``with`` block only.

    After it, ``sys.path`` and the modules imported from the writers' sources (and the
    ``zstandard`` shim) are as before. The calling process may start others (pytest's dask
    workers: a spawned process takes the parent's ``sys.path``, and distributed imports
    ``zstandard`` at start).
    """
    path = list(sys.path)
    before = set(sys.modules)
    src = None
    try:
        src = load_writers(cache, download)
        yield src
    finally:
        sys.path[:] = path
        root = str(src) if src is not None else None
        for name in set(sys.modules) - before:
            where = getattr(sys.modules[name], '__file__', None) or ''
            if name.split('.')[0] == 'zstandard' or (root and where.startswith(root)):
                del sys.modules[name]


def build_corpus(cache, download=True):
    """Write every bag of :func:`corpus_recipes` under ``cache/bags/vN``; returns the paths."""
    base = Path(cache) / 'bags' / f'v{CORPUS_VERSION}'
    done = base / '.complete'
    recipes = corpus_recipes()
    if not done.exists():
        with writers(cache, download):
            if base.exists():
                shutil.rmtree(base)
            base.mkdir(parents=True)
            for name, build in recipes.items():
                build(base / name)
            done.write_text(json.dumps(sorted(recipes)))
    return [base / name for name in recipes]


# ----------------------------------------------------------------- reference reading

def _ros1(path):
    return Path(path).suffix == '.bag'


def raw_read(path):
    """The bag by rosbags' storage readers alone: ``{topic: dict(type, t, values, stamps)}``.

    ROS 2 through ``rosbags.rosbag2.Reader`` (definitions parsed here with
    ``get_types_from_msg``; types without one from Jazzy), ROS 1 through
    ``rosbags.rosbag1.Reader``. Values are taken from the message objects by attribute
    (speed along x, -pitch of an Imu, the BatteryState fields).
    """
    from rosbags.typesys import get_types_from_msg, get_typestore, Stores
    ros1 = _ros1(path)
    if ros1:
        from rosbags.rosbag1 import Reader
    else:
        from rosbags.rosbag2 import Reader
    out = {}
    with Reader(path) as reader:
        store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
        types = {}
        for c in reader.connections:
            text = c.msgdef.data if ros1 else c.msgdef.data
            if text:
                types.update(get_types_from_msg(text, c.msgtype))
        store.register(types)
        for c in reader.connections:
            out.setdefault(c.topic, dict(type=c.msgtype, t=[], values=[], stamps=[]))
        for c, t, raw in reader.messages():
            rec = out[c.topic]
            rec['t'].append(t)
            if c.msgtype in VALUE_OF:
                msg = (store.deserialize_ros1(raw, c.msgtype) if ros1
                       else store.deserialize_cdr(raw, c.msgtype))
                rec['values'].append(VALUE_OF[c.msgtype](msg))
                h = getattr(msg, 'header', None)
                rec['stamps'].append(None if h is None else
                                     h.stamp.sec * 10**9 + h.stamp.nanosec)
    return out


def _pitch(q):
    return math.asin(max(-1.0, min(1.0, 2.0 * (q.w * q.y - q.z * q.x))))


VALUE_OF = {
    'std_msgs/msg/Float64': lambda m: m.data,
    'std_msgs/msg/Float32': lambda m: float(m.data),
    'geometry_msgs/msg/Twist': lambda m: m.linear.x,
    'geometry_msgs/msg/TwistStamped': lambda m: m.twist.linear.x,
    'nav_msgs/msg/Odometry': lambda m: m.twist.twist.linear.x,
    'sensor_msgs/msg/Imu': lambda m: -_pitch(m.orientation),
    'sensor_msgs/msg/BatteryState': lambda m: (m.percentage, m.voltage, m.current),
}


def ours_read(path):
    """The bag through ``nodes.bags``: ``({topic: ...} as :func:`raw_read`, open notes)``."""
    from nodes.bags import bag_io, topics
    out = {}
    with bag_io.open_bag(path) as reader:
        notes = bag_io.open_notes(reader)
        for c in reader.connections:
            out.setdefault(c.topic, dict(type=c.msgtype, t=[], raws=[]))
        loss = bag_io.ReadLoss()        # as evaluate reads: past damage, counted
        for c, t, raw in (bag_io.iter_messages(reader, reader.connections, path, loss)
                          if reader.connections else ()):
            out[c.topic]['t'].append(t)
            out[c.topic]['raws'].append(raw)
        for topic, rec in out.items():
            raws = rec.pop('raws')
            rec['values'], rec['stamps'] = [], []
            if rec['type'] not in VALUE_OF:
                continue
            stamps, fields = topics.extract(rec['type'], raws, reader.deserialize)
            if rec['type'] == 'sensor_msgs/msg/BatteryState':
                vals = list(zip(*(fields[k].tolist() for k in topics.REFERENCE_SIGNALS)))
            else:
                vals = fields['value'].tolist()
            rec['values'] = vals
            rec['stamps'] = [None] * len(vals) if stamps is None else stamps.tolist()
            rec['undecodable'] = fields['undecodable']
    return out, notes


def _same(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


def _within_ulp(a, b, ulps=2):
    """Equal to a few units in the last place (numpy's and libm's arcsin differ so)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return False
    return bool(np.all(np.abs(a - b) <= ulps * np.spacing(np.maximum(abs(a), abs(b)))))


def compare(tally, where, ref, ours, notes):
    """Topics, types, counts, timestamps, values and header stamps, topic by topic."""
    skipped = [n for n in notes if n.startswith('skipped topic')]
    for topic, r in ref.items():
        o = ours.get(topic)
        if o is None:
            if any(f'skipped topic {topic} ' in n for n in skipped):
                tally.diff('skipped_schema', f'{where} {topic}')
            else:
                tally.diff('topic_missing', f'{where} {topic}')
            continue
        tally.items += len(r['t'])
        kinds = []
        if o['type'] != r['type']:
            kinds.append('type')
        if o['t'] != r['t']:
            kinds.append('count' if len(o['t']) != len(r['t']) else 'timestamp')
        if r['values'] and not _same(o['values'], r['values']):
            ulp = _within_ulp(o['values'], r['values'])
            kinds.append('value_ulp' if ulp else 'value')
        if r['values'] and [s for s in r['stamps']] != [
                None if s is None else s for s in o['stamps']]:
            kinds.append('header_stamp')
        for k in kinds:
            tally.diff(k, f'{where} {topic}')
        if not kinds:
            tally.equal += len(r['t'])
    for topic in set(ours) - set(ref):
        tally.diff('extra_topic', f'{where} {topic}')


# ----------------------------------------------------------------- evaluate

def run_evaluate(path, out=None, config='bev_compact', extra=()):
    """``vehicle-energy evaluate PATH`` in-process: ``(exit code, stdout, stderr)``."""
    from nodes.cli.main import main
    args = ['evaluate', str(path), '--config', config, '--json', *extra]
    if out is not None:
        args += ['--out', str(out)]
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = main(args)
    return code, so.getvalue(), se.getvalue()


def _listing(path):
    """Names, sizes and modification times under a bag path (to prove nothing was written)."""
    path = Path(path)
    base = path if path.is_dir() else path.parent
    return sorted((str(p.relative_to(base)), p.stat().st_size, p.stat().st_mtime_ns)
                  for p in base.rglob('*'))


def check_evaluate(tally, where, path, scratch, damaged=False, intact=None):
    """Evaluate one bag: a result without NaN totals, or one error line with exit 2."""
    before = _listing(path)
    try:
        code, out, err = run_evaluate(path)
    except Exception as exc:  # noqa: BLE001 - a traceback is the failure counted here
        tally.error(f'evaluate {type(exc).__name__}', f'{where}: {exc!r}'[:300])
        return None
    if _listing(path) != before:
        tally.error('wrote_into_input', where)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if code == 0:
        doc = json.loads(out)
        bad = [k for k, v in doc.items() if isinstance(v, float) and not math.isfinite(v)]
        if bad:
            tally.error('nan_total', f'{where}: {bad[:4]}')
        rep = doc['bag_report']
        if damaged:
            told = any('damaged' in n for n in rep['notes']) or rep['undecodable']
            same = intact is not None and doc['distance_m'] == intact['distance_m'] and \
                doc['battery_energy_j'] == intact['battery_energy_j']
            kind = 'damaged_read' if told else (
                'damaged_harmless' if same else 'damaged_undetected')
            tally.outcomes.append((where, kind, rep['samples_used'], rep['messages_lost']))
            if told:
                tally.diff('damaged_read', f'{where}: {rep["samples_used"]} samples, '
                           f'{rep["messages_lost"]} messages lost, {rep["undecodable"]} '
                           f'undecodable')
            elif same:
                tally.diff('damaged_harmless', f'{where}: same result as the intact bag')
            else:
                tally.diff('damaged_undetected', f'{where}: result differs from the intact '
                           f'bag without a note ({doc["distance_m"]:.6g} m against '
                           f'{intact and intact["distance_m"]:.6g} m)')
        return doc
    if code == 2 and len([ln for ln in lines if 'error' in ln.lower()]) == 1 \
            and 'Traceback' not in err:
        kind = 'no_speed' if 'no speed topic' in err else (
            'damaged_refused' if damaged else 'refused')
        if damaged:
            tally.outcomes.append((where, kind, 0, None))
        tally.diff(kind, f'{where}: {lines[-1][:200]}')
        return None
    tally.error(f'evaluate exit {code}', f'{where}: {err.strip()[:300]}')
    return None


def expected_distance(path):
    """Distance [m] of the written speed series: the trapezoid over its 0.1 s steps.

    Independent of the estimator: every bag's speed samples are :func:`_profile`'s, 0.1 s
    apart (header stamps or bag times alike); a bag without speed has None. The estimator
    sees the stamps as double seconds near 1.7e9 s (0.24 us apart), so the two agree to
    about 1e-8 relative, checked to 1e-6.
    """
    if 'no_speed' in Path(path).name or 'ros1_encoding' in Path(path).name:
        return None
    _, speed, _, _ = _profile()
    return float(np.sum((speed[1:] + speed[:-1]) / 2.0 * (DT_NS / 1e9)))


# ----------------------------------------------------------------- damaged copies

def _storage_file(path):
    path = Path(path)
    if path.is_file():
        return path
    files = sorted(p for p in path.iterdir() if p.suffix in ('.db3', '.mcap', '.zstd'))
    return files[0] if files else None


def damaged_copies(path, scratch):
    """``(label, copy path)`` of cut, flipped and incomplete copies of one bag (in scratch)."""
    path = Path(path)
    out = []
    target = _storage_file(path)
    if target is None:
        return out
    raw = target.read_bytes()
    n = len(raw)
    scratch = Path(scratch)
    if scratch.exists():
        shutil.rmtree(scratch)
    scratch.mkdir(parents=True)

    def copy_with(label, data):
        dst = Path(scratch) / f'{len(out):03d}'
        if dst.exists():
            shutil.rmtree(dst) if dst.is_dir() else dst.unlink()
        if path.is_dir():
            shutil.copytree(path, dst)
            (dst / target.name).write_bytes(data)
        else:
            dst.mkdir()
            dst = dst / path.name
            dst.write_bytes(data)
        out.append((label, dst))
    for frac in (0.1, 0.33, 0.5, 0.9):
        copy_with(f'cut at {frac:.0%}', raw[:int(n * frac)])
    copy_with('last byte cut', raw[:-1])
    mid = n // 2
    copy_with('byte flipped at 50%', raw[:mid] + bytes([raw[mid] ^ 0xFF]) + raw[mid + 1:])
    copy_with('byte flipped at 75%', raw[:3 * n // 4] + bytes([raw[3 * n // 4] ^ 0x5A])
              + raw[3 * n // 4 + 1:])
    copy_with('empty storage file', b'')
    if path.is_dir():
        dst = Path(scratch) / f'{len(out):03d}'
        shutil.copytree(path, dst)
        (dst / 'metadata.yaml').unlink()
        out.append(('metadata.yaml missing', dst))
        files = sorted(p for p in path.iterdir() if p.suffix in ('.db3', '.mcap'))
        if len(files) > 1:
            dst = Path(scratch) / f'{len(out):03d}'
            shutil.copytree(path, dst)
            (dst / files[-1].name).unlink()
            out.append(('second storage file missing', dst))
    return out


def special_bags(scratch):
    """Bags whose stamps go backwards or loop, and with every message stored twice."""
    t_ns, speed, slope, torque = _profile()
    out = []
    looped = [('/vehicle/speed', 'twist_stamped', t_ns, speed),
              ('/vehicle/slope', 'float64', t_ns - 20_000_000, slope)]
    # a recording of `ros2 bag play --loop`: bag time goes on, header stamps start again
    p = Path(scratch) / 'loop'
    write_rosbags2(p, looped, 'mcap', 9)
    from nodes.bags import bag_io
    with bag_io.open_bag(p) as r:
        msgs = list(bag_io.iter_messages(r, r.connections))
        kinds = [(c.topic, c.msgtype) for c in r.connections]
    p2 = Path(scratch) / 'loop_twice'
    from rosbags.rosbag2 import StoragePlugin, Writer
    w = Writer(p2, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = {t: w.add_connection(t, mt, typestore=_store()) for t, mt in kinds}
    span = int(t_ns[-1] - t_ns[0]) + DT_NS
    for k in range(2):
        for c, t, raw in msgs:
            w.write(conns[c.topic], t + k * span, raw)
    w.close()
    out.append(('header stamps loop (bag played twice)', p2))
    p3 = Path(scratch) / 'backwards'
    back = [('/vehicle/speed', 'float64', t_ns[::-1].copy(), speed),
            ('/vehicle/slope', 'float64', t_ns[::-1] - 20_000_000, slope)]
    write_rosbags2(p3, back, 'sqlite3', 9)
    out.append(('bag time goes backwards (rows stored in reverse)', p3))
    p4 = Path(scratch) / 'twice'
    w = Writer(p4, version=9, storage_plugin=StoragePlugin.SQLITE3)
    w.open()
    conns = {t: w.add_connection(t, mt, typestore=_store()) for t, mt in kinds}
    for c, t, raw in msgs:
        w.write(conns[c.topic], t, raw)
        w.write(conns[c.topic], t, raw)
    w.close()
    out.append(('every message stored twice', p4))
    return out


# ----------------------------------------------------------------- section

#: the bags of which damaged copies are made (every storage, compression and writer)
DAMAGED = ('rosbags_v9_sqlite3', 'rosbags_v9_sqlite3_file_zstd',
           'rosbags_v9_sqlite3_message_zstd', 'rosbags_v9_mcap', 'rosbags_v9_mcap_file_zstd',
           'rosbags_v9_mcap_message_zstd', 'rosbags_v9_mcap_odometry',
           'rosbags_v9_sqlite3_float64', 'rosbags_split_sqlite3', 'rosbags_ros1_lz4.bag',
           'mcap_ros2_zstd.mcap', 'mcap_no_summary.mcap', 'pybag_ros2.mcap',
           'pybag_ros1_bz2.bag')


def run_bags(files, scratch, cache=None, download=True, damage=DAMAGED):
    """Section ``bags``: the written corpus against rosbags, evaluate, damaged copies.

    ``damage`` names the bags of which damaged copies are evaluated (default
    :data:`DAMAGED`).
    """
    from bench import reader_corpus
    from bench.reader_corpus import default_cache, Tally
    reader_corpus.EXPLAINED.update(EXPLAINED)      # the kinds Tally.unexplained() accepts
    cache = Path(cache or default_cache())
    tally = Tally('bags')
    bags = build_corpus(cache, download)
    tally.reports = {}
    tally.outcomes = []
    scratch = Path(scratch) / 'bags'
    scratch.mkdir(parents=True, exist_ok=True)
    for path in bags:
        tally.files += 1
        where = path.name
        try:
            ref = raw_read(path)
        except Exception as exc:  # noqa: BLE001 - rosbags cannot read it either
            ref = None
            ref_error = f'{type(exc).__name__}: {exc}'
            if 'ros1_encoding' not in where:    # the one bag rosbags' Reader refuses
                tally.error('reference failed', f'{where}: {ref_error}'[:300])
        try:
            ours, notes = ours_read(path)
        except Exception as exc:  # noqa: BLE001
            from nodes.bags.bag_io import BagError
            if isinstance(exc, BagError) and '\n' not in str(exc):
                tally.diff('refused', f'{where}: {exc} (rosbags: '
                           f'{"reads it" if ref is not None else ref_error[:80]})')
            else:
                tally.error(f'ours {type(exc).__name__}', f'{where}: {exc!r}'[:300])
            ours = None
        if ref is not None and ours is not None:
            compare(tally, where, ref, ours, notes)
        doc = check_evaluate(tally, where, path, scratch)
        if doc is not None:
            rep = doc['bag_report']
            want = expected_distance(path)
            if want is not None and abs(doc['distance_m'] - want) > 1e-6 * want:
                tally.diff('distance', f'{where}: {doc["distance_m"]!r} m, trapezoid of the '
                           f'written speeds {want!r} m')
            tally.reports[where] = dict(distance_m=doc['distance_m'],
                                        samples=rep['samples_used'])
        if path.name in damage:
            for label, copy in damaged_copies(path, scratch / 'damaged'):
                check_evaluate(tally, f'{where} ({label})', copy, scratch, damaged=True,
                               intact=doc)
    for label, path in special_bags(scratch / 'special'):
        doc = check_evaluate(tally, label, path, scratch)
        if doc is not None:
            rep = doc.get('bag_report', {})
            tally.reports[label] = {k: rep.get(k) for k in (
                'samples_used', 'repeated_stamp', 'late_samples', 'reordered', 'time_jumps')}
    return tally
