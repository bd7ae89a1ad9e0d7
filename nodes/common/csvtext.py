"""CSV text of float64 tables, exact and fast (orjson's shortest round-trip numbers).

A CSV of per-sample outputs is mostly numbers turned into text: pyarrow's CSV writer spends
about 200 ns per double on it (double-conversion's shortest form plus its string builder),
orjson's numpy serialiser about 35 ns. :func:`rows` takes the numbers of a whole block of
rows from one ``orjson.dumps`` of the flattened block (``[v,v,...]``) and turns that into CSV
rows with numpy: the separator after every ``k``-th value becomes a newline, an integral
value loses its ``.0`` (``3.0`` -> ``3``, ``-0.0`` -> ``-0``), and the ``null`` orjson writes
for a non-finite value becomes ``nan``, ``inf`` or ``-inf``.

The text is each number's shortest round-trip form, so every value parses back to the same
double (tested). For ``1e-5 <= |x| < 1e10`` (and 0, NaN, inf) it is byte for byte what
``pyarrow.csv.write_csv`` writes (tested); outside that range the two choose exponent or
positional notation differently (``9.04e-6`` against ``0.00000904``, ``12000000000``
against ``1.2e+10``): the same number.

Without orjson (an optional accelerator) :func:`rows` returns None and callers keep
pyarrow's writer.
"""
import numpy as np

try:            # optional: the CSV falls back to pyarrow's writer without it
    import orjson
except ImportError:         # pragma: no cover - exercised by monkeypatching `orjson = None`
    orjson = None

BLOCK_VALUES = 1 << 18      # values per orjson call: bounded temporaries (~3 MB of text)
INTEGRAL_POSITIONAL = 1e16  # orjson writes integral doubles below it as "X.0"
_COMMA, _NL, _DOT, _ZERO = b',\n.0'


def available():
    """Whether the fast path is importable (orjson)."""
    return orjson is not None


def header(names):
    """The header line as pyarrow writes it: every name quoted, ``"`` doubled."""
    return (','.join('"' + str(n).replace('"', '""') + '"' for n in names) + '\n').encode()


def rows(arrays):
    """The CSV lines of equal-length float columns as bytes, each ending in a newline.

    ``arrays`` a sequence of 1-D arrays (converted to float64). Returns None when orjson is
    not importable.
    """
    if orjson is None:
        return None
    return b''.join(blocks(arrays))


def blocks(arrays):
    """The rows of :func:`rows` in pieces of about :data:`BLOCK_VALUES` values.

    Bytes-like uint8 arrays, for writing without joining them (``file.writelines``);
    requires orjson.
    """
    k = len(arrays)
    n = len(arrays[0]) if k else 0
    if not n:
        return
    per = max(1, BLOCK_VALUES // k)
    block = np.empty((min(n, per), k), dtype=np.float64)
    for a in range(0, n, per):
        b = min(n, a + per)
        table = block[:b - a]
        for j, col in enumerate(arrays):     # a block at a time: the transposition in cache
            table[:, j] = col[a:b]
        yield _block(table)


def _block(table):
    """CSV rows of one C-contiguous 2-D float64 block (a uint8 array: bytes-like)."""
    n, k = table.shape
    flat = table.reshape(-1)
    buf = bytearray(orjson.dumps(flat, option=orjson.OPT_SERIALIZE_NUMPY))   # [v,v,...,v]
    body = np.frombuffer(buf, dtype=np.uint8)       # a writable view of buf
    # bytes to cut are set to NUL (no number or separator holds one), squeezed out at the end
    body[0] = 0                                     # '['
    ends = np.flatnonzero(body == _COMMA)           # orjson's numbers never hold a comma
    if len(ends) != flat.size - 1:
        raise AssertionError(f'orjson wrote {len(ends) + 1} values for {flat.size}')
    ends = np.append(ends, len(body) - 1)           # ']' ends the last value
    body[ends[k - 1::k]] = _NL
    # integral values below 1e16 are written "X.0" (larger ones "1e+16"), no other has a
    # trailing ".0" (a shortest form has no trailing zero after the point)
    whole = ends[(flat == np.trunc(flat)) & (np.abs(flat) < INTEGRAL_POSITIONAL)]
    body[whole - 1] = 0
    body[whole - 2] = 0
    bad = ~np.isfinite(flat)
    if bad.any():                                   # "null" -> "nan" / "inf" / "-inf"
        starts = np.r_[1, ends[:-1] + 1][bad]
        vals = flat[bad]
        nan = np.isnan(vals)
        neg = vals < 0
        for word, sel in ((b'nan', nan), (b'inf', ~nan & ~neg), (b'-inf', ~nan & neg)):
            at = starts[sel]
            for i, ch in enumerate(word.ljust(4, b'\0')):
                body[at + i] = ch
    # numpy's boolean selection runs without the GIL (bytearray.translate, 30 % less CPU,
    # holds it: the main thread, reading the bag, would wait for it)
    return body[body != 0]
