"""Reading and writing rosbag2 bags (sqlite3 and mcap) with the pure-Python ``rosbags`` library.

No ROS install is needed: the typestore is rosbags' copy of ROS 2 Jazzy's standard messages
(``get_typestore(Stores.ROS2_JAZZY)``); types a bag defines itself (``can_msgs/msg/Frame``,
vendor messages) are registered from the definitions stored in the bag (``AnyReader`` does
that with ``get_types_from_msg``; :func:`register_msg` does it for writers).

Fast paths: ``std_msgs/msg/Float64`` is 4 bytes of CDR encapsulation header and one
little-endian double at offset 4 (the payload starts 8-aligned), so whole batches are decoded
and encoded with numpy (:func:`decode_float64`, :func:`encode_float64`); anything else, or a
big-endian message, falls back to ``rosbags`` (the fast path is tested equal to it).
A damaged storage file (cut, a bad page or chunk) is salvaged into the temporary directory
and read as far as it is intact (:func:`salvage_mcap`, :func:`salvage_sqlite`,
:func:`salvage_ros1`; :func:`iter_messages` counts what is lost); bags with nothing intact
raise :class:`BagError` (a ``ValueError``: the CLI prints one line and exits 2).
"""
from collections import Counter, defaultdict
from contextlib import contextmanager
import functools
from io import BytesIO
import json
from pathlib import Path
import sqlite3
import threading

import numpy as np

FLOAT64 = 'std_msgs/msg/Float64'
CDR_LE = b'\x00\x01\x00\x00'     # CDR encapsulation header: little-endian plain CDR
STORAGES = ('sqlite3', 'mcap')
NS = 1_000_000_000

_F64_RECORD = np.dtype([('hdr', '<u4'), ('data', '<f8')])      # 12 bytes, packed
# MCAP Message record up to its data: opcode 0x05, record length, channel id, sequence,
# log time, publish time (little-endian, packed: 31 bytes)
_MCAP_MSG_HEAD = [('op', 'u1'), ('length', '<u8'), ('channel', '<u2'), ('sequence', '<u4'),
                  ('log_time', '<u8'), ('publish_time', '<u8')]
MCAP_CHUNK_BYTES = 2**20         # rosbags' chunk size (closes a chunk past 1 MiB)
_LE_HDR_U32 = int.from_bytes(CDR_LE, 'little')


class BagError(ValueError):
    """A bag that cannot be read or written (message names the bag and the cause)."""


@functools.lru_cache(maxsize=None)
def jazzy_typestore():
    """rosbags typestore with the ROS 2 Jazzy standard message types."""
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def typestore_with(definitions=None):
    """A Jazzy typestore plus custom types ``{msgtype: msg definition text}``."""
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    for msgtype, text in (definitions or {}).items():
        register_msg(store, msgtype, text)
    return store


def register_msg(store, msgtype, text):
    """Register one ``.msg`` definition (``get_types_from_msg``) in ``store``."""
    from rosbags.typesys import get_types_from_msg
    store.register(get_types_from_msg(text, msgtype))


def _storage_errors():
    """Errors of the storage libraries below rosbags: apsw (its SQLite driver), zstd, lz4.

    A damaged page of a ``.db3`` raises ``apsw.CorruptError``, a damaged zstd frame
    ``ZstdError``: neither is a rosbags error class.
    """
    found = [sqlite3.DatabaseError]
    for module, name in (('apsw', 'Error'), ('compression.zstd', 'ZstdError'),
                         ('backports.zstd', 'ZstdError'), ('zstandard', 'ZstdError')):
        try:
            found.append(getattr(__import__(module, fromlist=[name]), name))
        except (ImportError, AttributeError):
            pass
    from rosbags.rosbag1 import ReaderError as Ros1ReaderError
    return tuple(found) + (Ros1ReaderError,)


def _open_errors():
    """Exceptions rosbags raises for bags it cannot open (plus storage and I/O errors)."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag2 import ReaderError
    from rosbags.serde import SerdeError
    return (AnyReaderError, ReaderError, SerdeError, KeyError,
            EOFError, AssertionError, UnicodeDecodeError, IndexError, TypeError, OSError,
            ValueError, RuntimeError) + _storage_errors()


def _read_errors():
    """Exceptions that mean "the bag is broken" while messages are read or deserialised."""
    import struct
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag2 import ReaderError
    from rosbags.serde import SerdeError
    return (AnyReaderError, ReaderError, SerdeError, EOFError,
            struct.error) + _storage_errors()


def describe_error(path, exc):
    """One-line description of why a bag could not be read."""
    text = ' '.join(str(exc).split()) or exc.__class__.__name__
    if isinstance(exc, sqlite3.DatabaseError) or type(exc).__module__.startswith('apsw'):
        text = f'sqlite3 storage unreadable ({text})'
    return f'{path}: cannot read bag: {text} (corrupt, truncated or not a rosbag2 bag?)'


def _definition_types(connection):
    """Types of a connection's stored definition (ros2msg or ros2idl), as AnyReader parses them.

    Raises whatever the rosbags parsers raise for a definition they cannot read.
    """
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg
    msgdef = connection.msgdef
    if msgdef.format == MessageDefinitionFormat.MSG:
        return get_types_from_msg(msgdef.data, connection.msgtype)
    types = {}
    sep = '=' * 80 + '\n'
    if msgdef.data.startswith(f'{sep}IDL: '):
        for part in msgdef.data.split(sep)[1:]:
            header, idl = part.split('\n', 1)
            if not header.startswith('IDL: '):
                raise ValueError(f'IDL section header {header!r}')
            types.update(get_types_from_idl(idl))
    else:
        types.update(get_types_from_idl(msgdef.data))
    return types


def _schema_problem(connection, exc, limit=100):
    """Why a stored definition cannot be parsed, on one short line."""
    if any(line.strip() == '---' for line in connection.msgdef.data.splitlines()):
        return 'schema is a service definition (request --- response), not a message'
    text = ' '.join(str(exc).split()) or exc.__class__.__name__
    if len(text) > limit:
        text = text[:limit - 3] + '...'
    return f'schema cannot be parsed ({text})'


def _tolerant_reader_class():
    """``AnyReader`` that skips the connections whose schema it cannot use, instead of the bag.

    rosbags' ``AnyReader.open`` parses every stored definition and checks every RIHS01
    hash; one failure (a rosbag2 service-event connection ``*/_service_event`` whose schema
    is the ``.srv`` text, an empty or foreign schema) rejects the whole bag. This subclass
    does the same work per connection (rosbags 0.11.9, pinned in requirements.txt): a
    connection whose definition cannot be parsed, whose type stays undefined or whose hash
    differs (RIHS01 for ROS 2, the md5 sum of the definition for ROS 1) is left out of
    ``connections`` and listed in ``skipped`` as ``(connection, reason)``; the others read
    as usual. Types without a stored definition come from the default typestore (Jazzy).
    With ``decompress_messages`` (rosbag2 message compression, set by :func:`open_bag`)
    ``messages()`` undoes the zstd frame of each message; one that does not decompress is
    skipped and counted in ``frames_skipped``.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_typestore, Stores

    class TolerantReader(AnyReader):
        skipped = ()
        decompress_messages = False     # zstd frames (message compression) undone here
        frames_skipped = 0              # frames that did not decompress (damaged)

        def messages(self, *args, **kwargs):
            items = super().messages(*args, **kwargs)
            if not self.decompress_messages:
                yield from items
                return
            for conn, t, raw in items:
                try:
                    data = _zstd_decompress(raw)
                except Exception:  # noqa: BLE001 - one damaged frame costs that message
                    self.frames_skipped += 1
                    continue
                yield conn, t, data

        def _open(self):
            for reader in self.readers:
                self.stack.enter_context(reader)
            connections = [c for r in self.readers for c in r.connections]
            skipped, types = {}, {}
            for conn in connections:
                if conn.msgdef.format == MessageDefinitionFormat.NONE:
                    continue
                try:
                    types.update(_definition_types(conn))
                except Exception as exc:  # noqa: BLE001 - any parser failure skips the topic
                    skipped[conn.id] = (conn, _schema_problem(conn, exc))
            default = self.default_typestore
            if default is not None and any(c.msgtype not in types for c in connections):
                types = dict(default.fielddefs, **types)
            store = get_typestore(Stores.EMPTY)
            store.register(types)
            # ROS 2 connections carry the RIHS01 hash, ROS 1 ones the md5 sum of the
            # ROS 1 definition (what AnyReader compares for each)
            digest = store.hash_rihs01 if self.is2 else (
                lambda msgtype: store.generate_msgdef(msgtype)[1])
            hashes = {}
            for conn in connections:
                if conn.id in skipped:
                    continue
                if conn.msgtype not in store.fielddefs:
                    skipped[conn.id] = (conn, 'no definition of the type in the bag or in '
                                              'the ROS 2 Jazzy types')
                    continue
                if conn.digest and conn.msgdef.format != MessageDefinitionFormat.NONE:
                    try:
                        have = hashes.setdefault(conn.msgtype, digest(conn.msgtype))
                    except Exception as exc:  # noqa: BLE001 - a dependency is undefined
                        skipped[conn.id] = (conn, f'schema incomplete (no type {exc})')
                        continue
                    if have != conn.digest:
                        skipped[conn.id] = (conn, f'type hash {conn.digest} differs from '
                                                  f'its definition ({have})')
            self.connections = [c for c in connections if c.id not in skipped]
            self.skipped = list(skipped.values())
            self.typestore = store

    return TolerantReader


_PATCH_LOCK = threading.Lock()


@contextmanager
def _foreign_schema_encodings_as_undefined():
    """While opening: an MCAP schema of an encoding rosbags does not know has no definition.

    rosbag2 writes schema encoding ``unknown`` with an empty text for a type whose definition
    it cannot find; rosbags 0.11.9 (``storage_mcap.get_msgdef``) raises ``KeyError`` for it
    and the bag cannot be opened. The connection then has no stored definition, and
    :func:`_tolerant_reader_class` skips it unless Jazzy defines its type.
    """
    from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat
    from rosbags.rosbag2 import storage_mcap
    original = storage_mcap.get_msgdef

    def get_msgdef(schema):
        if schema is not None and schema.encoding not in ('ros2msg', 'ros2idl', 'omgidl', ''):
            return MessageDefinition(MessageDefinitionFormat.NONE, '')
        return original(schema)

    with _PATCH_LOCK:
        storage_mcap.get_msgdef = get_msgdef
        try:
            yield
        finally:
            storage_mcap.get_msgdef = original


def open_notes(reader):
    """Notes of :func:`open_bag`: how the bag was opened, one per connection it left out."""
    return list(getattr(reader, 'open_notes', ())) + [
        f'skipped topic {c.topic} ({c.msgtype}): {reason}'
        for c, reason in getattr(reader, 'skipped', ())]


def storage_target(path):
    """What to open for a bag path: ``(path, notes)``; a directory without metadata.yaml.

    rosbags opens a single ``.db3``/``.mcap`` file without metadata, so a directory whose
    ``metadata.yaml`` is missing but that holds exactly one storage file is read through
    that file (nothing is written). With several files (a split bag) or compressed files
    the message names the ``ros2 bag reindex`` command that rebuilds the metadata.
    """
    path = Path(path)
    if not path.is_dir() or (path / 'metadata.yaml').exists():
        return path, []
    files = sorted(p for p in path.iterdir() if p.suffix in ('.db3', '.mcap') and p.is_file())
    packed = sorted(p for p in path.iterdir()
                    if p.name.endswith(('.db3.zstd', '.mcap.zstd')))
    if len(files) == 1 and not packed:
        return files[0], [f'{path} has no metadata.yaml: read its only storage file '
                          f'{files[0].name}']
    if not files and not packed:
        raise BagError(f'{path}: not a rosbag2 bag: no metadata.yaml and no .db3 or .mcap '
                       f'file in it')
    found = files + packed
    storage = 'mcap' if any('.mcap' in p.name for p in found) else 'sqlite3'
    names = ', '.join(p.name for p in found[:4]) + (', ...' if len(found) > 4 else '')
    raise BagError(f'{path}: no metadata.yaml, and its {len(found)} storage files ({names}) '
                   f'cannot be read in order without it: rebuild it with ROS 2, '
                   f'"ros2 bag reindex {path} -s {storage}", then read the directory again')


MCAP_MAGIC = b'\x89MCAP0\r\n'


def _decompress_prefix(comp, data):
    """As much of a compressed chunk as decompresses (all of it when it is intact)."""
    if not comp:
        return bytes(data)
    if comp == 'zstd':
        try:
            from compression import zstd
        except ImportError:
            from backports import zstd
        dec = zstd.ZstdDecompressor()
    elif comp == 'lz4':
        import lz4.frame
        dec = lz4.frame.LZ4FrameDecompressor()
    else:
        return b''
    out = []
    step = 1 << 16
    try:
        for a in range(0, len(data), step):
            out.append(dec.decompress(bytes(data[a:a + step])))
    except Exception:  # noqa: BLE001 - damaged from here on
        pass
    return b''.join(out)


def _chunk(body):
    """Decompress an MCAP Chunk record body: ``(records, complete)``.

    The records of a cut chunk are the part that decompresses; those of a chunk failing its
    size or CRC check are None.
    """
    import zlib
    try:
        size = int.from_bytes(body[16:24], 'little')
        crc = int.from_bytes(body[24:28], 'little')
        n = int.from_bytes(body[28:32], 'little')
        comp = bytes(body[32:32 + n]).decode()
        m = int.from_bytes(body[32 + n:40 + n], 'little')
        data = body[40 + n:40 + n + m]
        data = _decompress_prefix(comp, data)
        if 40 + n + m > len(body):              # cut: keep the complete records in it
            return data, False
        if len(data) != size or (crc and zlib.crc32(data) != crc):
            return None, True
        return data, True
    except Exception:  # noqa: BLE001 - any failure: the chunk is damaged
        return None, True


def _complete_records(data):
    """Keep the Schema, Channel and Message records of a chunk's data.

    Up to the first one that does not fit (cut) or is not one of those: ``(bytes, whether
    all of it was walked)``.
    """
    out, off = [], 0
    while off + 9 <= len(data):
        end = off + 9 + int.from_bytes(data[off + 1:off + 9], 'little')
        if end > len(data) or data[off] not in (0x03, 0x04, 0x05):
            break
        if data[off] != 0x05 or end - off >= 9 + 22:     # a Message holds 22 bytes of ids
            out.append(data[off:end])
        else:
            break
        off = end
    return b''.join(out), off == len(data)


def salvage_mcap(src, dst):
    """Copy the intact records of a damaged MCAP file to ``dst``.

    Returns ``(count of chunks dropped, bytes cut at the end)``, or None when not even the
    header is intact.

    Records are length-prefixed, so the data section is walked from the start: a record
    that runs past the end of the file (a recorder stopped before closing it) ends the
    walk, keeping the complete records of the chunk it cuts; a Chunk that does not
    decompress to its size or CRC is dropped and the walk goes on; inside a chunk the
    records are walked too, and kept up to one that does not fit (a damaged length; chunks
    without CRC); an unknown opcode ends the walk. Chunks dropped or kept in part are
    counted. The copy gets a DataEnd record and a footer without
    summary, which rosbags reads by scanning. The input is only read.
    """
    import mmap
    with open(src, 'rb') as fh:
        size = fh.seek(0, 2)
        if size < 8 + 9:
            return None
        raw = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            if raw[:8] != MCAP_MAGIC or raw[8] != 0x01:
                return None
            dropped, off = 0, 8
            with open(dst, 'wb') as out:
                out.write(MCAP_MAGIC)
                while off + 9 <= size:
                    op = raw[off]
                    end = off + 9 + int.from_bytes(raw[off + 1:off + 9], 'little')
                    if not 0x01 <= op <= 0x10 or op in (0x02, 0x0F) or (
                            op == 0x01 and off != 8):
                        break
                    if op == 0x06:
                        data, whole = _chunk(raw[off + 9:min(end, size)])
                        if data is None:
                            dropped += 1
                            off = end
                            continue
                        # its records, unchunked (no index needed), up to a damaged one
                        records, clean = _complete_records(data)
                        out.write(records)
                        if not whole:           # the chunk the file ends in
                            break
                        dropped += not clean
                    elif end > size:
                        break
                    elif op in (0x01, 0x03, 0x04, 0x05):   # indexes would point nowhere
                        out.write(raw[off:end])
                    off = end
                out.write(b'\x0f' + (4).to_bytes(8, 'little') + bytes(4))
                out.write(b'\x02' + (20).to_bytes(8, 'little') + bytes(20) + MCAP_MAGIC)
            tail = size - off
            if off + 9 <= size and raw[off] in (0x02, 0x0F):
                tail = 0                    # the data section ended as written
            return dropped, tail
        finally:
            raw.close()


def salvage_sqlite(src, dst, expected=None):
    """Copy the readable rows of a damaged rosbag2 ``.db3`` to ``dst``.

    Returns ``(rows copied, rows unreadable)``, or None when not even its schema can be read.

    A cut file is taken at its whole pages, with the page count of its header set to them
    (SQLite refuses a file shorter than its header says), in a working copy next to
    ``dst`` opened with ``writable_schema`` (an index whose root page was cut no longer
    stops the schema from loading). Each message is then looked up by its ``id`` (1, 2, ...
    as rosbag2 and rosbags write them): a row on a lost or damaged page costs that row;
    the lookups go up to ``expected`` rows (metadata.yaml) or until 4096 ids in a row give
    nothing. The other tables are copied as far as they read. The input is only read.
    """
    work = Path(dst).with_name(Path(dst).stem + '_work.db3')
    import shutil
    with open(src, 'rb') as fi, open(work, 'wb') as fo:
        shutil.copyfileobj(fi, fo)
    with open(work, 'r+b') as fh:
        head = fh.read(100)
        if len(head) < 100 or head[:16] != b'SQLite format 3\x00':
            return None
        page = int.from_bytes(head[16:18], 'big')
        page = 65536 if page == 1 else page
        pages = fh.seek(0, 2) // page
        if pages < 2:
            return None
        fh.truncate(pages * page)
        fh.seek(28)
        fh.write(pages.to_bytes(4, 'big'))
    con = sqlite3.connect(work)
    out = sqlite3.connect(dst)
    try:
        con.execute('PRAGMA writable_schema=ON')
        objects = con.execute("SELECT type, name, sql FROM sqlite_master WHERE sql IS NOT "
                              "NULL AND name NOT LIKE 'sqlite_%' ORDER BY type = 'index'"
                              ).fetchall()
        tables = [name for kind, name, _ in objects if kind == 'table']
        if 'messages' not in tables or 'topics' not in tables:
            return None
        for _, _, sql in objects:
            out.execute(sql)
        for table in tables:
            if table == 'messages':
                continue
            try:
                rows = con.execute(f'SELECT * FROM "{table}"').fetchall()
            except sqlite3.DatabaseError:
                rows = []
            if rows:
                marks = ', '.join('?' * len(rows[0]))
                out.executemany(f'INSERT INTO "{table}" VALUES ({marks})', rows)
        got, bad, misses, i, last_ok, batch = 0, 0, 0, 0, 0, []
        look = 'SELECT id, topic_id, timestamp, data FROM messages WHERE id = ?'
        while (i < expected) if expected else (misses < 4096):
            i += 1
            try:
                row = con.execute(look, (i,)).fetchone()
            except sqlite3.DatabaseError:
                row, bad = None, bad + 1
            if row is None:
                misses += 1
                continue
            misses, last_ok = 0, i
            batch.append(row)
            got += 1
            if len(batch) >= 10_000:
                out.executemany('INSERT INTO messages VALUES (?, ?, ?, ?)', batch)
                batch = []
        if batch:
            out.executemany('INSERT INTO messages VALUES (?, ?, ?, ?)', batch)
        out.commit()
        unreadable = bad if expected else max(0, bad - (i - last_ok))
        return got, unreadable
    except sqlite3.DatabaseError:
        return None
    finally:
        con.close()
        out.close()
        work.unlink()


ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'


def _zstd_decompress(data):
    try:
        from compression import zstd
    except ImportError:
        from backports import zstd
    return zstd.decompress(data)


def _metadata_compression(path):
    """Return the compression_mode of a bag directory's metadata.yaml.

    'none', 'file' or 'message'; None without a readable metadata.yaml.
    """
    meta = Path(path) / 'metadata.yaml'
    if not meta.is_file():
        return None
    try:
        import yaml
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        return str(info.get('compression_mode') or 'none').lower()
    except Exception:  # noqa: BLE001 - a damaged metadata.yaml says nothing
        return None


def _first_message_is_zstd(reader):
    """Whether the first message is a zstd frame (a CDR message starts with byte 0)."""
    if not reader.connections:
        return False
    try:
        for _, _, raw in reader.messages():
            return bytes(raw[:4]) == ZSTD_MAGIC
    except Exception:  # noqa: BLE001 - a damaged first message: read as it is
        return False
    return False


ROS1_MAGIC = b'#ROSBAG V2.0\n'


def _ros1_fields(blob):
    """The ``name=value`` fields of a ROS 1 record header (ValueError when malformed)."""
    out, p = {}, 0
    while p + 4 <= len(blob):
        n = int.from_bytes(blob[p:p + 4], 'little')
        p += 4
        if p + n > len(blob):
            raise ValueError('header field past the header')
        name, sep, value = bytes(blob[p:p + n]).partition(b'=')
        if not sep:
            raise ValueError('header field without =')
        out[name.decode('latin-1')] = value
        p += n
    if p != len(blob):
        raise ValueError('header cut')
    return out


def _ros1_walk(data, off=0):
    """``(fields, data, complete)`` of the records of ROS 1 bag bytes from ``off``.

    Stops at the first record whose header does not fit or parse; the last record may have
    its data cut (``complete`` False).
    """
    size = len(data)
    while off + 4 <= size:
        hl = int.from_bytes(data[off:off + 4], 'little')
        if off + 4 + hl + 4 > size:
            return
        try:
            fields = _ros1_fields(data[off + 4:off + 4 + hl])
        except ValueError:
            return
        if 'op' not in fields:
            return
        at = off + 4 + hl
        dl = int.from_bytes(data[at:at + 4], 'little')
        end = at + 4 + dl
        yield fields, data[at + 4:min(end, size)], end <= size
        if end > size:
            return
        off = end


def _ros1_chunk(fields, data, complete):
    """The records of a ROS 1 Chunk (the part that decompresses when it is cut or damaged)."""
    comp = fields.get('compression', b'none').decode('latin-1')
    if comp == 'none':
        return bytes(data), True
    if comp == 'bz2':
        import bz2
        dec = bz2.BZ2Decompressor()
    elif comp == 'lz4':
        import lz4.frame
        dec = lz4.frame.LZ4FrameDecompressor()
    else:
        return b'', False
    out = []
    try:
        for a in range(0, len(data), 1 << 16):
            out.append(dec.decompress(bytes(data[a:a + 1 << 16])))
        ok = complete
    except Exception:  # noqa: BLE001 - damaged from here on
        ok = False
    return b''.join(out), ok


def salvage_ros1(src, dst):
    """Rewrite the intact connections and messages of a damaged ROS 1 bag into ``dst``.

    Returns ``(chunks damaged or cut, messages without a readable connection)``, or None
    when not even the file magic is intact. The records are walked from the start (a cut
    chunk gives the messages that decompress), then written again with rosbags' rosbag1
    writer, which adds the index rosbags reads by. The input is only read.
    """
    import mmap
    from rosbags.rosbag1 import Writer
    from rosbags.typesys.msg import normalize_msgtype
    with open(src, 'rb') as fh:
        if fh.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
            return None
        raw = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        conns, msgs, damaged = {}, [], 0

        def take(fields, data):
            op = fields['op'][:1]
            if op == b'\x07':
                info = _ros1_fields(data)
                conns[int.from_bytes(fields['conn'], 'little')] = (
                    fields['topic'].decode(), info['type'].decode(),
                    info.get('message_definition', b'').decode(), info['md5sum'].decode())
            elif op == b'\x02':
                t = fields['time']
                msgs.append((int.from_bytes(fields['conn'], 'little'),
                             int.from_bytes(t[:4], 'little') * NS +
                             int.from_bytes(t[4:8], 'little'), bytes(data)))
        for fields, data, complete in _ros1_walk(raw, len(ROS1_MAGIC)):
            op = fields['op'][:1]
            if op == b'\x05':
                inner, ok = _ros1_chunk(fields, data, complete)
                for f2, d2, c2 in _ros1_walk(inner):
                    if not c2:
                        ok = False
                        break
                    try:
                        take(f2, d2)
                    except (KeyError, ValueError, UnicodeDecodeError):
                        ok = False
                        break
                damaged += not ok
            elif complete:
                try:
                    take(fields, data)
                except (KeyError, ValueError, UnicodeDecodeError):
                    damaged += 1
            if not complete:
                damaged += op != b'\x05'
                break
    finally:
        raw.close()
    writer = Writer(dst)
    writer.open()
    out, orphans = {}, 0
    try:
        by_args = {}
        for cid, (topic, typ, msgdef, md5) in conns.items():
            key = (topic, typ, md5)
            if key not in by_args:
                by_args[key] = writer.add_connection(topic, normalize_msgtype(typ),
                                                     msgdef=msgdef, md5sum=md5)
            out[cid] = by_args[key]
        for cid, t, data in sorted(msgs, key=lambda m: m[1]):
            if cid in out:
                writer.write(out[cid], t, data)
            else:
                orphans += 1
    finally:
        writer.close()
    return damaged, orphans


def _metadata_counts(path):
    """Message counts per topic of a bag directory's metadata.yaml ({} when unreadable)."""
    meta = Path(path) / 'metadata.yaml'
    if not meta.is_file():
        return {}
    try:
        import yaml
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        return {t['topic_metadata']['name']: int(t['message_count'])
                for t in info['topics_with_message_count']}
    except Exception:  # noqa: BLE001 - a damaged metadata.yaml gives no expectation
        return {}


def _single_storage(path, target):
    """The one storage file (.mcap, .db3 or either file-compressed) of a bag path, or None."""
    names = ('.mcap', '.db3', '.mcap.zstd', '.db3.zstd', '.bag')
    if Path(target).is_file() and Path(target).name.endswith(names):
        return Path(target)
    if Path(path).is_dir():
        found = [p for p in Path(path).iterdir() if p.name.endswith(names) and p.is_file()]
        if len(found) == 1:
            return found[0]
    return None


def _zstd_prefix(src, dst, step=1 << 20):
    """Decompress as much of a zstd file as is intact into ``dst``; returns its size."""
    try:
        from compression import zstd
    except ImportError:
        from backports import zstd
    dec = zstd.ZstdDecompressor()
    with open(src, 'rb') as fi, open(dst, 'wb') as fo:
        try:
            while block := fi.read(step):
                fo.write(dec.decompress(block))
        except Exception:  # noqa: BLE001 - damaged from here on
            pass
        return fo.tell()


def _salvage_split(path, exc):
    """:func:`_salvage` of a bag split in several uncompressed storage files.

    Every storage file is salvaged into a directory in the temporary directory, with the
    bag's metadata.yaml beside them (a file that cannot be salvaged at all is left out, as a
    missing one), and that directory is read.
    """
    path = Path(path)
    files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix in ('.db3', '.mcap')
                   ) if path.is_dir() else []
    if not (path / 'metadata.yaml').is_file() or len(files) < 2 or any(
            p.name.endswith('.zstd') for p in path.iterdir()):
        raise BagError(describe_error(path, exc))
    import shutil
    import tempfile
    tmp = tempfile.TemporaryDirectory(prefix='vehicle_energy_salvage_')
    work = Path(tmp.name) / path.name
    work.mkdir()
    shutil.copyfile(path / 'metadata.yaml', work / 'metadata.yaml')
    total = sum(_metadata_counts(path).values())
    lost, unreadable = [], 0
    for f in files:
        if f.suffix == '.db3':
            kept = salvage_sqlite(f, work / f.name, total or None)
            unreadable += kept[1] if kept else 0
        else:
            kept = salvage_mcap(f, work / f.name)
        if kept is None:
            (work / f.name).unlink(missing_ok=True)
            lost.append(f.name)
    if lost and len(lost) < len(files):       # the metadata of the files that are left
        try:
            import yaml
            doc = yaml.safe_load((path / 'metadata.yaml').read_text())
            info = doc['rosbag2_bagfile_information']
            info['relative_file_paths'] = [p for p in info['relative_file_paths']
                                           if Path(p).name not in lost]
            info['files'] = [x for x in info.get('files') or []
                             if Path(x['path']).name not in lost]
            (work / 'metadata.yaml').write_text(yaml.safe_dump(doc, sort_keys=False))
        except Exception:  # noqa: BLE001 - an unreadable metadata.yaml: opening fails below
            pass
    reader = _open_salvaged(work, tmp, path, exc)
    reader.salvage_unreadable = 0
    why = ' '.join(str(exc).split()) or type(exc).__name__
    gone = f'; nothing of {", ".join(lost)} could be read' if lost else ''
    note = (f'{path.name} is damaged ({why}): its {len(files)} storage files read record by '
            f'record (from copies in the temporary directory){gone}')
    return reader, tmp, note


def _salvage(path, target, exc):
    """Open the intact part of a bag rosbags cannot open: ``(reader, tempdir, note)``."""
    single = _single_storage(path, target)
    if single is None:
        return _salvage_split(path, exc)
    import tempfile
    tmp = tempfile.TemporaryDirectory(prefix='vehicle_energy_salvage_')
    why = ' '.join(str(exc).split()) or type(exc).__name__
    name = single.name
    with _cleaned_on_failure(tmp, path, exc):
        if name.endswith('.zstd'):          # rosbag2 file compression: its intact prefix
            name = name[:-len('.zstd')]
            inner = Path(tmp.name) / f'unpacked_{name}'
            _zstd_prefix(single, inner)
            single = inner
        copy = Path(tmp.name) / name
        if single.suffix == '.bag':
            kept = salvage_ros1(single, copy)
            if kept is not None:
                what = ', '.join([f'{kept[0]} chunk(s) damaged or cut'] * bool(kept[0]) + [
                    f'{kept[1]} messages without their connection'] * bool(kept[1])
                    ) or 'its index is unreadable'
        elif single.suffix == '.mcap':
            kept = salvage_mcap(single, copy)
            if kept is not None:
                dropped, tail = kept
                what = ([f'the last {tail} bytes are cut or unreadable'] if tail else []) + (
                    [f'{dropped} damaged chunk(s) dropped or kept up to the damage']
                    if dropped else [])
                what = ', '.join(what) or 'its summary is unreadable'
        else:
            meta = _metadata_counts(path)
            kept = salvage_sqlite(single, copy, sum(meta.values()) if meta else None)
            if kept is not None:
                what = (f'{kept[0]} rows read, {kept[1]} on damaged or lost pages'
                        if kept[1] else f'{kept[0]} rows read')
        if kept is None:
            raise BagError(describe_error(path, exc))
    reader = _open_salvaged(copy, tmp, path, exc, nothing_intact=True)
    reader.salvage_unreadable = kept[1] if single.suffix == '.db3' else 0
    note = (f'{name} is damaged ({why}): {what}; the intact records are read (from a '
            f'copy in the temporary directory)')
    return reader, tmp, note


@contextmanager
def _cleaned_on_failure(tmp, path, exc):
    """A failure in the block removes ``tmp`` and is a :class:`BagError` on ``exc``'s bag.

    A :class:`BagError` passes as it is; what rosbags or the storage raise
    (:func:`_open_errors`) becomes the description of the original damage ``exc``.
    """
    try:
        yield
    except BagError:
        tmp.cleanup()
        raise
    except _open_errors():
        tmp.cleanup()
        raise BagError(describe_error(path, exc)) from None


def _open_salvaged(copy, tmp, path, exc, nothing_intact=False):
    """The reader of the salvaged ``copy`` of the bag at ``path`` (damaged by ``exc``).

    When it cannot be opened or has no connection left, ``tmp`` (the copy's temporary
    directory) is removed and a :class:`BagError` describes the original damage
    (``nothing_intact``: saying that no intact record was found in it).
    """
    with _cleaned_on_failure(tmp, path, exc):
        reader = _open_reader(copy)
    if not reader.connections:
        reader.close()
        tmp.cleanup()
        why = describe_error(path, exc)
        raise BagError(why.replace(' (corrupt', ': no intact record in it (corrupt')
                       if nothing_intact else why)
    return reader


def sqlite_cut(path):
    """Why a ``.db3`` file is shorter than SQLite wrote it, or None.

    SQLite fills a page that the file ends in the middle of with zeros and reads on: a
    message on it would come back with other values, silently. A file whose size is not a
    whole number of its pages, or smaller than the page count its header vouches for
    (valid when the header's version-valid-for number equals its change counter), is cut.
    """
    try:
        with open(path, 'rb') as fh:
            head = fh.read(100)
            size = fh.seek(0, 2)
    except OSError:
        return None
    if len(head) < 100 or head[:16] != b'SQLite format 3\x00':
        return None
    page = int.from_bytes(head[16:18], 'big')
    page = 65536 if page == 1 else page
    if page < 512 or size % page:
        return f'{size} bytes, not a whole number of its {page}-byte pages'
    pages = int.from_bytes(head[28:32], 'big')
    if head[92:96] == head[24:28] and pages * page > size:
        return f'{size // page} of the {pages} pages its header counts'
    return None


def _open_reader(target):
    reader = _tolerant_reader_class()([target], default_typestore=jazzy_typestore())
    with _foreign_schema_encodings_as_undefined():
        reader.open()
    return reader


@contextmanager
def open_bag(path):
    """Open a rosbag2 directory (or a single .db3/.mcap file) for reading.

    Yields a ``rosbags.highlevel.AnyReader`` whose typestore holds the bag's own message
    definitions (or Jazzy's when the bag carries none). Connections whose schema cannot be
    used are left out of ``reader.connections``; a directory without metadata.yaml is read
    through its single storage file (:func:`storage_target`); :func:`open_notes` lists both.
    Every failure to open or read becomes :class:`BagError` naming the bag.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f'{path}: no such bag')
    target, notes = storage_target(path)
    expected = {}
    salvage = None
    try:
        dbs = [target] if Path(target).is_file() else sorted(Path(target).glob('*.db3'))
        for db in dbs:
            if (cut := sqlite_cut(db)) is not None:
                raise BagError(f'{Path(db).name} is cut ({cut})')
        reader = _open_reader(target)
    except (BagError, *_open_errors()) as exc:
        reader, salvage, note = _salvage(path, target, exc)
        notes.append(note)
        expected = _metadata_counts(path)
    reader.open_notes = notes
    reader.expected_counts = expected
    reader.bag_path, reader.bag_target = path, target
    reader.salvaged = salvage is not None
    reader.salvage_dirs = []           # copies salvaged while reading (iter_messages)
    reader.decompress_messages = False
    for sub in reader.readers:
        holder = getattr(sub, 'storage', sub)       # rosbag2.Reader wraps a DirectoryReader
        meta = getattr(holder, 'metadata', None)
        if getattr(meta, 'compression_mode', None) == 'message':
            # decompressed here instead of in rosbags, so that one damaged frame costs that
            # message, not the rest of the bag
            holder.metadata = meta._replace(compression_mode=None)
            reader.decompress_messages = True
    if reader.decompress_messages:
        pass
    elif salvage is not None or Path(target) != path or path.is_file():
        # read without metadata.yaml, which alone says that messages are zstd-compressed
        # one by one (rosbag2's --compression-mode message)
        mode = _metadata_compression(path)
        if mode == 'message' or (mode is None and _first_message_is_zstd(reader)):
            reader.decompress_messages = True
            notes.append('the messages are zstd frames (rosbag2 message compression): '
                         'decompressed one by one')
    try:
        yield reader
    except BagError:
        raise
    except _read_errors() as exc:
        raise BagError(describe_error(path, exc)) from None
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001 - closing a broken bag must not mask the error
            pass
        if salvage is not None:
            salvage.cleanup()
        for sub, tmp in reader.salvage_dirs:
            try:
                sub.close()
            except Exception:  # noqa: BLE001 - as above
                pass
            tmp.cleanup()


class ReadLoss:
    """What a bag's damage cost while its messages were read (see :func:`iter_messages`)."""

    def __init__(self):
        """Nothing lost yet."""
        self.read = 0
        self.skipped = 0
        self.error = None
        self.salvaged = None


def expected_counts(reader, connections):
    """Count the messages the bag says the connections hold.

    metadata.yaml's counts when a damaged file had to be salvaged, else the storage's own
    (summary or database) counts, plus the unreadable rows of a salvaged .db3 without
    metadata.yaml (their topic is unknown, so they are counted as lost from the used
    topics: an upper bound).
    """
    meta = getattr(reader, 'expected_counts', None) or {}
    if not meta:            # rows of a salvaged .db3 whose topic cannot be known
        return sum(c.msgcount for c in connections) + getattr(reader, 'salvage_unreadable', 0)
    return sum(meta.get(c.topic, c.msgcount) for c in connections)


def _resume_salvaged(reader, connections, t_last, k_last, exc, loss):
    """Read on from a salvaged copy of the bag after the last message given.

    The messages after ``t_last`` (``k_last`` of that stamp already given), or None when
    the bag cannot be salvaged (see :func:`_salvage`).
    """
    if getattr(reader, 'salvaged', True):
        return None
    try:
        sub, tmp, note = _salvage(reader.bag_path, reader.bag_target, exc)
    except BagError:
        return None
    reader.salvage_dirs.append((sub, tmp))
    sub.decompress_messages = reader.decompress_messages
    loss.salvaged = note
    want = {(c.topic, c.msgtype): c for c in (connections or reader.connections)}
    conns = [c for c in sub.connections if (c.topic, c.msgtype) in want]

    def rest():
        skip = k_last
        if not conns:
            return
        for c, t, raw in sub.messages(connections=conns, start=t_last):
            if t == t_last and skip:
                skip -= 1
                continue
            yield want[(c.topic, c.msgtype)], t, raw
    return rest()


def iter_messages(reader, connections=(), path='', loss=None):
    """``reader.messages(connections)`` with any low-level failure turned into BagError.

    Truncated files fail in many ways inside the storage readers (struct, zstd, apsw, EOF,
    value errors); only the iteration itself is wrapped, so errors of the caller's loop body
    stay what they are (a generator never sees them). With a :class:`ReadLoss` ``loss`` a
    failure does not end the bag: a single ``.db3``/``.mcap`` storage file is salvaged
    (:func:`salvage_sqlite`, :func:`salvage_mcap`: a damaged page or chunk costs the
    messages on it) and read on after the last message given (same stamp: the ones not yet
    given); otherwise the iteration ends. ``loss.read`` counts the messages given,
    ``loss.error`` says what failed, ``loss.salvaged`` how the rest was read, and
    ``loss.skipped`` the zstd frames that did not decompress (rosbag2 message compression
    is undone by the reader of :func:`open_bag`, one message at a time).
    """
    n, t_last, k_last = 0, None, 0
    try:
        for item in reader.messages(connections=connections):
            n += 1
            if item[1] == t_last:
                k_last += 1
            else:
                t_last, k_last = item[1], 1
            yield item
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - every storage failure is a damaged bag
        error = describe_error(path or 'bag', exc)
        if loss is None:
            raise BagError(error) from None
        rest = _resume_salvaged(reader, connections, t_last, k_last, exc, loss)
        if rest is None and n == 0:
            raise BagError(error) from None
        loss.error = error
        try:
            for item in rest or ():
                n += 1
                yield item
        except MemoryError:
            raise
        except Exception as exc2:  # noqa: BLE001 - the salvaged copy fails too: stop here
            loss.error += f'; then: {describe_error(path or "bag", exc2)}'
    if loss is not None:
        loss.read = n
        loss.skipped = reader.frames_skipped + sum(
            sub.frames_skipped for sub, _ in getattr(reader, 'salvage_dirs', ()))


def decode_float64(raws, store=None):
    """Values of a list of ``std_msgs/msg/Float64`` CDR messages as a float array.

    numpy fast path when every message is the 12-byte little-endian record; otherwise each
    message goes through ``rosbags`` (``store`` or the Jazzy typestore).
    """
    n = len(raws)
    if n == 0:
        return np.empty(0)
    blob = b''.join(raws)
    if len(blob) == 12 * n:
        rec = np.frombuffer(blob, dtype=_F64_RECORD)
        if (rec['hdr'] == _LE_HDR_U32).all():
            return rec['data'].astype(float)
    store = store or jazzy_typestore()
    return np.array([store.deserialize_cdr(r, FLOAT64).data for r in raws], dtype=float)


def encode_float64(values):
    """CDR bytes (one ``bytes`` per value) of ``std_msgs/msg/Float64`` messages."""
    blob = encode_float64_blob(values)
    return [blob[i:i + 12] for i in range(0, len(blob), 12)]


def encode_float64_blob(values):
    """The CDR messages of :func:`encode_float64` back to back in one ``bytes`` (12 each).

    ``values`` may be 2-D (rows x topics): the messages are then in row-major order.
    """
    v = np.asarray(values, dtype=float)
    rec = np.empty(v.shape, dtype=_F64_RECORD)
    rec['hdr'] = _LE_HDR_U32
    rec['data'] = v
    return rec.tobytes()


class TemplateEncoder:
    """Batch CDR encoder for a fixed-layout message: a serialised template, fields patched.

    For messages whose variable-length parts (strings, sequences) are the same in every
    message, e.g. ``sensor_msgs/BatteryState`` with fixed ``frame_id``/``location`` and no
    cells, each varying scalar field sits at a fixed byte offset. The offsets are found by
    serialising the template with that field changed (bytes that differ), then checked by
    comparing a batch against rosbags' own ``serialize_cdr``; if anything differs
    :attr:`ok` is False and :meth:`encode` falls back to per-message serialisation.
    """

    @staticmethod
    def _pattern(dt):
        """A value of dtype ``dt`` whose bytes are all non-zero (0x11, 0x12, ...)."""
        dt = np.dtype(dt)
        return np.frombuffer(bytes(range(0x11, 0x11 + dt.itemsize)), dtype=dt)[0].item()

    def __init__(self, store, msgtype, make, fields):
        """``make(**values)`` builds a message; ``fields`` maps field name -> numpy dtype."""
        self.store, self.msgtype, self.make = store, msgtype, make
        self.fields = dict(fields)
        zero = {f: 0 for f in self.fields}
        self.template = np.frombuffer(bytes(store.serialize_cdr(make(**zero), msgtype)),
                                      dtype=np.uint8)
        self.offsets = {}
        self.ok = True
        for f, dt in self.fields.items():
            changed = dict(zero, **{f: self._pattern(dt)})
            other = np.frombuffer(bytes(store.serialize_cdr(make(**changed), msgtype)),
                                  dtype=np.uint8)
            diff = np.flatnonzero(other != self.template) if len(other) == len(
                self.template) else np.array([])
            size = np.dtype(dt).itemsize
            if len(diff) != size or diff[-1] - diff[0] != size - 1:
                self.ok = False
                return
            self.offsets[f] = int(diff[0])
        rng = np.random.default_rng(0)
        trial = {f: (rng.normal(size=3) * 100).astype(dt) if np.dtype(dt).kind == 'f'
                 else rng.integers(0, 200, 3).astype(dt) for f, dt in self.fields.items()}
        fast = self._fast(3, trial)
        for i in range(3):
            ref = bytes(store.serialize_cdr(
                make(**{f: trial[f][i].item() for f in self.fields}), msgtype))
            self.ok &= ref == fast[i]

    def _fast(self, n, values):
        rec = np.tile(self.template, (n, 1))
        for f, dt in self.fields.items():
            off = self.offsets[f]
            col = np.asarray(values[f]).astype(dt).reshape(n)
            rec[:, off:off + col.itemsize] = col.view(np.uint8).reshape(n, col.itemsize)
        blob = rec.tobytes()
        w = len(self.template)
        return [blob[i:i + w] for i in range(0, len(blob), w)]

    def encode(self, n, **values):
        """CDR bytes of ``n`` messages whose fields take the given arrays."""
        if self.ok:
            return self._fast(n, values)
        cols = {f: np.asarray(values[f]).astype(self.fields[f]) for f in self.fields}
        return [bytes(self.store.serialize_cdr(
            self.make(**{f: cols[f][i].item() for f in self.fields}), self.msgtype))
            for i in range(n)]


def seconds_to_ns(t_s):
    """Integer nanoseconds of float seconds (rounded)."""
    return np.round(np.asarray(t_s, dtype=float) * NS).astype(np.int64)


def ns_to_seconds(t_ns):
    """Float seconds of integer nanoseconds: sec + nanosec / 1e9, as rclpy's Time does."""
    t = np.asarray(t_ns, dtype=np.int64)
    return (t // NS).astype(float) + (t % NS).astype(float) / 1e9


class BagWriter:
    """A rosbag2 writer (sqlite3 or mcap, optional zstd compression) with batch helpers.

    ``topic(name, msgtype)`` adds a connection once; ``write_batch`` writes many serialised
    messages; ``write_float64`` encodes with numpy. Batches of fixed-size messages bypass
    rosbags' per-message ``write`` (without compression): sqlite3 gets one ``INSERT ...
    SELECT`` per batch, mcap whole chunks built with numpy (:meth:`_mcap_fixed`). Both reach
    rosbags' writer internals (storage cursor, pending chunk, counts: rosbags 0.11.9, pinned);
    the bags are tested equal to the per-message path.
    """

    def __init__(self, path, storage='sqlite3', store=None, compression=None):
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        if storage not in STORAGES:
            raise BagError(f'storage {storage!r}: expected one of {STORAGES}')
        self.path = Path(path)
        self.store = store or jazzy_typestore()
        plugin = StoragePlugin.SQLITE3 if storage == 'sqlite3' else StoragePlugin.MCAP
        try:
            self.writer = Writer(self.path, version=9, storage_plugin=plugin)
        except WriterError as exc:
            raise BagError(str(exc)) from None
        if compression:
            from rosbags.rosbag2 import CompressionFormat, CompressionMode
            self.writer.set_compression(CompressionMode[compression.upper()],
                                        CompressionFormat.ZSTD)
        self.storage = storage
        self.compressed = bool(compression)
        self.writer.open()
        self.connections = {}
        self._pending = None        # the open MCAP chunk of _mcap_fixed

    def _fast(self):
        """'sqlite3' or 'mcap' when batches may bypass rosbags' per-message writer, else None."""
        if self.compressed:
            return None
        st = self.writer.storage
        if self.storage == 'sqlite3' and getattr(st, 'cursor', None) is not None:
            return 'sqlite3'
        if self.storage == 'mcap' and all(hasattr(st, a) for a in (
                'chunk', 'chunks', 'bio', 'channel_stats', 'close_chunk', 'compressor')):
            return 'mcap'
        return None

    def _count(self, ids, t_ns):
        """Per-connection counts and the time range of messages written around ``write``."""
        w = self.writer
        for cid, k in zip(*np.unique(ids, return_counts=True)):
            w.counts[int(cid)] += int(k)
        w.min_timestamp = min(w.min_timestamp, int(t_ns.min()))
        w.max_timestamp = max(w.max_timestamp, int(t_ns.max()))

    def _mcap_fixed(self, ids, t_ns, blob, width):
        """Write fixed-size messages, in the given order, as MCAP chunks built with numpy.

        ``ids`` connection id and ``t_ns`` stamp of each message, ``blob`` their payloads
        back to back (``width`` bytes each). The bytes are those of rosbags'
        ``McapWriter.write`` called once per message (tested): Message records with sequence
        0 and publish time = log time, a chunk closed after the message that takes it past
        :data:`MCAP_CHUNK_BYTES`, then one Message Index per channel (in order of first
        appearance) and a Chunk Index for the summary. The open chunk is continued: rosbags'
        pending one (schema/channel records, messages written one by one) or the rest of the
        previous batch, which stays here as bytes and arrays (:attr:`_pending`) until the
        next batch, a message written one by one (:meth:`_sync`) or :meth:`close`.
        """
        st = self.writer.storage
        ids = np.asarray(ids, dtype=np.uint16)
        t_ns = np.asarray(t_ns, dtype=np.int64)
        n = len(t_ns)
        rec_dt = np.dtype(_MCAP_MSG_HEAD + [('data', f'V{width}')])
        size = rec_dt.itemsize
        head = np.zeros(1, dtype=rec_dt)
        head['op'], head['length'] = 0x05, size - 9
        rec = np.repeat(head, n)                # constant fields by one copy of a row
        rec['channel'] = ids
        rec['log_time'] = rec['publish_time'] = t_ns
        rec['data'] = np.frombuffer(blob, dtype=f'V{width}')
        recs = memoryview(rec.view(np.uint8).reshape(-1))
        parts, prev, t_lo, t_hi = self._open_chunk()
        used = sum(map(len, parts))
        a = 0
        while a < n:
            m = min(n - a, max(0, MCAP_CHUNK_BYTES - used) // size + 1)
            t_lo = min(t_lo, int(t_ns[a:a + m].min()))
            t_hi = max(t_hi, int(t_ns[a:a + m].max()))
            offsets = used + np.arange(m, dtype=np.uint64) * size
            ids_c, t_c = ids[a:a + m], t_ns[a:a + m]
            first = np.unique(ids_c, return_index=True)
            order = list(prev) + [int(c) for c in first[0][np.argsort(first[1])]
                                  if int(c) not in prev]
            index = {}
            for cid in order:
                sel = ids_c == cid
                pairs = np.empty((int(np.count_nonzero(sel)), 2), dtype='<u8')
                pairs[:, 0] = t_c[sel]
                pairs[:, 1] = offsets[sel]
                st.channel_stats[cid] += len(pairs)
                index[cid] = np.concatenate([prev[cid], pairs]) if cid in prev else pairs
            parts.append(recs[a * size:(a + m) * size])
            used += m * size
            a += m
            if a == n and used <= MCAP_CHUNK_BYTES:         # not full: stays open
                self._pending = ([bytes(b''.join(parts))], index, t_lo, t_hi)
                break
            self._mcap_chunk(st, b''.join(parts), t_lo, t_hi, index)
            parts, prev, used = [], {}, 0
            t_lo, t_hi = 2**63 - 1, 0
        st.message_start_time = min(st.message_start_time, int(t_ns.min()))
        st.message_end_time = max(st.message_end_time, int(t_ns.max()))
        self._count(ids, t_ns)

    def _open_chunk(self):
        """The open MCAP chunk, taken over: ``(byte parts, {cid: (t, offset) rows}, t0, t1)``.

        Ours (:attr:`_pending`) followed by what rosbags wrote into its pending chunk since
        (schema and channel records of new topics), or rosbags' pending chunk alone; rosbags'
        is left empty.
        """
        pend = self.writer.storage.chunk
        extra = pend.bio.getvalue()
        if self._pending is not None:
            parts, index, t_lo, t_hi = self._pending
            self._pending = None
        else:
            parts, t_lo, t_hi = [], pend.message_start_time, pend.message_end_time
            index = {cid: np.array(v, dtype='<u8').reshape(-1, 2)
                     for cid, v in pend.msgs.items()}
        if extra:
            parts = parts + [extra]
        pend.bio, pend.msgs = BytesIO(), defaultdict(list)
        pend.message_start_time, pend.message_end_time = 2**63 - 1, 0
        return parts, index, t_lo, t_hi

    def _sync(self, closing=False):
        """Hand the open chunk of :meth:`_mcap_fixed` back to rosbags (or close it).

        Before a message is written one by one it becomes rosbags' pending chunk again
        (bytes, and the index as tuples); at :meth:`close` it is closed here, as rosbags
        would close it.
        """
        if self._pending is None:
            return
        st = self.writer.storage
        parts, index, t_lo, t_hi = self._open_chunk()
        if closing:
            self._mcap_chunk(st, b''.join(parts), t_lo, t_hi, index)
            return
        st.chunk.bio.write(b''.join(parts))
        st.chunk.msgs.update({cid: list(map(tuple, v.tolist())) for cid, v in index.items()})
        st.chunk.message_start_time, st.chunk.message_end_time = t_lo, t_hi

    @staticmethod
    def _mcap_chunk(st, data, t_lo, t_hi, index):
        """Chunk record and Message Indexes of ``data`` at the end of the file (as rosbags)."""
        compressed = st.compressor(data)
        comp = st.compression.encode()
        body = (np.array([t_lo, t_hi, len(data)], dtype='<u8').tobytes() + bytes(4) +
                len(comp).to_bytes(4, 'little') + comp + len(compressed).to_bytes(8, 'little'))
        bio = st.bio
        chunk_start = bio.tell()
        bio.write(b'\x06' + (len(body) + len(compressed)).to_bytes(8, 'little'))
        bio.write(body)
        bio.write(compressed)
        chunk_end = bio.tell()
        offsets = []
        for cid, pairs in index.items():
            offsets.append((cid, bio.tell()))
            raw = pairs.astype('<u8').tobytes()
            bio.write(b'\x07' + (6 + len(raw)).to_bytes(8, 'little') +
                      cid.to_bytes(2, 'little') + len(raw).to_bytes(4, 'little') + raw)
        ci = BytesIO()
        ci.write(np.array([t_lo, t_hi, chunk_start, chunk_end - chunk_start],
                          dtype='<u8').tobytes())
        ci.write((len(offsets) * 10).to_bytes(4, 'little'))
        for cid, off in offsets:
            ci.write(cid.to_bytes(2, 'little') + off.to_bytes(8, 'little'))
        ci.write((bio.tell() - chunk_end).to_bytes(8, 'little'))
        ci.write(len(comp).to_bytes(4, 'little') + comp)
        ci.write(len(compressed).to_bytes(8, 'little') + len(data).to_bytes(8, 'little'))
        st.chunks.append(ci)

    def topic(self, name, msgtype, msgdef=None, rihs01=None):
        """Connection for ``name`` (added on first use; stored fully qualified, ``/name``)."""
        if not name.startswith('/'):
            name = '/' + name
        conn = self.connections.get(name)
        if conn is None:
            kw = dict(msgdef=msgdef, rihs01=rihs01) if msgdef else dict(typestore=self.store)
            conn = self.writer.add_connection(name, msgtype, **kw)
            self.connections[name] = conn
        return conn

    def write(self, name, msgtype, t_ns, msg):
        """Serialise and write one message object."""
        conn = self.topic(name, msgtype)
        self._sync()
        self.writer.write(conn, int(t_ns), self.store.serialize_cdr(msg, msgtype))

    def write_raw(self, name, msgtype, t_ns, data):
        """Write one already serialised message."""
        self._sync()
        self.writer.write(self.topic(name, msgtype), int(t_ns), data)

    def write_batch(self, name, msgtype, t_ns, datas):
        """Write many serialised messages of one topic (stamps in ns)."""
        conn = self.topic(name, msgtype)
        t_ns = np.asarray(t_ns, dtype=np.int64)
        if not len(t_ns):
            return
        w = self.writer
        fast = self._fast()
        fixed = len(set(map(len, datas))) == 1
        if fast == 'mcap' and fixed:
            self._mcap_fixed(np.full(len(t_ns), conn.id), t_ns, b''.join(datas), len(datas[0]))
        elif fast == 'sqlite3':
            cursor = w.storage.cursor
            width = len(datas[0])
            if fixed:
                # fixed-size messages (Float64, BatteryState templates): one statement that
                # slices one blob, so the rows are made in C (about 10x executemany)
                cursor.execute(
                    'INSERT INTO messages (topic_id, timestamp, data) '
                    'SELECT ?, value, substr(?, key * ? + 1, ?) FROM json_each(?)',
                    (conn.id, b''.join(datas), width, width, json.dumps(t_ns.tolist())))
            else:
                cursor.executemany(
                    'INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)',
                    zip([conn.id] * len(t_ns), t_ns.tolist(), datas))
            w.counts[conn.id] += len(t_ns)
            w.min_timestamp = min(w.min_timestamp, int(t_ns.min()))
            w.max_timestamp = max(w.max_timestamp, int(t_ns.max()))
        else:
            self._sync()
            for t, d in zip(t_ns.tolist(), datas):
                w.write(conn, t, d)

    def write_series(self, series):
        """Write several topics interleaved in time order.

        ``series`` is a list of ``(name, msgtype, t_ns, datas)``; at equal stamps messages
        keep the order of the list (so inputs can be written before the speed sample that
        uses them). Storage plugins then see monotonic timestamps.
        """
        conns, stamps, payloads = [], [], []
        for name, msgtype, t_ns, datas in series:
            conn = self.topic(name, msgtype)
            conns += [conn] * len(datas)
            stamps.append(np.asarray(t_ns, dtype=np.int64))
            payloads += list(datas)
        if not payloads:
            return
        t_all = np.concatenate(stamps)
        order = np.argsort(t_all, kind='stable')
        w = self.writer
        cursor = getattr(w.storage, 'cursor', None)
        if self.storage == 'sqlite3' and not self.compressed and cursor is not None:
            cursor.executemany(
                'INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)',
                ((conns[i].id, int(t_all[i]), payloads[i]) for i in order.tolist()))
            for cid, k in Counter(c.id for c in conns).items():
                w.counts[cid] += k
            w.min_timestamp = min(w.min_timestamp, int(t_all.min()))
            w.max_timestamp = max(w.max_timestamp, int(t_all.max()))
        else:
            self._sync()
            for i in order.tolist():
                w.write(conns[i], int(t_all[i]), payloads[i])

    def write_float64(self, name, t_ns, values):
        """Write a whole series as ``std_msgs/msg/Float64`` messages."""
        self.write_batch(name, FLOAT64, t_ns, encode_float64(values))

    def write_float64_columns(self, names, t_ns, columns):
        """Several ``std_msgs/msg/Float64`` topics sharing the stamps ``t_ns``, interleaved.

        The messages are stored stamp by stamp, the topics of one stamp in the order of
        ``names`` (the order in which the live node publishes an interval's outputs, and
        ``ros2 bag record`` of it would store them). Per topic the same stamps and bytes as
        :meth:`write_float64`. sqlite3 without compression: one SQL statement over one blob
        and the stamps once (the rows are made in C); otherwise message by message.
        """
        conns = [self.topic(name, FLOAT64) for name in names]
        t_ns = np.asarray(t_ns, dtype=np.int64)
        n, k = len(t_ns), len(conns)
        if not n or not k:
            return
        blob = encode_float64_blob(np.column_stack([np.asarray(c, dtype=float).reshape(n)
                                                    for c in columns]))
        w = self.writer
        fast = self._fast()
        if fast == 'mcap':
            self._mcap_fixed(np.tile(np.array([c.id for c in conns]), n), np.repeat(t_ns, k),
                             blob, 12)
        elif fast == 'sqlite3':
            # the CROSS JOIN keeps json_each(stamps) the outer loop: rows stamp-major
            w.storage.cursor.execute(
                'INSERT INTO messages (topic_id, timestamp, data) '
                'SELECT tp.value, st.value, substr(?, (st.key * ? + tp.key) * 12 + 1, 12) '
                'FROM json_each(?) AS st CROSS JOIN json_each(?) AS tp',
                (blob, k, json.dumps(t_ns.tolist()), json.dumps([c.id for c in conns])))
            for c in conns:
                w.counts[c.id] += n
            w.min_timestamp = min(w.min_timestamp, int(t_ns.min()))
            w.max_timestamp = max(w.max_timestamp, int(t_ns.max()))
        else:
            self._sync()
            mv = memoryview(blob)
            for i, t in enumerate(t_ns.tolist()):
                for j, c in enumerate(conns):
                    o = (i * k + j) * 12
                    w.write(c, t, bytes(mv[o:o + 12]))

    def close(self):
        """Finish the bag (metadata.yaml)."""
        if self.storage == 'mcap' and self.writer.storage is not None:
            self._sync(closing=True)
        self.writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def bag_paths(path):
    """Storage files of a bag directory (for messages and size reports)."""
    path = Path(path)
    if path.is_file():
        return [path]
    return sorted(p for p in path.iterdir() if p.suffix in ('.db3', '.mcap', '.zstd'))
