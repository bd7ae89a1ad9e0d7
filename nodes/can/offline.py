"""Offline decoding of whole CAN logs and writing the signal time series (CSV, Parquet, bag)."""
from dataclasses import dataclass
from pathlib import Path
import struct

import numpy as np

from nodes.can import stats
from nodes.can.decode import Decoder, merge_decoded
from nodes.can.logreport import LogReport
from nodes.can.logs import iter_frame_chunks

#: Frames read and decoded at once by :func:`decode_log`.
CHUNK_FRAMES = 250_000
#: CDR encapsulation header (little-endian, plain CDR) of a serialised ROS 2 message.
_CDR_HEADER = b'\x00\x01\x00\x00'


@dataclass
class DecodedLog:
    """Everything decoded from one log.

    Attributes:
        start_time, end_time: first and last frame time [s] (None for an empty log).
        decoded: message name -> :class:`~nodes.can.decode.DecodedMessage` (DBC units).
        topics: topic -> (t [s], value [SI]) when a signal map was given, else None.
        counts: the decoder's :class:`~nodes.can.decode.DecodeCounts`.
        dropped: topic -> samples not published (NaN: masked, no reference, stale factor).
        log: the :class:`~nodes.can.logreport.LogReport` of the file read (None for frames
            given directly): format, bad lines with their numbers, damage warnings.
    """

    start_time: float
    end_time: float
    decoded: dict
    topics: dict
    counts: object
    dropped: dict
    log: object = None

    def series(self):
        """Output series: mapped topics, or every signal as ``MESSAGE.SIGNAL`` without a map."""
        if self.topics is not None:
            return self.topics
        out = {}
        for name, msg in sorted(self.decoded.items()):
            for signal, values in msg.values.items():
                keep = np.isfinite(values)
                out[f'{name}.{signal}'] = (msg.timestamp[keep], values[keep])
        return out

    def summary(self):
        """JSON-ready statistics: counts, time span, per-signal and per-topic statistics."""
        start, end = self.start_time, self.end_time
        out = self.counts.as_dict()
        out.update({'start_time': start, 'end_time': end,
                    'duration_s': None if start is None else end - start,
                    'signals': stats.signal_stats(self.decoded)})
        if self.topics is not None:
            out['topics'] = stats.topic_stats(self.topics)
            out['dropped'] = dict(sorted(self.dropped.items()))
        if self.log is not None:
            out['bad_lines'] = self.log.bad_lines
            out['log_read'] = self.log.as_dict()
        return out


def _concat_topics(parts):
    """Concatenate ``{topic: (t, v)}`` chunks (already time-ordered per chunk)."""
    out = {}
    for part in parts:
        for topic, (t, v) in part.items():
            out.setdefault(topic, ([], []))
            out[topic][0].append(t)
            out[topic][1].append(v)
    return {k: (np.concatenate(t), np.concatenate(v)) for k, (t, v) in out.items()}


def decode_chunks(chunks, database, bound_map=None, source_address=None):
    """Decode an iterable of frame batches with one stateful decoder (and mapper).

    Results equal decoding all frames at once as long as the batches are in time order
    (J1939 transport sessions, reference torque and product factors carry over).
    """
    decoder = Decoder(database, source_address=source_address)
    mapper = None
    if bound_map is not None:
        from nodes.can.signal_map import TopicMapper
        mapper = TopicMapper(bound_map)
    decoded, topics = {}, []
    start = end = None
    for frames in chunks:
        if len(frames) == 0:
            continue
        lo, hi = stats.time_span(frames)
        start = lo if start is None else min(start, lo)
        end = hi if end is None else max(end, hi)
        part = decoder.decode(frames)
        for name, msg in part.items():
            decoded.setdefault(name, []).append(msg)
        if mapper is not None:
            topics.append(mapper.apply(part))
    decoded = {name: merge_decoded(parts) for name, parts in decoded.items()}
    return DecodedLog(start, end, decoded,
                      _concat_topics(topics) if mapper is not None else None,
                      decoder.counts, mapper.dropped if mapper is not None else {})


def decode_frames(frames, database, bound_map=None, source_address=None):
    """Decode frames in one batch; map them to topics when ``bound_map`` is given."""
    return decode_chunks([frames], database, bound_map, source_address)


def decode_log(path, database, bound_map=None, source_address=None, channel=None,
               chunk_frames=CHUNK_FRAMES, reader='auto', threads=True):
    """Read and decode a log file in chunks of ``chunk_frames`` (bounded memory).

    Bad lines are skipped and counted, damage is read up to (see :mod:`nodes.can.logs`);
    the result's ``log`` says what was met. With ``threads`` the file is read in a worker
    thread, one block ahead of the decoder (:func:`prefetch`); the result is the same.
    """
    from nodes.can.textlog import retain_freed_memory
    retain_freed_memory()               # the reader's and the decoder's arrays, block by block
    report = LogReport()
    chunks = iter_frame_chunks(path, channel, chunk_frames, report, reader)
    result = decode_chunks(prefetch(chunks) if threads else chunks, database, bound_map,
                           source_address)
    result.log = report
    return result


def prefetch(items, depth=2):
    """Yield ``items`` (an iterator) produced by a worker thread at most ``depth`` ahead.

    The log reader and the decoder are numpy code that releases the GIL for its array loops,
    so on a machine with a free core the next block is parsed while this one is decoded. An
    exception of the reader is raised here, in the consumer, with its traceback; when the
    consumer stops early, the worker stops after the item it is producing.
    """
    import queue
    import threading
    out = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(entry):
        while not stop.is_set():
            try:
                out.put(entry, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work():
        try:
            for item in items:
                if not put((True, item)):
                    return
            put((True, done))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer and raised there
            put((False, exc))

    worker = threading.Thread(target=work, name='can-log-reader', daemon=True)
    worker.start()
    try:
        while True:
            good, item = out.get()
            if not good:
                raise item
            if item is done:
                return
            yield item
    finally:
        stop.set()
        worker.join()


def _long_table(series):
    """Flatten ``{name: (t, v)}`` into time-sorted (t, name index, v) arrays plus names."""
    names = list(series)
    if not names:
        return np.zeros(0), np.zeros(0, dtype=np.int32), np.zeros(0), names
    t = np.concatenate([series[n][0] for n in names])
    v = np.concatenate([series[n][1] for n in names])
    k = np.concatenate([np.full(len(series[n][0]), i, dtype=np.int32)
                        for i, n in enumerate(names)])
    order = np.argsort(t, kind='stable')
    return t[order], k[order], v[order], names


#: Rows formatted at once by :func:`write_csv` (bounded memory).
CSV_CHUNK_ROWS = 250_000
#: From here on a timestamp's fraction times 1e6 is exact in float64 (see :func:`_stamp_text`).
_EXACT_MICROS_FROM = 8192.0


def _csv_field(text):
    """One field as ``csv.writer`` writes it (quoted when it holds a separator or quote)."""
    if any(c in text for c in ',"\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


def _digits(values, width):
    """Non-negative int64 values -> uint8[N, width] ASCII digits, zero-padded on the left."""
    out = np.empty((len(values), width), dtype=np.uint8)
    rest = values.copy()
    for col in range(width - 1, -1, -1):
        out[:, col] = rest % 10 + 48
        rest //= 10
    return out


def _stamp_text(t):
    """``f'{x:.6f}'`` of every timestamp as ``(uint8[N, W] text, lengths)``.

    For 8192 <= t < 2**53 the fraction ``t - floor(t)`` has at most 39 bits after the point,
    so times 1e6 (15625 * 2**6) it is exact, and ``rint`` rounds it half to even as printf
    does; other rows (relative or negative times) are formatted by Python.
    """
    n = len(t)
    fast = (t >= _EXACT_MICROS_FROM) & (t < 2.0 ** 53)
    whole = np.floor(np.where(fast, t, 0.0))
    micros = np.rint((np.where(fast, t, 0.0) - whole) * 1e6)
    carry = micros >= 1e6
    whole, micros = (whole + carry).astype(np.int64), np.where(carry, 0, micros).astype(np.int64)
    n_whole = np.ones(n, dtype=np.int64)
    for k in range(1, 17):
        n_whole += whole >= 10 ** k
    slow = np.flatnonzero(~fast)
    texts = [f'{x:.6f}'.encode() for x in t[slow].tolist()]
    width = max([int(n_whole.max()) + 7 if n else 8] + [len(x) for x in texts])
    out = np.zeros((n, width), dtype=np.uint8)
    right = _digits(whole, int(n_whole.max()) if n else 1)
    # left-align the integer digits: shift each row by its count of leading zeros
    lead = right.shape[1] - n_whole
    cols = np.arange(right.shape[1])
    src = np.minimum(cols[None, :] + lead[:, None], right.shape[1] - 1)
    out[:, :right.shape[1]] = np.take_along_axis(right, src, axis=1)
    rows = np.arange(n)
    out[rows, n_whole] = ord('.')
    frac = _digits(micros, 6)
    for k in range(6):
        out[rows, n_whole + 1 + k] = frac[:, k]
    length = n_whole + 7
    for i, text in zip(slow.tolist(), texts):
        out[i, :] = 0
        out[i, :len(text)] = np.frombuffer(text, dtype=np.uint8)
        length[i] = len(text)
    return out, length


def _text_table(texts):
    """Strings -> (uint8[K, W] UTF-8 bytes, lengths) for indexing by row."""
    raw = [t.encode('utf-8') for t in texts]
    if not raw:
        return np.zeros((0, 1), dtype=np.uint8), np.zeros(0, dtype=np.int64)
    fixed = np.array(raw, dtype=bytes)                  # one fixed-width bytes array
    if fixed.itemsize == 0:
        fixed = fixed.astype('S1')
    table = fixed.view(np.uint8).reshape(len(raw), fixed.itemsize)
    return table, np.fromiter(map(len, raw), dtype=np.int64, count=len(raw))


def _int_text(values, suffix=b''):
    """int64 values -> (uint8[N, W] left-aligned decimal text plus ``suffix``, lengths)."""
    n = len(values)
    neg = values < 0
    mag = np.abs(values)
    n_dig = np.ones(n, dtype=np.int64)
    for k in range(1, 19):
        n_dig += mag >= 10 ** k
    width = int(n_dig.max()) if n else 1
    right = _digits(mag, width)
    lead = width - n_dig
    src = np.minimum(np.arange(width)[None, :] + lead[:, None], width - 1)
    body = np.take_along_axis(right, src, axis=1)
    out = np.zeros((n, width + 1 + len(suffix)), dtype=np.uint8)
    out[:, 1:width + 1] = body
    out[neg, 0] = ord('-')
    length = n_dig + neg
    # drop the sign column of non-negative rows by shifting them one byte left
    pos = np.flatnonzero(~neg)
    out[pos, :-1] = out[pos, 1:]
    out[pos, -1] = 0
    rows = np.arange(n)
    for j, c in enumerate(suffix):
        out[rows, length + j] = c
    return out, length + len(suffix)


def _value_text(v):
    """Return ``repr(x)`` of every value as ``(uint8[N, W] text, lengths)``.

    Integers below 1e16 are digits + ``.0`` with numpy; the others go through ``repr`` once
    per distinct bit pattern.
    """
    bits, inverse = np.unique(v.view(np.int64), return_inverse=True)
    values = bits.view(np.float64)
    integral = (np.abs(values) < 1e16) & (values == np.floor(values)) & ~np.signbit(values)
    integral |= (values < 0) & (values == np.floor(values)) & (values > -1e16)
    ints = np.flatnonzero(integral)
    others = np.flatnonzero(~integral)
    itext, ilen = _int_text(values[ints].astype(np.int64), b'.0')
    otext, olen = _text_table([repr(x) for x in values[others].tolist()])
    width = max(itext.shape[1], otext.shape[1])
    table = np.zeros((len(values), width), dtype=np.uint8)
    length = np.zeros(len(values), dtype=np.int64)
    table[ints, :itext.shape[1]], length[ints] = itext, ilen
    table[others, :otext.shape[1]], length[others] = otext, olen
    inverse = inverse.ravel()
    return table[inverse], length[inverse]


def _join_fields(fields):
    """Rows of ``[(uint8[N, W] text, lengths)]`` -> bytes ``a,b,c`` + CRLF per row."""
    n = len(fields[0][1])
    widths = [f.shape[1] for f, _ in fields]
    total = sum(widths) + len(fields) + 1
    mat = np.zeros((n, total), dtype=np.uint8)
    keep = np.zeros((n, total), dtype=bool)
    at = 0
    for k, (text, length) in enumerate(fields):
        w = text.shape[1]
        mat[:, at:at + w] = text
        keep[:, at:at + w] = np.arange(w) < length[:, None]
        at += w
        if k < len(fields) - 1:
            mat[:, at] = ord(',')
            keep[:, at] = True
            at += 1
    mat[:, at:at + 2] = (13, 10)
    keep[:, at:at + 2] = True
    return mat[keep].tobytes()


def write_csv(path, series):
    """Write ``timestamp,signal,value`` rows (time-sorted, absolute timestamps [s]).

    The bytes equal ``csv.writer`` rows of ``f'{t:.6f}'``, the name and ``repr(value)``
    (CRLF line ends), formatted with numpy per chunk of :data:`CSV_CHUNK_ROWS` rows.
    """
    t, k, v, names = _long_table(series)
    name_table, name_len = _text_table([_csv_field(name) for name in names])
    with open(path, 'wb') as handle:
        handle.write(b'timestamp,signal,value\r\n')
        for lo in range(0, len(t), CSV_CHUNK_ROWS):
            sl = slice(lo, lo + CSV_CHUNK_ROWS)
            idx = k[sl]
            handle.write(_join_fields([_stamp_text(t[sl]), (name_table[idx], name_len[idx]),
                                       _value_text(np.ascontiguousarray(v[sl]))]))


def write_parquet(path, series):
    """Write the same long table as Parquet (``signal`` dictionary-encoded)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    t, k, v, names = _long_table(series)
    signal = pa.DictionaryArray.from_arrays(pa.array(k, type=pa.int32()),
                                            pa.array(names, type=pa.string()))
    pq.write_table(pa.table({'timestamp': t, 'signal': signal, 'value': v}), str(path))


def float64_cdr(value):
    """Serialise a ``std_msgs/msg/Float64`` (CDR little-endian) for ``value``."""
    return _CDR_HEADER + struct.pack('<d', value)


def bag_topic(name):
    """Return the absolute bag topic of a series name.

    ``vehicle/speed`` -> ``/vehicle/speed``; ``EEC1.EngSpeed`` -> ``/can/EEC1/EngSpeed``.
    """
    if '.' in name:
        return '/can/' + name.replace('.', '/')
    return '/' + name.lstrip('/')


def write_bag(path, series, storage='sqlite3'):
    """Write a rosbag2 directory: one ``std_msgs/msg/Float64`` topic per series.

    Topic names get a leading ``/``; message timestamps are the absolute frame times [ns].
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    typestore = get_typestore(Stores.ROS2_JAZZY)
    plugin = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}[storage]
    t, k, v, names = _long_table(series)
    writer = Writer(Path(path), version=9, storage_plugin=plugin)
    writer.open()
    try:
        conns = [writer.add_connection(bag_topic(name), 'std_msgs/msg/Float64',
                                       typestore=typestore) for name in names]
        stamps = np.round(t * 1e9).astype(np.int64).tolist()
        for stamp, idx, value in zip(stamps, k.tolist(), v.tolist()):
            writer.write(conns[idx], stamp, float64_cdr(value))
    finally:
        writer.close()


def write_series(out, series, storage='sqlite3'):
    """Write to ``out`` by its suffix: ``.csv``, ``.parquet``, otherwise a bag directory."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix == '.csv':
        write_csv(out, series)
    elif suffix in ('.parquet', '.pq'):
        write_parquet(out, series)
    elif suffix:
        raise ValueError(f'--out {out}: expected FILE.csv, FILE.parquet or a bag directory')
    else:
        if out.exists():
            raise ValueError(f'--out {out}: bag directory already exists')
        write_bag(out, series, storage)
    return out
