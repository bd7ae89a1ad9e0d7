"""Shared machinery of the vectorised text-log readers: blocks, fast rows, per-line fallback.

A reader parses the regular lines of a block with numpy (:class:`FastRows`, with the line index
of each frame) and hands every other line to a per-line parser with python-can's semantics,
which returns a ``can.Message``, None (a line the format ignores: comment, event) or raises
(a bad line: counted with its number, skipped). :func:`merge` puts both in file order.
"""
from dataclasses import dataclass

import numpy as np

from nodes.can import frames as frames_mod

#: Text is parsed in blocks of about this many bytes, cut at a line end (small enough for
#: the block's matrices to stay in cache: 2 MB read 1.3-1.6x faster per frame than 32 MB).
BLOCK_BYTES = 2 << 20


@dataclass
class Block:
    """Frames of one block in file order and their channels (python-can's values)."""

    frames: object
    channel: np.ndarray


@dataclass
class FastRows:
    """Frames parsed with numpy; ``line`` is the line index of each within its block."""

    line: np.ndarray
    timestamp: np.ndarray
    arbitration_id: np.ndarray
    is_extended: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    is_error: np.ndarray
    is_remote: np.ndarray
    channel: np.ndarray


def fast_rows(line, timestamp, arbitration_id, is_extended, nbytes, data, is_error=None,
              is_remote=None, channel=None):
    """Build :class:`FastRows`; ``dlc`` is the number of data bytes carried (as python-can's)."""
    n = len(line)
    false = np.zeros(n, dtype=bool)
    if data.shape[1] < frames_mod.CLASSIC_WIDTH:
        data = np.pad(data, ((0, 0), (0, frames_mod.CLASSIC_WIDTH - data.shape[1])))
    return FastRows(np.asarray(line, np.int64), np.asarray(timestamp, np.float64),
                    np.asarray(arbitration_id, np.uint32), np.asarray(is_extended, bool),
                    np.asarray(nbytes, np.uint8), data,
                    false if is_error is None else np.asarray(is_error, bool),
                    false if is_remote is None else np.asarray(is_remote, bool),
                    np.empty(n, dtype=object) if channel is None else channel)   # None


def concat_rows(parts):
    """Concatenate :class:`FastRows` (data widened to the widest) in line order.

    The parts cover distinct lines, so each row is scattered to its rank among all their
    lines (no sort of the concatenation).
    """
    parts = [p for p in parts if p is not None and len(p.line)]
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    width = max(p.data.shape[1] for p in parts)
    total = sum(len(p.line) for p in parts)
    parts_in_order = sorted(parts, key=lambda p: int(p.line[0]))
    if all(int(a.line[-1]) < int(b.line[0]) and _ascending(a.line)
           for a, b in zip(parts_in_order, parts_in_order[1:])) \
            and _ascending(parts_in_order[-1].line):
        return _joined(parts_in_order, width)       # line ranges one after the other
    top = max(int(p.line.max()) for p in parts) + 1
    taken = np.zeros(top, dtype=bool)
    for p in parts:
        taken[p.line] = True
    rank = np.cumsum(taken) - 1
    out = {f: np.empty(total, dtype=getattr(parts[0], f).dtype)
           for f in ('timestamp', 'arbitration_id', 'is_extended', 'dlc', 'is_error',
                     'is_remote', 'channel')}
    data = np.zeros((total, width), dtype=np.uint8)
    words = data.view(np.uint64)[:, 0] if width == 8 else None   # classic rows: one word
    for p in parts:
        at = rank[p.line]
        for f, arr in out.items():
            arr[at] = getattr(p, f)
        if words is not None:
            words[at] = np.ascontiguousarray(p.data).view(np.uint64)[:, 0]
        else:
            data[at, :p.data.shape[1]] = p.data
    return FastRows(line=np.flatnonzero(taken), **out, data=data)


def _ascending(line):
    """Whether the line indices increase (the rows of one layout are in file order)."""
    return len(line) < 2 or bool((line[1:] > line[:-1]).all())


def _joined(parts, width):
    """:func:`concat_rows` of parts whose lines follow one another: plain concatenations."""
    fields = ('line', 'timestamp', 'arbitration_id', 'is_extended', 'dlc', 'is_error',
              'is_remote', 'channel')
    out = {f: np.concatenate([getattr(p, f) for p in parts]) for f in fields}
    if all(p.data.shape[1] == width for p in parts):
        data = np.concatenate([p.data for p in parts])
    else:
        data = np.zeros((len(out['line']), width), dtype=np.uint8)
        at = 0
        for p in parts:
            data[at:at + len(p.line), :p.data.shape[1]] = p.data
            at += len(p.line)
    return FastRows(**out, data=data)


def spans(data, block_bytes=None):
    """``[(start, end)]`` byte ranges of blocks of whole lines of about ``block_bytes``."""
    block_bytes = block_bytes or BLOCK_BYTES
    out, pos = [], 0
    while pos < len(data):
        end = data.find(b'\n', min(pos + block_bytes, len(data)) - 1)
        end = len(data) if end < 0 else end + 1
        out.append((pos, end))
        pos = end
    return out


def blocks(data, block_bytes=None):
    """Yield ``(first line number, Lines)`` blocks of whole lines (numbers 0-based)."""
    for first, lines, _ in parsed_blocks(data, None, threads=1, block_bytes=block_bytes):
        yield first, lines


def reader_threads():
    """Threads parsing blocks at once (1: the calling thread only).

    :data:`READER_THREADS` when set, else the CPUs this process may run on
    (``os.sched_getaffinity``), at most 4.
    """
    if READER_THREADS is not None:
        return max(1, int(READER_THREADS))
    import os
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return max(1, min(cpus, 4))


#: Reader threads (None: one per CPU this process may use, see :func:`reader_threads`).
READER_THREADS = None
#: Arrays up to this size come from the heap, which keeps up to :data:`HEAP_KEEP` bytes of
#: freed memory for reuse (glibc ``mallopt``, set once by :func:`retain_freed_memory`).
HEAP_ARRAY, HEAP_KEEP = 16 << 20, 64 << 20
_RETAINED = []


def retain_freed_memory():
    """Let the C heap keep freed memory for the next block's arrays (glibc; once per process).

    A block's parse allocates and frees a few tens of megabytes of temporary arrays; by
    default glibc serves arrays over 128 kB to 32 MB by fresh ``mmap`` pages or trims them
    back to the system, so every block pays a page fault per 4 kB page it touches (about
    8 000 faults per 120 000 TRC lines). With arrays of up to :data:`HEAP_ARRAY` bytes
    taken from the heap and up to :data:`HEAP_KEEP` bytes of free heap kept, the same memory
    serves block after block. Nothing happens where ``mallopt`` is missing (not glibc).
    Returns whether the settings were applied.
    """
    if _RETAINED:
        return _RETAINED[0]
    applied = False
    try:
        import ctypes                       # already imported by numpy
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
        m_trim_threshold, m_mmap_threshold = -1, -3
        applied = bool(mallopt(m_mmap_threshold, HEAP_ARRAY)) \
            and bool(mallopt(m_trim_threshold, HEAP_KEEP))
    except (AttributeError, OSError, ImportError):
        applied = False
    _RETAINED.append(applied)
    return applied


def parsed_blocks(data, parse, threads=None, block_bytes=None):
    """Yield ``(first line number, Lines, parse(block index, Lines))`` in file order.

    ``parse`` (None: no parse) must be a pure function of the block (numpy work, which
    releases the GIL in its array loops): with ``threads`` > 1 (default
    :func:`reader_threads`) the blocks are parsed by that many worker threads, at most
    ``2 * threads`` blocks ahead of the consumer, and yielded in file order, so what the
    consumer does with them in order (per-line parsing, bad-line counting with line numbers,
    state carried from block to block) is the same as serially. An exception of ``parse``
    is raised here, at its block.
    """
    from nodes.can.textscan import Lines
    retain_freed_memory()
    ranges = spans(data, block_bytes)
    view = memoryview(data)
    threads = reader_threads() if threads is None else threads
    if parse is None or threads <= 1 or len(ranges) < 2:
        line = 0
        for k, (a, b) in enumerate(ranges):
            lines = Lines(view[a:b])        # a view of the block: no copy
            yield line, lines, None if parse is None else parse(k, lines)
            line += lines.newlines
        return
    yield from _threaded(view, ranges, parse, min(threads, len(ranges)))


def _threaded(view, ranges, parse, threads):
    """:func:`parsed_blocks` with worker threads (see there)."""
    import itertools
    import threading
    from nodes.can.textscan import Lines
    n = len(ranges)
    results = [None] * n
    ready = [threading.Event() for _ in range(n)]
    slots = threading.Semaphore(2 * threads)
    tasks = itertools.count()
    stop = threading.Event()

    def work():
        while True:
            slots.acquire()
            k = next(tasks)
            if k >= n or stop.is_set():
                return
            try:
                lines = Lines(view[ranges[k][0]:ranges[k][1]])
                results[k] = (True, lines, parse(k, lines))
            except BaseException as exc:  # noqa: BLE001 - raised in the consumer
                results[k] = (False, exc, None)
            ready[k].set()

    workers = [threading.Thread(target=work, name=f'can-block-parser-{i}', daemon=True)
               for i in range(threads)]
    for w in workers:
        w.start()
    line = 0
    try:
        for k in range(n):
            ready[k].wait()
            good, lines, value = results[k]
            results[k] = None
            if not good:
                raise lines
            yield line, lines, value
            line += lines.newlines
            slots.release()
    finally:
        stop.set()
        for _ in workers:
            slots.release()
        for w in workers:
            w.join()


def slow_lines(lines, indices, parse, report, first_line):
    """Parse the lines ``indices`` one by one; returns [(index, can.Message)].

    ``parse(text, index)`` returns a message, None (ignored line) or raises (bad line,
    counted); ``index`` is the line index in the block.
    """
    out = []
    for i in indices.tolist():
        text = lines.text(i)
        if not text.strip():
            continue
        try:
            msg = parse(text, i)
        except Exception as exc:  # noqa: BLE001 - any failure of one line is a bad line
            report.bad_line(first_line + i + 1, text, f'{type(exc).__name__}: {exc}')
            continue
        if msg is not None:
            out.append((i, msg))
    report.per_line += len(out)
    return out


def merge(fast, slow):
    """Merge :class:`FastRows` and ``[(line index, can.Message)]`` into a :class:`Block`."""
    if slow:
        parts = frames_mod.from_messages([m for _, m in slow])
        channel = np.empty(len(slow), dtype=object)
        channel[:] = [m.channel for _, m in slow]
        line = np.array([i for i, _ in slow], dtype=np.int64)
    if fast is None or len(fast.line) == 0:
        if not slow:
            return Block(frames_mod.empty(), np.zeros(0, dtype=object))
        return Block(parts, channel)
    frames = frames_mod.FrameArrays(fast.timestamp, fast.arbitration_id, fast.is_extended,
                                    fast.dlc, fast.data, fast.is_error, fast.is_remote)
    chan = fast.channel
    if not slow:
        return Block(frames, chan)
    both = frames_mod.concatenate([frames, parts])
    order = np.argsort(np.concatenate([fast.line, line]), kind='stable')
    return Block(both.take(order), np.concatenate([chan, channel])[order])


def int_channels(values):
    """Object array of Python ints (python-can's channel values) from an integer array.

    A block whose rows all share one channel (the usual case) gets that one int object in
    every row instead of a list of ints.
    """
    values = np.asarray(values).astype(np.int64, copy=False)
    out = np.empty(len(values), dtype=object)
    if len(values) and not (values != values[0]).any():
        out.fill(int(values[0]))
    else:
        out[:] = values.tolist()
    return out


def channel_values(buf, start, length, as_int=None):
    """Channel tokens -> object array of python-can values.

    ``as_int(text)`` converts one distinct token (str) to the value python-can gives it;
    tokens are gathered as fixed-width bytes and converted once per distinct value.
    """
    width = max(1, int(length.max()) if len(length) else 1)
    raw = np.ascontiguousarray(np.where(np.arange(width) < length[:, None],
                                        _gather(buf, start, width), 0).astype(np.uint8))
    keys = raw.view(f'S{width}').ravel()
    uniq, inverse = np.unique(keys, return_inverse=True)
    values = np.empty(len(uniq), dtype=object)
    values[:] = [as_int(u.decode('utf-8', 'replace')) for u in uniq.tolist()]
    return values[inverse.ravel()]


def _gather(buf, start, width):
    from nodes.can.textscan import gather
    return gather(buf, start, width)


def add_leftover_rows(parts, ok, lines, rest, parse):
    """Parse the lines ``rest`` of a block that the fast path left, into ``parts`` and ``ok``.

    ``parse(sub)`` reads ``sub = lines.subset(rest)`` and returns ``(rows, good)`` with
    line numbers relative to the subset; they are mapped back to the block's, and the lines
    it parsed are marked in ``ok``.
    """
    rows, good = parse(lines.subset(rest))
    rows.line = rest[rows.line]
    parts.append(rows)
    ok[rest[good]] = True


def read_fixed_layouts(lines, first, max_layouts, find_layout, read_fixed, leftover):
    """A block's lines from ``first`` on, read in up to ``max_layouts`` fixed layouts.

    ``find_layout(lines, rows)`` gives the layout of the rows left (or None); its ``table``
    maps a line length to the line's data token count (-1: not a line of the layout).
    ``read_fixed(lines, idx, ntok, layout)`` reads the lines that fit -> (FastRows, good).
    Stops when fewer than ``fixedcols.MIN_ROWS`` lines are left or fit; the lines left go
    to ``leftover`` (:func:`add_leftover_rows`). Returns (rows, ok) like the block parsers.
    """
    from nodes.can.fixedcols import MIN_ROWS
    ok = np.zeros(len(lines), dtype=bool)
    parts = []
    rows = np.arange(max(first, 0), len(lines))
    length = lines.end - lines.start
    for _ in range(max_layouts):
        if len(rows) < MIN_ROWS:
            break
        layout = find_layout(lines, rows)
        if layout is None:
            break
        ntok = layout.table[np.minimum(length[rows], len(layout.table) - 1)]
        fits = ntok >= 0
        idx, ntok = (rows, ntok) if fits.all() else (rows[fits], ntok[fits])
        if len(idx) < MIN_ROWS:
            break
        got, good = read_fixed(lines, idx, ntok, layout)
        if not parts and len(idx) == len(lines) and good.all():
            return got, np.ones(len(lines), dtype=bool)         # the whole block
        parts.append(got)
        ok[idx[good]] = True
        rows = rows[~ok[rows]]
    if len(rows):
        add_leftover_rows(parts, ok, lines, rows, leftover)
    return concat_rows(parts), ok
