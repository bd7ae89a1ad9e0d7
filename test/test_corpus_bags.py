"""The bag corpus (``bench/bag_corpus.py``) when it is cached: skipped cleanly without it.

The corpus is written by the writers of mcap, mcap-ros2-support and pybag-sdk (downloaded
sdists) and of rosbags; ``python bench/reader_corpus.py --only bags`` builds it in
``$VEHICLE_ENERGY_CACHE/corpus/bags``. Here every bag is read by ours and by a raw rosbags
loop (topics, counts, stamps, decoded values), evaluated (a result or one error line), and
its damaged copies too; any difference of a kind not in ``bag_corpus.EXPLAINED`` fails.
"""
import os
from pathlib import Path
import sys

import pytest

pytest.importorskip('rosbags')

from bench import bag_corpus as bc  # noqa: E402
from bench import reader_corpus as rc  # noqa: E402


def _cache():
    cache = rc.default_cache()
    done = Path(cache) / 'bags' / f'v{bc.CORPUS_VERSION}' / '.complete'
    src = Path(cache) / 'bags' / 'src'
    if not done.is_file() or not all((src / r).is_dir() for _, roots in
                                     bc.BAG_PACKAGES.values() for r in roots):
        pytest.skip(f'bag corpus not cached in {cache} (python bench/reader_corpus.py '
                    '--only bags)')
    return cache


@pytest.mark.skipif(os.environ.get('VEHICLE_ENERGY_NO_CORPUS') == '1', reason='disabled')
def test_bag_corpus_has_no_unexplained_difference(tmp_path):
    cache = _cache()
    # damaged copies of three bags here (the benchmark damages 14): a few seconds
    tally = bc.run_bags([], tmp_path, cache=cache, download=False,
                        damage=('rosbags_v9_mcap', 'rosbags_split_sqlite3', 'pybag_ros2.mcap'))
    bad = [f'{k}: {w}' for k, w in tally.examples
           if k not in bc.EXPLAINED and k not in rc.EXPLAINED]
    assert not bad and not tally.errors, bad[:10]
    assert tally.files >= 30 and tally.equal > 0.8 * tally.items
    assert tally.kinds['damaged_read'] >= 15    # damaged copies read, their losses counted
    # every bag the estimator can use gave the trapezoid distance of the written speeds
    assert not tally.kinds['distance'] and len(tally.reports) >= 30


def test_the_writers_leave_no_trace_in_the_process():
    """The third-party writers and the zstandard shim are importable inside the block only.

    A spawned process (dask's workers in test_fleet) takes the parent's ``sys.path``: a shim
    ``zstandard`` left on it broke distributed's start (no ``__version__``).
    """
    cache = _cache()
    path = list(sys.path)
    had = 'zstandard' in sys.modules
    with bc.writers(cache, download=False) as src:
        assert str(src / 'shim') in sys.path or 'zstandard' in sys.modules
        import mcap.writer  # noqa: F401
    assert sys.path == path
    assert ('zstandard' in sys.modules) == had
    assert not [m for m, mod in list(sys.modules.items())
                if str(src) in (getattr(mod, '__file__', None) or '')]
