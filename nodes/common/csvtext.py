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
_COMMA, _NL, _DOT, _ZERO = b',\n.0'


def available():
    """Whether the fast path is importable (orjson)."""
    return orjson is not None


def header(names):
    """The header line as pyarrow writes it: every name quoted, ``"`` doubled."""
    return (','.join('"' + str(n).replace('"', '""') + '"' for n in names) + '\n').encode()


def rows(arrays):
    """CSV rows (bytes, one ``\\n``-terminated line per row) of equal-length float columns.

    ``arrays`` a sequence of 1-D arrays (converted to float64). Returns None when orjson is
    not importable.
    """
    if orjson is None:
        return None
    k = len(arrays)
    if not k:
        return b''
    n = len(arrays[0])
    if not n:
        return b''
    per = max(1, BLOCK_VALUES // k)
    block = np.empty((min(n, per), k), dtype=np.float64)
    out = []
    for a in range(0, n, per):
        b = min(n, a + per)
        table = block[:b - a]
        for j, col in enumerate(arrays):     # a block at a time: the transposition in cache
            table[:, j] = col[a:b]
        out.append(_block(table))
    return b''.join(out)


def _block(table):
    """CSV rows of one C-contiguous 2-D float64 block (bytes)."""
    n, k = table.shape
    flat = table.reshape(-1)
    text = orjson.dumps(flat, option=orjson.OPT_SERIALIZE_NUMPY)     # b'[v,v,...,v]'
    body = np.frombuffer(bytearray(text), dtype=np.uint8)[1:]   # writable; ']' ends the last
    ends = np.flatnonzero(body == _COMMA)           # orjson's numbers never hold a comma
    if len(ends) != flat.size - 1:
        raise AssertionError(f'orjson wrote {len(ends) + 1} values for {flat.size}')
    ends = np.append(ends, len(body) - 1)
    body[ends[k - 1::k]] = _NL
    cut = False
    # integral values end in ".0" (only they do: a shortest form has no other trailing 0);
    # bytes to cut are set to NUL (no number or separator holds one) and squeezed out at once
    whole = ends[(body[ends - 1] == _ZERO) & (body[ends - 2] == _DOT)]
    if len(whole):
        body[whole - 1] = 0
        body[whole - 2] = 0
        cut = True
    bad = ~np.isfinite(flat)
    if bad.any():                                   # "null" -> "nan" / "inf" / "-inf"
        starts = np.r_[0, ends[:-1] + 1][bad]
        vals = flat[bad]
        nan = np.isnan(vals)
        neg = vals < 0
        for word, sel in ((b'nan', nan), (b'inf', ~nan & ~neg), (b'-inf', ~nan & neg)):
            at = starts[sel]
            for i, ch in enumerate(word.ljust(4, b'\0')):
                body[at + i] = ch
        cut = True
    if cut:
        body = body[body != 0]
    return body.tobytes()
