"""Vector BLF logs (``.blf``) with numpy, equal to python-can's ``BLFReader``.

The file is a header and a sequence of ``LOBJ`` objects, mostly ``LOG_CONTAINER`` objects
holding zlib-compressed (or stored) streams of further objects. Containers are decompressed
in a Python loop (a few hundred per million frames); the object stream is then parsed with
numpy: every ``LOBJ`` signature is located at once, the chain of object sizes is checked
(each object starts where the previous one ends, up to 7 padding bytes, as python-can looks
for it), and ``CAN_MESSAGE``/``CAN_MESSAGE2``, ``CAN_ERROR_EXT`` and ``CAN_FD_MESSAGE`` fields
are read at their offsets for all objects at once. Other object types are ignored, as
python-can ignores them. A file with ``CAN_FD_MESSAGE_64`` objects is read by python-can.

Timestamps: the object's integer time in 10 µs or 1 ns units, divided by 1e5 or 1e9 (exact
below 2**53, as python-can's ``Decimal`` product rounded to a float), plus the header's start
time. A truncated file, a container that does not decompress or an object chain that breaks
ends the read at the damage with a warning (python-can raises there).
"""
import functools
import struct
import zlib

import numpy as np

from nodes.can.logreport import LogDamaged
from nodes.can.textlog import Block, int_channels
from nodes.can import frames as frames_mod

_FILE_HEADER = struct.Struct('<4sLBBBBBBBBQQLL8H8H')
_OBJ_BASE = struct.Struct('<4sHHLL')
_CONTAINER = struct.Struct('<H6xL4x')
CAN_MESSAGE, LOG_CONTAINER, CAN_ERROR_EXT, CAN_MESSAGE2 = 1, 10, 73, 86
CAN_FD_MESSAGE, CAN_FD_MESSAGE_64 = 100, 101
#: Decompressed bytes parsed at once (cache-sized; 1.3x faster per frame than 32 MB).
STREAM_BYTES = 2 << 20
_DLC2LEN = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64] + [64] * 240)
_SIG = np.frombuffer(b'LOBJ', dtype=np.uint8)
#: Little-endian masks of the first k bytes of a 64-bit word, k = 0..8.
_LOW_BYTES = np.array([(1 << (8 * k)) - 1 for k in range(9)], dtype=np.uint64)


class UseFallback(Exception):
    """The file holds objects this reader leaves to python-can."""


def _u(buf, pos, nbytes):
    """Little-endian unsigned integers of ``nbytes`` at byte offsets ``pos`` (uint64)."""
    out = np.zeros(len(pos), dtype=np.uint64)
    for k in range(nbytes):
        out |= buf[pos + k].astype(np.uint64) << np.uint64(8 * k)
    return out


def systemtime_to_timestamp(st):
    """python-can's conversion of the header's SYSTEMTIME (UTC) to POSIX seconds (0 if bad)."""
    import datetime
    try:
        return datetime.datetime(st[0], st[1], st[3], st[4], st[5], st[6], st[7] * 1000,
                                 tzinfo=datetime.timezone.utc).timestamp()
    except ValueError:
        return 0


def _rows(buf, pos, width):
    """``buf[pos + k]`` for k < width as a matrix."""
    return np.lib.stride_tricks.sliding_window_view(buf, width)[pos]


class _Stream:
    """Parser of the concatenated object stream of the containers."""

    def __init__(self, start_time):
        self.start_time = start_time

    def parse(self, data, final):
        """Parse ``data``; returns (frames, channels, bytes consumed, error or None)."""
        buf = np.frombuffer(data, dtype=np.uint8)
        n = len(buf)
        if n < 4:
            return None, n if final else 0, None
        regular = self._regular(buf)
        if regular is not None and (not final or regular[1] == n):
            return regular[0], (n if final else regular[1]), None
        hit = np.flatnonzero(buf[:-3] == 76)                  # 'L', then 'OBJ' after it
        hit = hit[(buf[hit + 1] == 79) & (buf[hit + 2] == 66) & (buf[hit + 3] == 74)]
        cand = hit[hit + 16 <= n]
        chain, error = self._chain(buf, cand)
        if not len(chain):
            return None, (n if final else 0), error
        end = chain + _u(buf, chain + 8, 4).astype(np.int64)
        complete = end <= n
        if complete.all():
            consumed = int(end[-1])
        else:                        # continues in the next container: keep it for later
            k = int(np.argmin(complete))
            consumed, chain = int(chain[k]), chain[:k]
        if final:
            consumed = n
        return self._objects(buf, chain) if len(chain) else None, consumed, error

    def _regular(self, buf):
        """(block, bytes consumed) when ``buf`` is a run of equal CAN messages, else None.

        The usual stream (one writer, classic frames only): ``CAN_MESSAGE`` or
        ``CAN_MESSAGE2`` objects of one size and header version, each followed by its
        ``size % 4`` padding bytes, from byte 0 on. Their fields are read through one strided
        structured view of the buffer, without locating signatures or copying records;
        python-can visits exactly these objects. Anything else returns None (the general parser).
        """
        n = len(buf)
        if n < 16 or bytes(buf[:4]) != b'LOBJ':
            return None
        version, size, kind = (int(buf[6]) | int(buf[7]) << 8,
                               int.from_bytes(bytes(buf[8:12]), 'little'),
                               int.from_bytes(bytes(buf[12:16]), 'little'))
        if kind not in (CAN_MESSAGE, CAN_MESSAGE2) or version not in (1, 2):
            return None
        dt = _KINDS[(CAN_MESSAGE, CAN_MESSAGE2)][version]
        if size < dt.itemsize or size % 4 or n < size:
            return None
        count = n // size
        rec = np.ndarray((count,), dtype=dt, buffer=buf, strides=(size,))
        head = np.ndarray((count, 4), dtype='<u4', buffer=buf, strides=(size, 4))
        want = np.array([_SIG.view('<u4')[0], version << 16, size, kind], dtype=np.uint32)
        if (head[:, 0] != want[0]).any() or (head[:, 3] != want[3]).any() \
                or (head[:, 2] != want[2]).any() or ((head[:, 1] >> 16) != version).any():
            return None
        words = np.ndarray((count,), dtype='<u8', buffer=buf, offset=dt.fields['data'][1],
                           strides=(size,))
        remote = (rec['mflags'] & 0x80) != 0
        nbytes = np.minimum(rec['dlc'], 8)
        nbytes[remote] = 0                          # can.Message drops remote data
        data = np.empty((count, 8), dtype=np.uint8)
        np.bitwise_and(words, _LOW_BYTES[nbytes], out=data.view('<u8').reshape(-1))
        ident = rec['id']
        frames = frames_mod.FrameArrays(
            timestamp=_stamps(rec['ticks'], rec['flags']) + self.start_time,
            arbitration_id=ident & np.uint32(0x1FFFFFFF), is_extended=ident >= 0x80000000,
            dlc=nbytes, data=data, is_error=np.zeros(count, bool), is_remote=remote)
        channel = rec['channel'].astype(np.int64)
        channel -= 1
        return Block(frames, int_channels(channel)), count * size

    def _chain(self, buf, cand):
        """Objects python-can visits: first LOBJ in [pos, pos+8), pos = previous end."""
        if not len(cand) or cand[0] >= 8:
            return cand[:0], (None if not len(cand) else 'no object at the stream start')
        size = _u(buf, cand + 8, 4).astype(np.int64)
        nxt = cand + np.maximum(size, 16)
        succ = np.searchsorted(cand, nxt)
        good = (succ == np.arange(1, len(cand) + 1))
        ok_gap = np.ones(len(cand), dtype=bool)
        ok_gap[:-1] = cand[1:] < nxt[:-1] + 8
        if good[:-1].all() and ok_gap[:-1].all():
            return cand, None
        # a signature inside a payload, or a gap: follow the chain object by object
        succ_l, cand_l, nxt_l = succ.tolist(), cand.tolist(), nxt.tolist()
        out, i, error = [], 0, None
        while i < len(cand_l):
            out.append(cand_l[i])
            j = succ_l[i]
            if j >= len(cand_l):
                break
            if cand_l[j] >= nxt_l[i] + 8:
                if nxt_l[i] + 8 <= len(buf):
                    error = f'object chain broken at stream byte {nxt_l[i]}'
                break
            i = j
        return np.array(out, dtype=np.int64), error

    def _objects(self, buf, pos):
        """Frames of the CAN objects at ``pos`` (file order)."""
        head = _rows(buf, pos, 16).copy().view(_BASE_DT).ravel()
        kind, version = head['kind'], head['version']
        if np.any(kind == CAN_FD_MESSAGE_64):
            raise UseFallback('CAN_FD_MESSAGE_64 objects')
        keep = np.isin(kind, [CAN_MESSAGE, CAN_MESSAGE2, CAN_ERROR_EXT, CAN_FD_MESSAGE]) & \
            np.isin(version, [1, 2])
        pos, kind, version = pos[keep], kind[keep], version[keep]
        n = len(pos)
        out = {'stamp': np.zeros(n), 'ident': np.zeros(n, np.uint32),
               'channel': np.zeros(n, np.int64), 'nbytes': np.zeros(n, np.int64),
               'dlc': np.zeros(n, np.int64), 'remote': np.zeros(n, bool),
               'error': np.zeros(n, bool), 'ext': np.zeros(n, bool)}
        width = 64 if np.any(kind == CAN_FD_MESSAGE) else 8
        data = np.zeros((n, width), dtype=np.uint8)
        padded = np.concatenate([buf, np.zeros(128, dtype=np.uint8)])
        limit = len(buf)
        for group_kind, dtype in _KINDS.items():
            for ver in (1, 2):
                sel = np.flatnonzero(np.isin(kind, group_kind) & (version == ver))
                if not len(sel):
                    continue
                dt = dtype[ver]
                sel = sel[pos[sel] + dt.itemsize <= limit]
                rec = _rows(padded, pos[sel], dt.itemsize).copy().view(dt).ravel()
                self._fill(rec, sel, out, data, group_kind)
        return self._block(out, data, width)

    def _block(self, out, data, width):
        """The :class:`Block` of the filled field arrays (data beyond each length zeroed)."""
        nb = out['nbytes']
        used = int(nb.max()) if len(nb) else 0
        if width == 8:
            data.view('<u8')[:, 0] &= _LOW_BYTES[nb]
        else:
            data[np.arange(width) >= nb[:, None]] = 0
        frames = frames_mod.FrameArrays(
            timestamp=out['stamp'] + self.start_time, arbitration_id=out['ident'],
            is_extended=out['ext'], dlc=np.where(nb > 0, np.minimum(nb, out['dlc']), 0)
            .astype(np.uint8), data=data[:, :max(8, used)], is_error=out['error'],
            is_remote=out['remote'])
        return Block(frames, int_channels(out['channel']))

    @staticmethod
    def _fill(rec, sel, out, data, group_kind):
        """Copy one group of records (one object kind and header version) into ``out``."""
        out['stamp'][sel] = _stamps(rec['ticks'], rec['flags'])
        ident = rec['id']
        out['ident'][sel] = ident & 0x1FFFFFFF
        out['ext'][sel] = (ident & 0x80000000) != 0
        out['channel'][sel] = rec['channel'].astype(np.int64) - 1
        dlc = rec['dlc'].astype(np.int64)
        if group_kind == (CAN_ERROR_EXT,):
            out['error'][sel] = True
            out['nbytes'][sel] = np.minimum(dlc, 8)
            out['dlc'][sel] = dlc
            data[sel, :8] = rec['data']
            return
        remote = (rec['mflags'] & 0x80) != 0
        out['remote'][sel] = remote
        if group_kind == (CAN_FD_MESSAGE,):
            nbytes = np.minimum(rec['valid'].astype(np.int64), 64)
            out['dlc'][sel] = _DLC2LEN[dlc]
            data[sel, :64] = rec['data']
        else:
            nbytes = np.minimum(dlc, 8)
            out['dlc'][sel] = dlc
            data[sel, :8] = rec['data']
        out['nbytes'][sel] = np.where(remote, 0, nbytes)   # can.Message drops remote data


def _stamps(ticks, flags):
    """Object times [s] from ticks: 10 µs units when ``flags`` is 1, else 1 ns units."""
    stamp = ticks.astype(np.float64)
    ten_us = flags == 1
    if ten_us.all():
        stamp /= 1e5
    elif not ten_us.any():
        stamp /= 1e9
    else:
        stamp /= np.where(ten_us, 1e5, 1e9)
    big = np.flatnonzero(ticks >= np.uint64(2 ** 53))
    if len(big):
        from decimal import Decimal
        for i in big.tolist():
            factor = Decimal('1e-5') if flags[i] == 1 else Decimal('1e-9')
            stamp[i] = float(Decimal(int(ticks[i])) * factor)
    return stamp


def _record(version, body):
    """Structured dtype of one object: base header, v1/v2 header, then ``body`` fields."""
    head = [('sig', 'S4'), ('hsize', '<u2'), ('version', '<u2'), ('size', '<u4'),
            ('kind', '<u4'), ('flags', '<u4')]
    head += ([('client', '<u2'), ('objver', '<u2'), ('ticks', '<u8')] if version == 1 else
             [('tstatus', 'u1'), ('pad', 'u1'), ('objver', '<u2'), ('ticks', '<u8'),
              ('orig', '<u8')])
    return np.dtype(head + body)


_BASE_DT = np.dtype([('sig', 'S4'), ('hsize', '<u2'), ('version', '<u2'), ('size', '<u4'),
                     ('kind', '<u4')])
_CLASSIC = [('channel', '<u2'), ('mflags', 'u1'), ('dlc', 'u1'), ('id', '<u4'),
            ('data', 'u1', (8,))]
_ERROR = [('channel', '<u2'), ('length', '<u2'), ('eflags', '<u4'), ('ecc', 'u1'),
          ('position', 'u1'), ('dlc', 'u1'), ('pad2', 'u1'), ('frame_length', '<u4'),
          ('id', '<u4'), ('flags_ext', '<u2'), ('pad3', '<u2'), ('data', 'u1', (8,))]
_FD = [('channel', '<u2'), ('mflags', 'u1'), ('dlc', 'u1'), ('id', '<u4'),
       ('frame_length', '<u4'), ('bit_count', 'u1'), ('fd_flags', 'u1'), ('valid', 'u1'),
       ('pad2', 'u1', (5,)), ('data', 'u1', (64,))]
_KINDS = {(CAN_MESSAGE, CAN_MESSAGE2): {v: _record(v, _CLASSIC) for v in (1, 2)},
          (CAN_ERROR_EXT,): {v: _record(v, _ERROR) for v in (1, 2)},
          (CAN_FD_MESSAGE,): {v: _record(v, _FD) for v in (1, 2)}}


def _zlib_inflate(payload):
    """python-can's decompression of a container: a cut stream gives what it holds."""
    return zlib.decompressobj().decompress(payload)


@functools.lru_cache(maxsize=None)
def _inflater():
    """Container decompression: ISA-L's inflate when installed, else zlib's.

    ISA-L (``isal``, installed with asammdf) inflates these streams in about 0.6 of zlib's
    time. Whatever it rejects (a damaged stream) is decompressed again by zlib, so output
    and errors stay python-can's.
    """
    try:
        from isal import isal_zlib
    except ImportError:
        return _zlib_inflate

    def inflate(payload):
        try:
            return isal_zlib.decompressobj().decompress(payload)
        except Exception:  # noqa: BLE001 - damaged stream: zlib says what python-can says
            return _zlib_inflate(payload)
    return inflate


def _containers(raw, report):
    """Yield decompressed container payloads in file order; damage ends with a warning."""
    if len(raw) < _FILE_HEADER.size:
        raise LogDamaged(f'{report.path}: not a BLF file (only {len(raw)} bytes)')
    header = _FILE_HEADER.unpack_from(raw)
    if header[0] != b'LOGG':
        raise LogDamaged(f'{report.path}: not a BLF file (no LOGG signature)')
    pos = header[1]
    inflate = _inflater()
    while pos < len(raw):
        if pos + _OBJ_BASE.size > len(raw):
            report.truncated = True
            report.warn(f'file ends inside an object header at byte {pos}')
            return
        signature, _, _, size, kind = _OBJ_BASE.unpack_from(raw, pos)
        if signature != b'LOBJ':
            report.truncated = True
            report.warn(f'no object signature at byte {pos} (damaged); decoded up to there')
            return
        body = raw[pos + _OBJ_BASE.size:pos + size]
        end = pos + size
        pos = end + size % 4
        if kind != LOG_CONTAINER:
            continue
        if end > len(raw):
            report.truncated = True
            report.warn(f'file cut inside a container (byte {len(raw)} of {end})')
        if len(body) < _CONTAINER.size:
            return
        method, _ = _CONTAINER.unpack_from(body)
        payload = body[_CONTAINER.size:]
        if method == 0:
            yield payload
        elif method == 2:
            try:
                yield inflate(payload)
            except zlib.error as exc:
                report.truncated = True
                report.warn(f'container at byte {end - size} does not decompress ({exc}); '
                            'decoded up to there')
                return
        else:
            report.warn(f'container with unknown compression method {method} skipped')


def read_blocks(path, report):
    """Yield :class:`~nodes.can.textlog.Block` of a BLF file."""
    from nodes.can.logs import read_bytes
    report.format, report.variant = 'blf', 'Vector BLF'
    raw, cut = read_bytes(path)
    if cut:
        report.truncated = True
        report.warn('gzip stream cut short; decoded what it holds')
    if len(raw) >= _FILE_HEADER.size and raw[:4] == b'LOGG':
        start = systemtime_to_timestamp(_FILE_HEADER.unpack_from(raw)[14:22])
    else:
        start = 0.0
    stream = _Stream(start)
    try:
        pending, size, frames_out = [], 0, 0
        for part in _containers(raw, report):
            pending.append(part)
            size += len(part)
            if size >= STREAM_BYTES:
                block, rest, error = _flush(stream, pending, False, report)
                pending, size = [rest], len(rest)
                if block is not None:
                    frames_out += len(block.frames)
                    yield block
                if error:
                    return
        block, _, _ = _flush(stream, pending, True, report)
        if block is not None:
            frames_out += len(block.frames)
            yield block
    except UseFallback as exc:
        if frames_out:
            raise LogDamaged(f'{report.path}: {exc} after {frames_out} frames') from None
        report.warn(f'{exc}: read by python-can')
        from nodes.can.logs import _python_can_blocks
        yield from _python_can_blocks(path, report)


def _flush(stream, pending, final, report):
    data = b''.join(pending)
    block, consumed, error = stream.parse(data, final)
    if error:
        report.truncated = True
        report.warn(f'{error} (damaged); decoded up to there')
    return block, data[consumed:], error
