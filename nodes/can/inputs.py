"""The DBC and signal map a CAN command works with, from ``--dbc`` / ``--map``."""
from nodes.can.dbc_cache import load_cached
from nodes.can.paths import bundled as _bundled


def load_inputs(args, require_dbc=True):
    """Load ``(database, bound_map or None)`` from ``--dbc`` / ``--map``.

    The DBC goes through the compiled-DBC cache (:mod:`nodes.can.dbc_cache`) unless
    ``args.no_dbc_cache``; what the cache did is ``dbc_cache.cache_info(database)``.
    """
    signal_map = None
    if getattr(args, 'map', None):
        from nodes.can.signal_map import load_map          # with --map only (YAML, units)
        signal_map = load_map(_bundled(args.map, '.yaml'))
    dbc = args.dbc or (signal_map.dbc if signal_map is not None else None)
    if dbc is None:
        if require_dbc:
            raise ValueError('give --dbc DBC (or a --map whose dbc: key names one)')
        return None, None
    database, _ = load_cached(_bundled(dbc, '.dbc'),
                              cache=not getattr(args, 'no_dbc_cache', False))
    return database, (signal_map.bind(database) if signal_map is not None else None)
