"""Read CAN log files into :class:`nodes.can.frames.FrameArrays`, skipping and counting damage.

Formats by suffix (optionally ``.gz``-compressed): ``.asc`` (Vector ASCII), ``.blf`` (Vector
binary), ``.trc`` (PEAK), ``.log`` (candump ``-l`` and console output), ``.csv`` (python-can
CSV) and ``.mf4`` (ASAM MDF 4, needs the optional ``asammdf`` package).

The text formats and BLF are read by vectorised readers (numpy on the bytes, see
:mod:`nodes.can.textscan`), whose frames equal python-can's readers frame for frame
(timestamp, identifier, 11/29-bit flag, DLC, data, channel); MF4 uses asammdf's array reads.
A line that is not a valid record is skipped and counted with its number in a
:class:`~nodes.can.logreport.LogReport`; a binary file damaged or cut short is read up to the
damage with a warning. ``reader='python-can'`` uses python-can's readers instead (the
reference; a damaged line then ends the read there, with a warning).

Timestamps are absolute wherever the format records a start time: ASC with python-can's
``relative_timestamp=False`` (its header date has millisecond resolution), BLF, candump, CSV
and MF4 store absolute times, and TRC files carry their start time in the header.
"""
import gzip
from pathlib import Path
import zlib

import numpy as np

from nodes.can import frames as frames_mod
from nodes.can import preread
from nodes.can.logreport import LogDamaged, LogReport

FORMATS = ('.asc', '.blf', '.trc', '.log', '.csv', '.mf4')
READERS = ('auto', 'python-can')
_TEXT = {'.asc', '.trc', '.log', '.csv'}
_NAMES = {'.asc': 'asc', '.blf': 'blf', '.trc': 'trc', '.log': 'candump', '.csv': 'csv',
          '.mf4': 'mf4'}
#: Frames converted to python-can messages at once by :func:`iter_messages`.
_MESSAGE_BATCH = 4096


def log_format(path):
    """Return the log format suffix of ``path`` (``.asc`` for ``x.asc`` and ``x.asc.gz``)."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes and suffixes[-1] == '.gz':
        suffixes = suffixes[:-1]
    suffix = suffixes[-1] if suffixes else ''
    if suffix not in FORMATS:
        raise ValueError(f'{path}: unknown CAN log format {suffix or "(no suffix)"!r} '
                         f'(known: {", ".join(FORMATS)}, optionally .gz)')
    return suffix


def _reader_class(suffix):
    import can
    classes = {'.asc': can.ASCReader, '.blf': can.BLFReader, '.trc': can.TRCReader,
               '.log': can.CanutilsLogReader, '.csv': can.CSVReader, '.mf4': can.MF4Reader}
    return classes[suffix]


def _check_file(path):
    path = Path(path)
    if path.is_dir():
        raise FileNotFoundError(f'CAN log {path} is a directory, not a log file')
    if not path.is_file():
        raise FileNotFoundError(f'CAN log not found: {path}')
    return path


def check_log(path):
    """``path`` if it is a file of a known log format, else FileNotFoundError / ValueError.

    What a node checks at start-up, so that a mistyped ``log_file`` is an exit code 2, not
    a node that runs with nothing to publish.
    """
    path = _check_file(path)
    log_format(path)
    return path


def open_reader(path):
    """Open a python-can reader for ``path`` (absolute timestamps, gzip handled).

    Raises:
        FileNotFoundError: no such file.
        ValueError: unknown format, or MF4 without ``asammdf`` installed.
    """
    path = _check_file(path)
    suffix = log_format(path)
    kwargs = {'relative_timestamp': False} if suffix == '.asc' else {}
    source = path
    if path.suffix.lower() == '.gz':
        source = gzip.open(path, 'rt' if suffix in _TEXT else 'rb')
    try:
        return _reader_class(suffix)(source, **kwargs)
    except NotImplementedError as exc:   # MF4Reader without asammdf
        raise ValueError(f'{path}: reading MF4 needs the asammdf package '
                         f'(pip install "python-can[mf4]"): {exc}') from None


def read_bytes(path):
    """The file's bytes, gunzipped for ``.gz`` (a cut gzip stream keeps what decompressed)."""
    path = _check_file(path)
    raw = preread.take(path)                # read at process start (can decode), if any
    if raw is None:
        raw = path.read_bytes()
    if path.suffix.lower() != '.gz':
        return raw, False
    try:
        return gzip.decompress(raw), False
    except (OSError, EOFError, zlib.error):
        out = zlib.decompressobj(wbits=31)
        try:
            return out.decompress(raw), True
        except zlib.error as exc:
            raise LogDamaged(f'{path}: not a readable gzip file: {exc}') from None


def _python_can_blocks(path, report, batch=65536):
    """python-can's reader in batches; an exception ends the read with a warning."""
    report.reader = 'python-can'
    msgs, n = [], 0
    try:
        with open_reader(path) as reader:
            for msg in reader:
                msgs.append(msg)
                if len(msgs) >= batch:
                    n += len(msgs)
                    yield _message_block(msgs)
                    msgs = []
    except (FileNotFoundError, LogDamaged):
        raise
    except ValueError as exc:
        if 'asammdf' in str(exc):
            raise LogDamaged(str(exc)) from None
        _damage(path, report, n + len(msgs), exc)
    except Exception as exc:  # noqa: BLE001 - struct.error, BLFParseError, zlib.error, ...
        _damage(path, report, n + len(msgs), exc)
    if msgs:
        yield _message_block(msgs)


def _damage(path, report, frames_before, exc):
    """A reader failed part-way: keep what came before, or refuse when nothing did."""
    text = f'{type(exc).__name__}: {exc}'.rstrip(': ')
    if frames_before == 0:
        raise LogDamaged(f'{path}: cannot read this {report.format or "CAN"} log: {text}')
    report.truncated = True
    report.warn(f'damaged after {frames_before} frames ({text}); decoded up to there')


def _message_block(msgs):
    from nodes.can.textlog import Block
    channel = np.empty(len(msgs), dtype=object)
    channel[:] = [m.channel for m in msgs]
    return Block(frames_mod.from_messages(msgs), channel)


def _fast_blocks(path, suffix, report):
    if suffix in _TEXT:
        data, cut = read_bytes(path)
        if cut:
            report.truncated = True
            report.warn('gzip stream cut short; decoded what it holds')
        if suffix == '.log':
            from nodes.can.candump import read_blocks
        elif suffix == '.asc':
            from nodes.can.asc import read_blocks
        elif suffix == '.trc':
            from nodes.can.trc import read_blocks
        else:
            from nodes.can.csvlog import read_blocks
        return read_blocks(data, report)
    if suffix == '.blf':
        from nodes.can.blf import read_blocks
        return read_blocks(path, report)
    from nodes.can.mf4 import read_blocks
    return read_blocks(path, report)


def iter_blocks(path, report=None, reader='auto'):
    """Yield :class:`~nodes.can.textlog.Block` (frames and channels) of a log in file order.

    Raises:
        FileNotFoundError: no such file.
        ValueError: unknown format; :class:`~nodes.can.logreport.LogDamaged` for a log that
            cannot be read at all (one line naming the file).
    """
    report = LogReport() if report is None else report
    path = _check_file(path)
    suffix = log_format(path)
    report.path, report.format = str(path), _NAMES[suffix]
    if reader not in READERS:
        raise ValueError(f'reader {reader!r}: expected one of {", ".join(READERS)}')
    source = (_python_can_blocks(path, report) if reader == 'python-can'
              else _fast_blocks(path, suffix, report))
    try:
        for block in source:
            report.frames += len(block.frames)
            yield block
    except LogDamaged:
        raise
    except ValueError as exc:       # a reader's own error: make sure it names the file
        text = ' '.join(str(exc).split())
        raise LogDamaged(text if str(path) in text else f'{path}: {text}') from None
    if report.frames == 0 and report.truncated and report.warnings:
        raise LogDamaged(f'{path}: no frame could be read: {report.warnings[0]}')


def _channel_mask(channel_values, channel):
    """Frames whose channel equals ``channel`` compared as text."""
    same = np.frompyfunc(lambda c: str(c) == channel, 1, 1)
    return same(channel_values).astype(bool)


def iter_frame_chunks(path, channel=None, chunk_frames=250_000, report=None, reader='auto'):
    """Yield the log as :class:`~nodes.can.frames.FrameArrays` of at most ``chunk_frames``.

    ``channel`` keeps only frames of that channel, compared as text (ASC, BLF and TRC give
    integer channels, candump interface names). Bad lines and damage go to ``report``.
    """
    channel = None if channel is None else str(channel)
    for block in iter_blocks(path, report, reader):
        frames = block.frames
        if channel is not None:
            frames = frames.take(np.flatnonzero(_channel_mask(block.channel, channel)))
        for lo in range(0, len(frames), chunk_frames):
            yield frames.take(slice(lo, lo + chunk_frames)) if len(frames) > chunk_frames \
                else frames


def read_log(path, channel=None, report=None, reader='auto'):
    """Read a whole log into :class:`~nodes.can.frames.FrameArrays` (file order kept)."""
    return frames_mod.concatenate(list(iter_frame_chunks(path, channel, 1 << 62, report,
                                                         reader)))


def read_log_channels(path, report=None, reader='auto'):
    """Read a whole log as ``(FrameArrays, channel values)`` (python-can's channel values)."""
    parts = list(iter_blocks(path, report, reader))
    frames = frames_mod.concatenate([p.frames for p in parts])
    channel = np.concatenate([p.channel for p in parts]) if parts else np.zeros(0, object)
    return frames, channel


def iter_messages(path, channel=None, report=None):
    """Yield ``can.Message`` objects of a log in file order (bad lines skipped, counted).

    ``channel`` keeps only frames of that channel, compared as text.
    """
    import can
    channel = None if channel is None else str(channel)
    for block in iter_blocks(path, report):
        f, chan = block.frames, block.channel
        keep = (np.arange(len(f)) if channel is None
                else np.flatnonzero(_channel_mask(chan, channel)))
        for lo in range(0, len(keep), _MESSAGE_BATCH):
            idx = keep[lo:lo + _MESSAGE_BATCH]
            data = f.data[idx]
            for k, (t, i, e, n, err, rtr, ch) in enumerate(zip(
                    f.timestamp[idx].tolist(), f.arbitration_id[idx].tolist(),
                    f.is_extended[idx].tolist(), f.dlc[idx].tolist(),
                    f.is_error[idx].tolist(), f.is_remote[idx].tolist(),
                    chan[idx].tolist())):
                yield can.Message(timestamp=t, arbitration_id=i, is_extended_id=e,
                                  is_error_frame=err, is_remote_frame=rtr, dlc=n,
                                  data=None if rtr else bytes(data[k, :n]), channel=ch,
                                  is_fd=n > 8, check=False)


def python_can_frames(path):
    """The reference: python-can's reader into ``(FrameArrays, channels)`` (raises on damage)."""
    with open_reader(path) as reader:
        msgs = list(reader)
    block = _message_block(msgs)
    return block.frames, block.channel


__all__ = ['FORMATS', 'LogDamaged', 'LogReport', 'iter_blocks', 'iter_frame_chunks',
           'iter_messages', 'log_format', 'open_reader', 'python_can_frames', 'read_bytes',
           'read_log', 'read_log_channels']
