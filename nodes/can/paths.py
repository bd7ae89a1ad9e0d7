"""Resolve DBC and signal-map arguments: a path, or the name of a bundled ``config/can/`` file."""
from pathlib import Path


def bundled(name, suffix):
    """Return ``name`` if it is a file, else the bundled ``config/can/<name>[suffix]``.

    Raises FileNotFoundError naming the argument when neither exists.
    """
    path = Path(name)
    if path.is_file():
        return path
    filename = path.name if path.suffix else path.name + suffix
    # the source tree first: it needs no import of the config module (and energy_models)
    candidate = Path(__file__).resolve().parents[2] / 'config' / 'can' / filename
    if candidate.is_file():
        return candidate
    try:
        from nodes.common.config import share_dir
        candidate = share_dir() / 'config' / 'can' / filename
    except FileNotFoundError:
        candidate = None
    if candidate is not None and candidate.is_file():
        return candidate
    if path.is_dir():
        raise FileNotFoundError(f'{name}: is a directory (give a {suffix} file or the name of a '
                                'bundled config/can/ file)')
    raise FileNotFoundError(f'{name}: no such file (and no bundled config/can/{path.name})')
