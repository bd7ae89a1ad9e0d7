"""Offline, vectorised evaluation of a rosbag: the estimator over recorded topics, no DDS.

The bag is streamed in chunks of about ``chunk_messages`` messages (memory bounded whatever
the bag's length). Per chunk:

1. messages are decoded per topic in batches (numpy for ``std_msgs/Float64``, see
   :mod:`nodes.bags.bag_io`; other types through the bag's own definitions,
   :mod:`nodes.bags.topics`);
2. the speed samples are the clock (as in the live node): they are sorted by stamp; repeated
   stamps, non-finite, negative or absurd speeds are dropped and counted;
3. every other input is aligned on the speed samples by zero-order hold with an age limit,
   exactly as the node's :class:`nodes.estimator.inputs.InputCache` does: the latest *finite* value
   received at or before the sample, NaN (not available) when older than ``max_age_s``; a
   missing slope counts as 0 rad;
4. the samples are split where the gap between two speed samples exceeds ``max_gap_s``
   (integration restarts, totals and state kept, like ``OnlineEstimator``), and each piece runs
   through :func:`energy_models.simulate` carrying ``res.state``; totals add with
   :func:`energy_models.summary.add_totals`. No physics here;
5. the intervals integrated go through the live node's gap monitor
   (:mod:`nodes.estimator.gaps`): samples lost before the bag are counted in the report
   (``samples_missing``, ``speed_gaps``, ``interpolated_s``) and a note.

Outputs (all optional sinks): a table (CSV, Parquet with pyarrow), a bag of the output topics
(the live node's names), and a PNG plot from a bounded, decimated copy of the series.
"""
from dataclasses import dataclass, field
import math
from pathlib import Path
import queue
import sys
import threading

import numpy as np

from energy_models import simulate
from energy_models.profile import MAX_SPEED_MPS, MEASURED_SIGNALS
from energy_models.summary import add_totals, summary as make_summary

from nodes.bags import bag_io

from nodes.bags import topics as bag_topics
from nodes.bags.bag_io import BagError, NS
from nodes.common import csvtext
from nodes.common.plausibility import describe, plausible
from nodes.estimator.gaps import describe_gaps, GapMonitor

# output topic -> output column (only those the powertrain produces are written)
FLOAT_OUTPUTS = (
    ('energy/wheel_power', 'wheel_power_w'),
    ('energy/fuel_power', 'fuel_power_w'),
    ('energy/electric_power', 'electric_power_w'),
    ('energy/metabolic_power', 'metabolic_power_w'),
    ('energy/fuel_energy', 'fuel_energy_j'),
    ('energy/electric_energy', 'battery_energy_j'),
    ('energy/metabolic_energy', 'metabolic_energy_j'),
    ('energy/equivalence_factor', 'equivalence_factor'),
    ('cyclist/fatigue', 'fatigue'),
)
CUMULATIVE = (('fuel_power_w', 'fuel_energy_j'), ('electric_power_w', 'battery_energy_j'),
              ('metabolic_power_w', 'metabolic_energy_j'), ('wheel_power_w', 'wheel_energy_j'))
PLOT_KEYS = ('t_s', 'dt_s', 'speed_mps', 'wheel_power_w', 'fuel_power_w', 'electric_power_w',
             'metabolic_power_w', 'soc', 'equivalence_factor', 'fatigue', 'fuel_energy_j',
             'battery_energy_j', 'metabolic_energy_j', 'wheel_energy_j', 'soc_measured')


@dataclass
class EvalResult:
    """Summary (DESIGN.md keys), bag report (counts, notes) and files written."""

    summary: dict
    report: dict
    files: dict = field(default_factory=dict)
    outputs: dict = None


def clock_seconds(t_ns):
    """Seconds of node-clock nanoseconds, as the node computes them (``ns * 1e-9``)."""
    return np.asarray(t_ns, dtype=np.int64) * 1e-9


def header_seconds(t_ns):
    """Seconds of header stamps, as the node computes them (``sec + nanosec * 1e-9``)."""
    t = np.asarray(t_ns, dtype=np.int64)
    return (t // NS).astype(float) + (t % NS).astype(float) * 1e-9


_DEFAULT_MAP = bag_topics.TopicMap()


class _Aligner:
    """Zero-order hold of one input across chunks (latest plausible value, age limit)."""

    def __init__(self, max_age_s, signal=None):
        self.max_age_s = max_age_s
        self.signal = signal
        self.rejected = 0
        self.t = np.empty(0)
        self.v = np.empty(0)

    def add(self, t_s, values):
        ok = plausible(self.signal, values)   # the node's rule: reject, hold the last good
        self.rejected += int(np.count_nonzero(~ok))
        self.t = np.concatenate([self.t, t_s[ok]])
        self.v = np.concatenate([self.v, values[ok]])

    def at(self, t_s):
        """Values at sample times ``t_s`` (NaN when stale); keeps what later samples need."""
        if len(self.t) > 1 and np.any(self.t[1:] < self.t[:-1]):
            order = np.argsort(self.t, kind='stable')
            self.t, self.v = self.t[order], self.v[order]
        if not len(t_s):
            return np.empty(0)
        idx = np.searchsorted(self.t, t_s, side='right') - 1
        have = idx >= 0
        j = np.maximum(idx, 0)
        if len(self.t):
            age = t_s - self.t[j]
            out = np.where(have & (age >= -1e-9) & (age <= self.max_age_s), self.v[j], np.nan)
        else:
            out = np.full(len(t_s), np.nan)
        keep = max(int(idx.max()), 0)
        self.t, self.v = self.t[keep:], self.v[keep:]
        return out


class _Decimator:
    """Bounded copy of a long series for plotting that keeps the peaks of every column.

    Samples are grouped in blocks of ``stride`` consecutive rows, ``stride`` chosen from the
    expected number of rows for about ``blocks`` blocks (several per pixel column of the
    plot); of each block only its first and last rows and the rows where a plotted column has
    its minimum or maximum are kept (M4, as :func:`nodes.common.plots.minmax_columns` does
    per pixel column), so no extreme is lost. When more than ``max_rows`` rows are kept (more
    samples than expected), the stride doubles until at most half of that remain: the kept
    rows are reduced the same way (the extremes of a block are among those of its halves).
    """

    def __init__(self, expected_rows=None, blocks=4000, max_rows=120_000):
        self.max_rows = max_rows
        self.stride = max(1, int(expected_rows or 0) // blocks)
        self.seen = 0
        self.kept = 0
        self.parts = []          # (sample indices, {column: values}) per chunk

    @staticmethod
    def _drawn(part):
        return [v for k, v in part.items() if k not in ('t_s', 'dt_s')]

    def _select(self, idx, part):
        """Rows of samples ``idx`` (sorted sample numbers) to keep for blocks of ``stride``."""
        from nodes.common.plots import run_extremes
        block = idx // self.stride
        starts = np.flatnonzero(np.r_[True, block[1:] != block[:-1]])
        picks = [starts, np.r_[starts[1:], len(idx)] - 1]
        picks += [run_extremes(starts, v) for v in self._drawn(part)]
        return np.unique(np.concatenate(picks))

    def add(self, cols):
        n = len(cols['t_s'])
        if not n:
            return
        part = {k: np.asarray(cols[k], dtype=float) for k in PLOT_KEYS if k in cols}
        keep = (self._select(self.seen + np.arange(n), part) if self.stride > 1
                else np.arange(n))
        self.parts.append((self.seen + keep, {k: v[keep] for k, v in part.items()}))
        self.seen += n
        self.kept += len(keep)
        if self.kept > self.max_rows:
            idx, part = self._joined()
            while len(idx) > self.max_rows // 2:
                self.stride *= 2
                keep = self._select(idx, part)
                idx, part = idx[keep], {k: v[keep] for k, v in part.items()}
            self.parts, self.kept = [(idx, part)], len(idx)

    def _joined(self):
        keys = [k for k in PLOT_KEYS if any(k in p for _, p in self.parts)]
        idx = np.concatenate([i for i, _ in self.parts])
        return idx, {k: np.concatenate([p[k] if k in p else np.full(len(i), np.nan)
                                        for i, p in self.parts]) for k in keys}

    def series(self):
        return self._joined()[1] if self.parts else {}


class _Keeper:
    """All per-interval outputs, concatenated (``keep_outputs=True``)."""

    def __init__(self):
        self.parts = []

    def add(self, cols):
        self.parts.append(cols)

    def outputs(self):
        if not self.parts:
            return {}
        keys = [k for k in self.parts[0] if all(k in p for p in self.parts)]
        return {k: np.concatenate([np.asarray(p[k]) for p in self.parts]) for k in keys}


class _WorkerSink:
    """A sink whose work runs in its own thread, in order, behind a queue of two chunks.

    Writing the table and the output bag (pyarrow's CSV/Parquet writers, one SQLite
    statement per chunk: both release the GIL) then overlaps reading and evaluating the
    next chunk instead of adding to it; the bounded queue keeps memory flat. ``_open``,
    ``_add`` and ``_close`` run in the worker (SQLite connections stay in the thread that
    opened them); an error there is raised by the next :meth:`add` or by :meth:`close`.
    """

    _DEPTH = 2

    def _start(self):
        self._queue = queue.Queue(maxsize=self._DEPTH)
        self._error = None
        self._result = {}
        opened = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(opened,), daemon=True,
                                        name=type(self).__name__)
        self._thread.start()
        opened.wait()
        self._raise()

    def _raise(self):
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def _run(self, opened):
        try:
            self._open()
        except BaseException as exc:    # handed to the caller
            self._error = exc
            opened.set()
            return
        opened.set()
        while True:
            item = self._queue.get()
            if item is None:
                break
            if self._error is None:
                try:
                    self._add(*item)
                except BaseException as exc:    # raised by add() or close()
                    self._error = exc
        try:
            self._result = self._close()
        except BaseException as exc:
            self._error = self._error or exc

    def add(self, *args):
        """Queue one chunk (blocks while two are waiting)."""
        self._raise()
        if not self._thread.is_alive():
            raise RuntimeError(f'{type(self).__name__} is closed')
        self._queue.put(args)

    def close(self):
        """Finish the queued chunks and the files; returns {kind: path}."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self._raise()
        return self._result


def _arrow_table(pa, names, arrays):
    """pyarrow table of float64 columns, built on the numpy buffers (no copy).

    ``pa.table``/``pa.array`` of numpy arrays import ``pyarrow.compute`` on first use
    (0.2 s on an idle machine, over 1 s on a loaded one): ``Array.from_buffers`` does not,
    and gives the same arrays (no nulls: NaN stays NaN, as ``pa.array`` leaves it).
    """
    cols = []
    for a in arrays:
        a = np.ascontiguousarray(a, dtype=np.float64)
        cols.append(pa.Array.from_buffers(pa.float64(), len(a), [None, pa.py_buffer(a)]))
    return pa.Table.from_arrays(cols, names=list(names))


EXACT_INT_TEXT = 2**31      # below it, integral doubles print as integers do (tested)


def _integer_columns(pa, table, arrays):
    """``table`` with the integral float columns of this chunk as int64, for the CSV only.

    pyarrow prints an integral double below :data:`EXACT_INT_TEXT` in magnitude with the
    same characters as the integer (``3.0`` -> ``3``), in half the time: flags, gears, modes
    and all-zero columns; -0.0 (printed ``-0``), NaN and inf keep the float path. The CSV
    bytes are those of the float table (tested); Parquet keeps float64.
    """
    cols = []
    for col, a in zip(table.columns, arrays):
        whole = np.all((a == np.trunc(a)) & (np.abs(a) < EXACT_INT_TEXT))
        if whole and not np.signbit(a).any():
            col = pa.Array.from_buffers(pa.int64(), len(a),
                                        [None, pa.py_buffer(a.astype(np.int64))])
        cols.append(col)
    return pa.Table.from_arrays(cols, names=table.column_names)


class TableSink(_WorkerSink):
    """Incremental CSV (and Parquet when pyarrow is importable) of the per-interval outputs.

    The CSV text comes from :mod:`nodes.common.csvtext` (orjson's shortest round-trip
    numbers, a third of the time of pyarrow's writer); without orjson from pyarrow's CSV
    writer (integral columns through int64, :func:`_integer_columns`), without pyarrow from
    ``numpy.savetxt`` (``%.17g``). Every path parses back to the same doubles (tested).
    """

    def __init__(self, out_dir, parquet=True):
        self.csv_path = Path(out_dir) / 'outputs.csv'
        self.parquet_path = Path(out_dir) / 'outputs.parquet'
        self.columns = None
        self._csv = self._pq = self._fh = None
        try:
            import pyarrow  # noqa: F401
            import pyarrow.csv  # noqa: F401
            import pyarrow.parquet  # noqa: F401
            self.pa = True
        except ImportError:
            self.pa = False
        self.parquet = parquet and self.pa
        self._start()

    def _open(self):
        pass

    def _add(self, cols):
        """Append one chunk of per-interval columns."""
        if self.columns is None:
            self.columns = [k for k, a in cols.items() if np.asarray(a).dtype.kind in 'fiub']
        n = len(cols['t_s'])
        arrays = [np.asarray(cols[k], dtype=float) if k in cols else np.full(n, np.nan)
                  for k in self.columns]
        if self.parquet:
            import pyarrow as pa
            import pyarrow.parquet as pq
            table = _arrow_table(pa, self.columns, arrays)
            if self._pq is None:
                # no dictionary pages: float columns rarely repeat, and trying costs
                # 5x the time of the plain encoding (files come out smaller, too)
                self._pq = pq.ParquetWriter(str(self.parquet_path), table.schema,
                                            use_dictionary=False)
            self._pq.write_table(table)
        if csvtext.available():
            if self._fh is None:
                self._fh = open(self.csv_path, 'wb')
                self._fh.write(csvtext.header(self.columns))
            self._fh.writelines(csvtext.blocks(arrays))
        elif self.pa:
            import pyarrow as pa
            import pyarrow.csv as pcsv
            table = _arrow_table(pa, self.columns, arrays)
            first = self._csv is None
            if first:
                self._csv = pa.OSFile(str(self.csv_path), 'wb')
            pcsv.write_csv(_integer_columns(pa, table, arrays), self._csv,
                           pcsv.WriteOptions(include_header=first))
        else:
            if self._fh is None:
                self._fh = open(self.csv_path, 'w')
                self._fh.write(','.join(self.columns) + '\n')
            np.savetxt(self._fh, np.column_stack(arrays), delimiter=',', fmt='%.17g')

    def _close(self):
        files = {}
        for w in (self._csv, self._pq, self._fh):
            if w is not None:
                w.close()
        if self.columns is not None:
            files['table_csv'] = str(self.csv_path)
            if self._pq is not None:
                files['table_parquet'] = str(self.parquet_path)
        return files


class BagSink(_WorkerSink):
    """Bag of the output topics (Float64 by numpy; battery/state as BatteryState)."""

    def __init__(self, path, storage, powertrain):
        self.path = path
        self.storage = storage
        cfg = powertrain.cfg
        self.capacity_ah = cfg['battery.capacity_ah'] if powertrain.has_battery else None
        self.max_voltage_v = (cfg.get('battery.max_voltage_v') if hasattr(cfg, 'get')
                              else None) if powertrain.has_battery else None
        self._enc = None
        self.bag = None
        self._start()

    def _open(self):
        self.bag = bag_io.BagWriter(self.path, storage=self.storage)

    def _add(self, t_ns, cols):
        """Write one chunk of outputs stamped ``t_ns`` (interval ends)."""
        present = [(topic, key) for topic, key in FLOAT_OUTPUTS if key in cols]
        self.bag.write_float64_columns([t for t, _ in present], t_ns,
                                       [cols[k] for _, k in present])
        if 'soc' in cols and self.capacity_ah:
            self._battery(t_ns, cols)

    def _battery_encoder(self):
        store = self.bag.store
        T = store.types
        cap = float(self.capacity_ah)

        def make(sec, nanosec, voltage, current, charge, percentage, status, health):
            return T['sensor_msgs/msg/BatteryState'](
                header=T['std_msgs/msg/Header'](
                    stamp=T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec),
                    frame_id=''),
                voltage=voltage, temperature=math.nan, current=current, charge=charge,
                capacity=cap, design_capacity=cap, percentage=percentage,
                power_supply_status=status, power_supply_health=health,
                power_supply_technology=0, present=True,
                cell_voltage=np.empty(0, np.float32), cell_temperature=np.empty(0, np.float32),
                location='', serial_number='')
        return bag_io.TemplateEncoder(store, 'sensor_msgs/msg/BatteryState', make, dict(
            sec='<i4', nanosec='<u4', voltage='<f4', current='<f4', charge='<f4',
            percentage='<f4', status='|u1', health='|u1'))

    def _battery(self, t_ns, cols):
        """BatteryState as the node publishes it (``nodes.ros.msgs.battery_state``)."""
        if self._enc is None:
            self._enc = self._battery_encoder()
        n = len(t_ns)
        nan = np.full(n, np.nan)
        soc = np.asarray(cols['soc'], dtype=float)
        i = np.asarray(cols.get('current_a', nan), dtype=float)
        v = np.asarray(cols.get('voltage_v', nan), dtype=float)
        # POWER_SUPPLY_STATUS: 2 discharging, 1 charging, 3 not charging, 0 unknown
        status = np.where(i > 1e-3, 2, np.where(i < -1e-3, 1, 3))
        status = np.where(np.isfinite(i), status, 0)
        health = np.where(np.isfinite(soc), 1, 0)           # GOOD / UNKNOWN
        vmax = self.max_voltage_v
        if vmax:
            health = np.where(np.isfinite(v) & (v > vmax), 4, health)   # OVERVOLTAGE
        datas = self._enc.encode(n, sec=t_ns // NS, nanosec=t_ns % NS, voltage=v,
                                 current=-i, charge=soc * float(self.capacity_ah),
                                 percentage=soc, status=status, health=health)
        self.bag.write_batch('battery/state', 'sensor_msgs/msg/BatteryState', t_ns, datas)

    def _close(self):
        self.bag.close()
        return {'bag': str(self.path)}


def _progress(total, enabled):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, unit='msg', unit_scale=True, desc='evaluate', file=sys.stderr)


def plan_connections(reader, tmap):
    """Split the bag's connections into used ones and notes on the rest.

    Returns ``(used, notes, missing)``: used maps connection id -> (connection, entry,
    CanFrameDecoder or None); notes are human-readable strings; ``missing`` lists the mapped
    topics that are not in the bag.
    """
    used, notes = {}, bag_io.open_notes(reader)
    present = set()
    for conn in reader.connections:
        entry = tmap.entry(conn.topic)
        if entry is None:
            notes.append(f'ignored topic {conn.topic} ({conn.msgtype}): not in the topic map')
            continue
        if conn.msgtype not in bag_topics.accepted_types(entry.signal):
            notes.append(f'ignored topic {conn.topic}: type {conn.msgtype} is not supported for '
                         f'{entry.signal} (supported: '
                         f'{", ".join(bag_topics.accepted_types(entry.signal))})')
            continue
        decoder = None
        if entry.signal == 'can_frames':
            try:
                decoder = bag_topics.CanFrameDecoder(entry)
            except (ValueError, OSError) as exc:
                notes.append(f'ignored topic {conn.topic}: CAN frames unsupported here ({exc})')
                continue
            for t in decoder.mapper.bound.topics:
                present.add(bag_topics.normalise(t))
        used[conn.id] = (conn, entry, decoder)
        present.add(entry.topic)
    missing = [t for t, e in tmap.topics.items() if t not in present]
    return used, notes, missing


class _Evaluator:
    """The streaming state: aligners, carried sample, estimator state, totals, sinks."""

    def __init__(self, powertrain, tmap, sinks, state=None):
        self.pt = powertrain
        self.tmap = tmap
        self.sinks = sinks
        self.state = state or powertrain.initial_state()
        self.soc_initial = self.state.soc
        self.totals = {}
        self.aligners = {}
        self.speed = []
        self.held = None
        self.reorder_window_s = 2.0
        self.max_age_s = tmap.max_age_s
        self.max_gap_s = tmap.max_gap_s
        self.max_speed_mps = getattr(tmap, 'max_speed_mps', MAX_SPEED_MPS)
        self.carry = None            # last accepted sample (dict of scalars)
        self.cum = {}
        self.counts = dict(speed_samples=0, samples_used=0, bad_speed=0, repeated_stamp=0,
                           late_samples=0, reordered=0, time_jumps=0, intervals=0, segments=0,
                           undecodable=0)
        self.signals_seen = set()
        self.reference = {}
        self.gaps = GapMonitor()     # samples lost before the bag: the live node's rule

    def _aligner(self, signal):
        if signal not in self.aligners:
            self.aligners[signal] = _Aligner(self.max_age_s, signal)
        return self.aligners[signal]

    def feed(self, signal, t_s, values, t_ns=None, now_s=None):
        """Add decoded samples of one signal.

        Inputs: ``t_s`` the receive time [s] on the node clock (bag time, or header stamp when
        the map says so). Speed: ``t_ns`` the integer stamp the sample is integrated at (for
        ordering), ``t_s`` the same in seconds, ``now_s`` the receive time the other inputs'
        ages are measured at (the node measures them at reception).
        """
        if signal == 'speed_mps':
            self.speed.append((np.asarray(t_ns, dtype=np.int64), np.asarray(t_s, dtype=float),
                               np.asarray(now_s, dtype=float), np.asarray(values, dtype=float)))
        else:
            self.signals_seen.add(signal)
            self._aligner(signal).add(np.asarray(t_s, dtype=float),
                                      np.asarray(values, dtype=float))

    def process(self, final=False):
        """Integrate the speed samples received so far.

        Samples within ``reorder_window_s`` of the newest stamp are held back until the next
        chunk (or the end), so stamps out of order across a chunk boundary are still sorted.
        Their inputs are aligned now: every message received before them is already read.
        """
        c = self.counts
        if self.speed:
            t_ns, t_s, now_s, v = (np.concatenate(x) for x in zip(*self.speed))
            self.speed = []
            c['speed_samples'] += len(t_ns)
            good = np.isfinite(v) & (v >= 0) & (v <= self.max_speed_mps)
            c['bad_speed'] += int(np.count_nonzero(~good))
            if not good.all():
                t_ns, t_s, now_s, v = t_ns[good], t_s[good], now_s[good], v[good]
            cols = {sig: self.aligners[sig].at(now_s) for sig in self.signals_seen}
            new = dict(t_ns=t_ns, t_s=t_s, v=v, **cols)
        else:
            new = None
        parts = [p for p in (self.held, new) if p is not None]
        self.held = None
        if not parts:
            return
        names = set().union(*parts) - {'t_ns', 't_s', 'v'}
        smp = {}
        for k in ('t_ns', 't_s', 'v', *sorted(names)):
            smp[k] = np.concatenate([p[k] if k in p else np.full(len(p['t_ns']), np.nan)
                                     for p in parts])
        t_ns = smp['t_ns']
        if len(t_ns) > 1 and np.any(t_ns[1:] < t_ns[:-1]):
            c['reordered'] += int(np.count_nonzero(t_ns[1:] < t_ns[:-1]))
            order = np.argsort(t_ns, kind='stable')
            smp = {k: a[order] for k, a in smp.items()}
            t_ns = smp['t_ns']
        keep = np.ones(len(t_ns), bool)
        if self.carry is not None:
            late = t_ns <= self.carry['t_ns']
            c['late_samples'] += int(np.count_nonzero(late & (t_ns < self.carry['t_ns'])))
            c['repeated_stamp'] += int(np.count_nonzero(t_ns == self.carry['t_ns']))
            keep &= ~late
        if len(t_ns) > 1:
            rep = np.r_[False, t_ns[1:] == t_ns[:-1]]
            c['repeated_stamp'] += int(np.count_nonzero(rep & keep))
            keep &= ~rep
        if not final and keep.any():
            hold = keep & (t_ns > t_ns[keep].max() - int(self.reorder_window_s * NS))
            if hold.any():
                self.held = {k: a[hold] for k, a in smp.items()}
                keep &= ~hold
        if not keep.all():
            smp = {k: a[keep] for k, a in smp.items()}
        if not len(smp['t_ns']):
            return
        c['samples_used'] += len(smp['t_ns'])
        slope = smp.pop('slope_rad', None)
        n = len(smp['t_ns'])
        slope = np.zeros(n) if slope is None else np.where(np.isfinite(slope), slope, 0.0)
        t_ns, t_s, v = smp.pop('t_ns'), smp.pop('t_s'), smp.pop('v')
        cols = smp
        if self.carry is not None:
            k = self.carry
            t_ns = np.r_[k['t_ns'], t_ns]
            t_s = np.r_[k['t_s'], t_s]
            v = np.r_[k['v'], v]
            slope = np.r_[k['slope_rad'], slope]
            for sig in cols:
                cols[sig] = np.r_[k.get(sig, np.nan), cols[sig]]
        self.carry = dict(t_ns=int(t_ns[-1]), t_s=float(t_s[-1]), v=float(v[-1]),
                          slope_rad=float(slope[-1]),
                          **{s: float(a[-1]) for s, a in cols.items()})
        if len(t_s) < 2:
            return
        gaps = np.flatnonzero(np.abs(np.diff(t_s)) > self.max_gap_s) + 1
        c['time_jumps'] += len(gaps)
        bounds = np.r_[0, gaps, len(t_s)]
        for a, b in zip(bounds[:-1], bounds[1:]):
            if b - a >= 2:
                self.gaps.intervals(t_s[a:b - 1], t_s[a + 1:b])
                self._segment(t_ns[a:b], t_s[a:b], v[a:b], slope[a:b],
                              {s: x[a:b] for s, x in cols.items()})

    def _reference(self, cols):
        """First/last finite measured reference values (BatteryState) for the report."""
        for s in bag_topics.REFERENCE_SIGNALS:
            x = cols.get(s)
            if x is None:
                continue
            fin = x[np.isfinite(x)]
            if len(fin):
                self.reference.setdefault(s + '_initial', float(fin[0]))
                self.reference[s + '_final'] = float(fin[-1])

    def _segment(self, t_ns, t_s, v, slope, cols):
        measured = {s: x for s, x in cols.items() if s in MEASURED_SIGNALS}
        res = simulate(self.pt, t_s, v, slope, measured=measured, state=self.state)
        self.state = res.state
        self.totals = add_totals(self.totals, res.totals) if self.totals else dict(res.totals)
        self.counts['intervals'] += len(t_s) - 1
        self.counts['segments'] += 1
        self._reference(cols)
        if not self.sinks:
            return
        out = dict(res.outputs)
        for power, energy in CUMULATIVE:
            if power in out:
                e = self.cum.get(energy, 0.0) + np.cumsum(out[power] * out['dt_s'])
                self.cum[energy] = float(e[-1])
                out[energy] = e
        for s, x in cols.items():
            if s not in MEASURED_SIGNALS:
                out[s] = x[1:]
        for sink in self.sinks:
            if isinstance(sink, BagSink):
                sink.add(t_ns[1:], out)
            else:
                sink.add(out)

    def summary(self):
        """The summary object (same construction as ``simulate`` / ``OnlineEstimator``)."""
        return make_summary(self.pt, self.totals, self.soc_initial, state=self.state)


def evaluate_bag(bag, powertrain, topic_map=None, *, out_dir=None, chunk_messages=200_000,
                 progress=None, storage='mcap', table=True, bag_out=True, plot=True,
                 state=None, node_params=None, keep_outputs=False, sinks=()):
    """Evaluate ``powertrain`` over the bag at ``bag``; returns an :class:`EvalResult`.

    ``topic_map`` a :class:`nodes.bags.topics.TopicMap` (default: node topic names);
    ``out_dir`` (optional) receives ``outputs.csv``/``.parquet``, the output bag
    ``outputs_bag/`` (``storage`` 'mcap', the default, as ROS 2 Jazzy's ``ros2 bag record``,
    or 'sqlite3') and ``evaluate.png`` (the CLI adds
    ``summary.json``); ``table``/``bag_out``/``plot`` switch those off;
    ``progress`` True/False/None (None: a tqdm bar only when stderr is a terminal);
    ``node_params`` the ``node.*`` parameters of the vehicle file (input age limit, gap,
    header stamps) so that the offline alignment is the live node's; ``keep_outputs`` also
    returns the concatenated per-interval outputs in ``EvalResult.outputs`` (memory grows
    with the bag: for demos and small bags); ``sinks`` extra objects with ``add(columns)``
    and ``close() -> {kind: path}`` that receive every chunk of per-interval outputs.
    Raises :class:`nodes.bags.bag_io.BagError` for an unreadable bag or one without speed.
    """
    tmap = (topic_map or bag_topics.TopicMap()).resolved(node_params)
    bag = Path(bag)
    sinks = list(sinks)
    files = {}
    decim = None
    with bag_io.open_bag(bag) as reader:
        used, notes, missing = plan_connections(reader, tmap)
        speed_topics = [e.topic for _, e, _ in used.values() if e.signal == 'speed_mps']
        can_speed = any(d is not None for _, _, d in used.values())
        if not speed_topics and not can_speed:
            raise BagError(bag_topics.no_speed_message(bag, tmap, reader.connections))
        if out_dir is not None:
            out_dir = Path(out_dir)
            out_dir.mkdir(parents=True, exist_ok=True)
            if table:
                sinks.append(TableSink(out_dir))
            if bag_out:
                ob = out_dir / 'outputs_bag'
                if ob.exists():     # never delete what this run did not create
                    raise BagError(f'{ob} exists already: choose a new output directory')
                sinks.append(BagSink(ob, storage or 'mcap', powertrain))
            if plot:
                # about one sample per speed message (CAN frames: found as they come)
                decim = _Decimator(sum(c.msgcount for c, e, _ in used.values()
                                       if e.signal == 'speed_mps'))
                sinks.append(decim)
        keeper = _Keeper() if keep_outputs else None
        if keeper is not None:
            sinks.append(keeper)
        ev = _Evaluator(powertrain, tmap, sinks, state=state)
        total = sum(c.msgcount for c, _, _ in used.values())
        if progress is None:
            progress = sys.stderr.isatty()
        bar = _progress(total, progress)
        start_ns = reader.start_time if total else None
        try:
            read = _stream(reader, used, tmap, ev, chunk_messages, bar)
        except BaseException:
            for sink in sinks:          # leave readable partial files behind, then re-raise
                try:
                    if hasattr(sink, 'close'):
                        sink.close()
                except Exception:  # noqa: BLE001 - the original error matters more
                    pass
            raise
        finally:
            if bar is not None:
                bar.close()
        expected = bag_io.expected_counts(reader, [c for c, _, _ in used.values()])
    if not ev.counts['speed_samples'] and expected > read:
        raise BagError(f'{bag}: damaged: no speed message could be read ({read} of the '
                       f'{expected} messages of the used topics read)')
    summary = ev.summary()
    if decim is not None and decim.seen:
        # drawn while the table and bag threads may still be writing their last chunks
        from nodes.common.plots import plot_evaluation
        files['plot'] = str(plot_evaluation(decim.series(), out_dir / 'evaluate.png',
                                            title=f'{bag.name}: {summary.get("vehicle")}'))
    for sink in sinks:
        if hasattr(sink, 'close'):
            files.update(sink.close())
    lost = max(0, expected - read)
    if ev.loss.salvaged:
        notes.append(ev.loss.salvaged)
    if ev.loss.error is not None or lost:
        why = f': {ev.loss.error}' if ev.loss.error is not None else ''
        if ev.loss.skipped:
            why += f' ({ev.loss.skipped} zstd frames do not decompress)'
        notes.append(f'{lost} of the {expected} messages of the used topics could not be '
                     f'read (damaged bag){why}')
    rejected = {s: a.rejected for s, a in sorted(ev.aligners.items()) if a.rejected}
    if ev.counts['undecodable']:
        notes.append(f'{ev.counts["undecodable"]} messages could not be deserialised '
                     '(damaged bag): skipped')
    for s, k in rejected.items():
        notes.append(f'{s}: {k} samples rejected (must be {describe(s)}): last good value held')
    gaps = ev.gaps.report()
    if gaps['lost']:
        notes.append(describe_gaps(gaps['lost'], gaps['gaps'], gaps['interpolated_s']))
    report = dict(bag=str(bag), messages_read=read, messages_lost=lost, notes=notes,
                  missing_topics=missing,
                  start_time=None if start_ns is None else start_ns * 1e-9,
                  rejected_inputs=rejected, **ev.counts, samples_missing=gaps['lost'],
                  speed_gaps=gaps['gaps'], interpolated_s=gaps['interpolated_s'])
    if ev.reference:
        report['measured_reference'] = ev.reference
    return EvalResult(summary, report, files,
                      keeper.outputs() if keeper is not None else None)


def evaluate_file(bag, config, overrides=(), topics=None, **kwargs):
    """``vehicle-energy evaluate``: a bag and a vehicle config in, an :class:`EvalResult` out.

    ``config`` a vehicle YAML file or bundled name, ``overrides`` ``key=value`` strings
    (``node.*`` ones set the input alignment), ``topics`` a topic-map file (None: the node's
    names); ``kwargs`` go to :func:`evaluate_bag`.
    """
    from energy_models import build_powertrain
    from nodes.common.config import load_config, node_parameters
    vehicle = [o for o in overrides if not o.strip().startswith('node.')]
    pt = build_powertrain(load_config(config, vehicle))
    return evaluate_bag(bag, pt, bag_topics.load_topic_map(topics),
                        node_params=node_parameters(config, overrides), **kwargs)


def _stream(reader, used, tmap, ev, chunk_messages, bar):
    """Read the used connections in chunks, decode, align and integrate; returns the count."""
    buffers = {cid: ([], []) for cid in used}
    conns = [c for c, _, _ in used.values()]
    n = 0
    pending = 0
    t_last = None
    ev.loss = bag_io.ReadLoss()
    if conns:
        for conn, t, raw in bag_io.iter_messages(reader, conns, reader.paths[0], ev.loss):
            if pending >= chunk_messages and t != t_last:
                _flush(reader, used, tmap, ev, buffers)
                if bar is not None:
                    bar.update(pending)
                n += pending
                pending = 0
            b = buffers[conn.id]
            b[0].append(t)
            b[1].append(raw)
            pending += 1
            t_last = t
    _flush(reader, used, tmap, ev, buffers, final=True)
    if bar is not None:
        bar.update(pending)
    return n + pending


def _flush(reader, used, tmap, ev, buffers, final=False):
    for cid, (ts, raws) in buffers.items():
        if not ts:
            continue
        conn, entry, decoder = used[cid]
        bag_ns = np.array(ts, dtype=np.int64)
        header_ns, fields = bag_topics.extract(conn.msgtype, raws, reader.deserialize)
        ev.counts['undecodable'] += fields.pop('undecodable', 0)
        ts.clear()
        raws.clear()
        mode = entry.stamp or tmap.stamp
        use_header = header_ns is not None and (
            mode == 'header' or (mode == 'auto' and entry.signal == 'speed_mps'))
        if use_header and (header_ns == 0).any():      # zero stamp: the node uses its clock
            header_ns = np.where(header_ns == 0, bag_ns, header_ns)
        if decoder is not None:
            t_ns = header_ns if use_header else bag_ns
            for topic, (tt, vv) in decoder.decode(t_ns, fields['frames']).items():
                sub = tmap.entry(topic) or _DEFAULT_MAP.entry(topic)
                if sub is None or sub.signal not in bag_topics.INPUT_SIGNALS:
                    continue
                vv = vv * sub.scale + sub.offset
                if sub.signal == 'speed_mps':
                    ts_ = clock_seconds(tt)
                    ev.feed('speed_mps', ts_, vv, t_ns=tt, now_s=ts_)
                else:
                    ev.feed(sub.signal, clock_seconds(tt), vv)
            continue
        if entry.signal == 'speed_mps':
            now_s = clock_seconds(bag_ns)
            if use_header:
                ev.feed('speed_mps', header_seconds(header_ns),
                        fields['value'] * entry.scale + entry.offset, t_ns=header_ns,
                        now_s=now_s if mode == 'auto' else header_seconds(header_ns))
            else:
                ev.feed('speed_mps', now_s, fields['value'] * entry.scale + entry.offset,
                        t_ns=bag_ns, now_s=now_s)
            continue
        t_s = header_seconds(header_ns) if use_header else clock_seconds(bag_ns)
        if entry.signal == 'battery_reference':
            for name, vals in fields.items():
                ev.feed(name, t_s, vals)
            continue
        ev.feed(entry.signal, t_s, fields['value'] * entry.scale + entry.offset)
    ev.process(final=final)
