"""Output files and directories written safely: staged, renamed when complete, never clobbering.

Rules (every command that writes follows them):

- An output *directory* (``evaluate --out``, ``replay --out``, ``make-bag --out``) is written
  into a temporary sibling (``.NAME.XXXX.partial``) and renamed onto its name only when
  complete, so a failure or a kill leaves no half-written output (a bag without
  ``metadata.yaml``): the partial directory is removed on failure. A complete output holds
  the marker file :data:`MARKER`.
- An existing non-empty directory is refused unless ``force``; even with ``force`` it is
  replaced only when it holds :data:`MARKER` (an earlier output of this package); anything
  else (a user's folder, a bag recorded by ``ros2 bag``) is never deleted.
- An output may not contain, or be inside, one of the run's inputs (``evaluate ev1/outputs_bag
  --out ev1`` would replace its own input).
- A single output *file* (``--csv``, ``--plot``) is written to ``NAME.XXXX.tmp`` in the same
  directory and renamed over ``NAME`` when complete; a path that is an existing directory
  is refused; a device or pipe (``/dev/stdout``) is written in place.
"""
import contextlib
import json
import os
from pathlib import Path
import shutil
import tempfile
import time

MARKER = '.vehicle_energy_output'
PARTIAL_SUFFIX = '.partial'


class OutputError(ValueError):
    """An output cannot be written where asked (one-line message, CLI exit 2)."""


def _inside(a, b):
    """Whether path ``a`` is ``b`` or lies inside ``b`` (both resolved)."""
    try:
        a.relative_to(b)
        return True
    except ValueError:
        return False


def check_inputs(path, inputs):
    """Refuse an output ``path`` that is, contains or lies inside one of ``inputs``."""
    out = Path(path).resolve()
    for inp in inputs or ():
        if inp is None:
            continue
        src = Path(inp).resolve()
        if _inside(src, out) or _inside(out, src):
            raise OutputError(f'output {path} overlaps the input {inp}: choose another '
                              'output directory')


def is_ours(path):
    """Whether directory ``path`` is a complete output of this package (holds the marker)."""
    return (Path(path) / MARKER).is_file()


def check_directory(path, force=False, inputs=()):
    """Raise :class:`OutputError` unless the directory ``path`` may be (re)written."""
    path = Path(path)
    check_inputs(path, inputs)
    if not os.path.lexists(path):
        return
    if _inside(Path.cwd().resolve(), path.resolve()):
        raise OutputError(f'{path} is the current directory (or contains it): choose a new '
                          'output directory')
    if path.is_symlink() or not path.is_dir():
        raise OutputError(f'{path} exists and is not a directory: choose a new output '
                          'directory')
    try:
        empty = not any(path.iterdir())
    except OSError as exc:
        raise OutputError(f'{path}: cannot list it ({exc.strerror})') from None
    if empty:
        return
    if not is_ours(path):
        raise OutputError(f'{path} exists, is not empty and was not written by vehicle-energy '
                          f'(no {MARKER} file): refusing to replace it (choose a new '
                          'output directory)')
    if not force:
        raise OutputError(f'{path} exists (an earlier output): use --force to replace it, or '
                          'choose a new output directory')


def _remove_stale_partials(parent, name):
    """Remove ``.NAME.*.partial`` directories left by killed runs (our pattern only)."""
    try:
        entries = list(Path(parent).iterdir())
    except OSError:
        return
    for p in entries:
        if (p.name.startswith(f'.{name}.') and p.name.endswith(PARTIAL_SUFFIX) and
                p.is_dir() and not p.is_symlink() and (p / (MARKER + '.partial')).is_file()):
            pid = _owner_pid(p)
            if pid is None or not _alive(pid):
                shutil.rmtree(p, ignore_errors=True)


def _owner_pid(p):
    try:
        return int(json.loads((p / (MARKER + '.partial')).read_text()).get('pid'))
    except (OSError, ValueError, TypeError, AttributeError):
        return None


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


class StagedDirectory:
    """Write an output directory under a temporary name; rename it when complete.

    ``with StagedDirectory(out, force=..., inputs=[bag]) as tmp:`` write into ``tmp`` (an
    existing empty directory), or, with ``create=False``, into the path ``tmp`` that does
    not exist yet (a bag writer that creates its own directory). On success the marker is
    written and ``tmp`` renamed onto ``out`` (an earlier output of ours is replaced); on an
    exception ``tmp`` is removed and nothing at ``out`` changes.
    """

    def __init__(self, path, force=False, inputs=(), create=True, info=None):
        self.path = Path(path)
        self.force = force
        self.inputs = list(inputs)
        self.create = create
        self.info = dict(info or {})
        self.tmp = None
        self._holder = None

    def __enter__(self):
        check_directory(self.path, self.force, self.inputs)
        parent = self.path.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise OutputError(f'{parent} exists and is not a directory') from None
        name = self.path.name
        _remove_stale_partials(parent, name)
        self._holder = Path(tempfile.mkdtemp(prefix=f'.{name}.', suffix=PARTIAL_SUFFIX,
                                             dir=str(parent)))
        umask = os.umask(0o022)
        os.umask(umask)
        os.chmod(self._holder, 0o777 & ~umask)      # mkdtemp makes it 0700
        (self._holder / (MARKER + '.partial')).write_text(json.dumps({'pid': os.getpid()}))
        self.tmp = self._holder / name if not self.create else self._holder
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.abort()
            return False
        try:
            self.commit()
        except BaseException:
            self.abort()
            raise
        return False

    def abort(self):
        """Remove the partial output (only what this run created)."""
        if self._holder is not None:
            shutil.rmtree(self._holder, ignore_errors=True)
            self._holder = None

    def commit(self):
        """Write the marker and move the complete output onto its name."""
        src = self.tmp
        if not src.is_dir():
            raise OutputError(f'{self.path}: nothing was written')
        (src / MARKER).write_text(json.dumps(dict(self.info, written_unix_s=time.time())) +
                                  '\n')
        partial = src / (MARKER + '.partial')
        if partial.exists():
            partial.unlink()
        check_directory(self.path, self.force, self.inputs)     # changed meanwhile?
        old = None
        if os.path.lexists(self.path):
            old = Path(tempfile.mkdtemp(prefix=f'.{self.path.name}.', suffix='.old',
                                        dir=str(self.path.parent)))
            os.replace(self.path, old / 'x')
        os.replace(src, self.path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        if self._holder is not None and self._holder != src:
            shutil.rmtree(self._holder, ignore_errors=True)
        self._holder = None


def check_file(path):
    """Refuse a file output that is a directory (or whose parent is not a directory)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f'{path} is a directory: give a file name')
    parent = path.parent
    if os.path.lexists(parent) and not parent.is_dir():
        raise OutputError(f'{parent} is not a directory')


@contextlib.contextmanager
def atomic_file(path, mode='w'):
    """Context manager yielding a temporary path; renamed onto ``path`` when complete.

    A device, pipe or other non-regular existing file is written in place (yielded as is).
    """
    path = Path(path)
    check_file(path)
    if path.exists() and not path.is_file():
        yield path
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'{path.name}.', suffix='.tmp', dir=str(path.parent))
    os.close(fd)
    tmp = Path(tmp)
    umask = os.umask(0o022)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)      # mkstemp makes it 0600: give it a new file's mode
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text(path, text):
    """Write ``text`` to ``path`` atomically (see :func:`atomic_file`)."""
    with atomic_file(path) as tmp:
        with open(tmp, 'w') as fh:
            fh.write(text)
            fh.flush()


def describe_os_error(exc):
    """One line for an OSError: strerror and file name (no traceback)."""
    what = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is not None:
        return f'{exc.filename}: {what}'
    return what


def save_figure(fig, path, dpi=100, opaque_png=False, **kwargs):
    """Save a matplotlib figure atomically; the format follows the suffix (default PNG).

    ``kwargs`` go to ``fig.savefig`` (``pil_kwargs`` only for PNG, the format that uses it).
    ``opaque_png``: a PNG of a figure already at ``dpi`` is drawn once on its canvas and
    written by Pillow as RGB when every pixel is opaque (a quarter less to compress than
    savefig's RGBA; the same pixels).
    """
    fmt = Path(path).suffix.lstrip('.').lower() or 'png'
    if fmt != 'png':
        kwargs.pop('pil_kwargs', None)
    with atomic_file(path) as tmp:
        if fmt == 'png' and opaque_png and fig.dpi == dpi and set(kwargs) <= {'pil_kwargs'}:
            _save_png_rgb(fig, tmp, kwargs.get('pil_kwargs') or {})
        else:
            fig.savefig(tmp, dpi=dpi, format=fmt, **kwargs)
    return Path(path)


def _save_png_rgb(fig, path, pil_kwargs):
    """Render ``fig`` on its Agg canvas once; write RGB (RGBA if any pixel is translucent)."""
    import numpy as np
    from PIL import Image
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    if (rgba[..., 3] == 255).all():
        Image.fromarray(np.ascontiguousarray(rgba[..., :3]), 'RGB').save(
            path, format='png', **pil_kwargs)
    else:
        Image.fromarray(rgba, 'RGBA').save(path, format='png', **pil_kwargs)
