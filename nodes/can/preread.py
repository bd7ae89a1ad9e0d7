"""A text log read while the process imports numpy (start-up of ``can decode``).

The interpreter spends about 0.2 s importing numpy and the package before a reader can run;
reading a 60 MB log into memory takes about 0.04 s more, in the ``read`` system call, which
runs without the GIL. :func:`start` begins that read in a thread before the imports, so that on a
machine with a free core it is done when the reader asks for the bytes (:func:`take`). The
bytes are used only when the file is unchanged since (device, inode, size and modification
time the same before the read, after it and when taken); else the reader reads the file
itself. Standard library only: importing this module must not import numpy.
"""
import os
import stat
import threading

#: Suffixes of the logs read whole into memory by the vectorised text readers.
TEXT_SUFFIXES = ('.log', '.asc', '.trc', '.csv')
#: ``can decode`` options followed by a value (the others are flags).
_FLAGS = {'--json', '--no-dbc-cache', '-h', '--help'}
_pending = {}
_lock = threading.Lock()


def _identity(st):
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def log_argument(words):
    """The LOG argument of ``can decode`` words after ``decode`` (None when unsure)."""
    skip = False
    for word in words:
        if skip:
            skip = False
        elif word == '--':
            return None
        elif word.startswith('-'):
            skip = word not in _FLAGS and '=' not in word
        else:
            return word
    return None


def start(path):
    """Begin reading the text log ``path`` in a daemon thread; returns whether it began."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return False
    if not stat.S_ISREG(st.st_mode) or not str(path).lower().endswith(TEXT_SUFFIXES):
        return False
    entry = {'done': threading.Event(), 'data': None, 'identity': _identity(st)}

    def work():
        try:
            with open(path, 'rb') as f:
                data = f.read()
                after = _identity(os.fstat(f.fileno()))
            if after == entry['identity']:
                entry['data'] = data
        except (OSError, MemoryError):
            pass
        finally:
            entry['done'].set()

    with _lock:
        _pending[os.path.realpath(path)] = entry
    threading.Thread(target=work, name='can-log-preread', daemon=True).start()
    return True


def take(path):
    """The bytes :func:`start` read of ``path`` if the file is unchanged since, else None.

    Waits for the read to finish; the bytes are handed out once.
    """
    with _lock:
        entry = _pending.pop(os.path.realpath(path), None)
    if entry is None:
        return None
    entry['done'].wait()
    try:
        same = _identity(os.stat(path)) == entry['identity']
    except OSError:
        return None
    return entry['data'] if same else None
