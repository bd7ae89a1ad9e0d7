"""Plots of simulation / evaluation outputs (matplotlib, Agg backend, PNG files)."""
from pathlib import Path

import numpy as np

from nodes.common.outputs import save_figure


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


# fixed margins [inch] of the stacked panels (what tight_layout finds for these figures):
# y tick labels and label on the left, the x label below, the title above
MARGINS_IN = dict(left=0.75, right=0.16, bottom=0.5, top=0.32, gap=0.3)
PNG_COMPRESS_LEVEL = 3       # zlib level of the PNG: half the time of 6, the same pixels
DPI = 110


def _figure(n, legend_in=0.0):
    """``n`` stacked panels sharing x, 10 in wide, placed by :func:`_margins`.

    ``legend_in`` [inch] widens the figure by a column right of the panels for legends that
    must not cover the data. A bare ``Figure`` on an Agg canvas: no pyplot (no figure
    manager, nothing global to close, and ``matplotlib.pyplot`` is not imported).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(10 + legend_in, 2.3 * n), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1, sharex=True)
    _margins(fig, legend_in)
    return fig, axes


def _line(ax, x, y, *args, **kwargs):
    """``ax.plot`` of ``(x, y)`` reduced to the panel's pixel columns (:func:`minmax_columns`)."""
    fig = ax.figure
    columns = max(1, int(np.ceil(ax.get_position().width * fig.get_size_inches()[0] * DPI)))
    return ax.plot(*minmax_columns(x, y, columns), *args, **kwargs)


def _margins(fig, legend_in=0.0):
    """Place the panels with :data:`MARGINS_IN` (no layout pass: the figure renders once)."""
    w, h = fig.get_size_inches()
    m = MARGINS_IN
    n = len(fig.axes)
    height = (h - m['bottom'] - m['top'] - (n - 1) * m['gap']) / n
    right = m['right'] + legend_in
    fig.subplots_adjust(left=m['left'] / w, right=1 - right / w, bottom=m['bottom'] / h,
                        top=1 - m['top'] / h, hspace=m['gap'] / height)


def _finish(fig, axes, path, title, outside=False):
    """Grid, legends (where a panel has labels), title; save the image at ``path``.

    ``outside``: each legend goes right of its panel (the column :func:`_figure` reserved
    with ``legend_in``) instead of inside its upper right corner. The layout is fixed
    (:func:`_margins`) rather than ``tight_layout``, which measures every tick label by
    drawing the figure once more before ``savefig`` draws it.
    """
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            if outside:
                ax.legend(fontsize=7, loc='upper left', bbox_to_anchor=(1.01, 1.0),
                          borderaxespad=0.0, frameon=False)
            else:
                ax.legend(fontsize=7, loc='upper right')
    if title:
        axes[0].set_title(title)
    return save_figure(fig, Path(path), dpi=DPI, opaque_png=True,
                       pil_kwargs={'compress_level': PNG_COMPRESS_LEVEL})


def run_extremes(starts, y):
    """Indices of the first minimum and the first maximum of ``y`` in each run.

    Runs are consecutive slices of ``y`` beginning at the sorted indices ``starts``
    (``starts[0] == 0``); NaN is ignored (a run of NaNs has neither). O(n), no sort.
    """
    y = np.asarray(y, dtype=float)
    starts = np.asarray(starts, dtype=np.int64)
    if not len(y):
        return np.empty(0, np.int64)
    run = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(y)]))
    picks = []
    for reduce in (np.fmin, np.fmax):
        hit = np.flatnonzero(y == reduce.reduceat(y, starts)[run])
        first = np.r_[True, run[hit][1:] != run[hit][:-1]] if len(hit) else []
        picks.append(hit[first])
    return np.concatenate(picks)


def minmax_columns(x, y, columns):
    """``(x, y)`` reduced to at most four points per pixel column, keeping every peak.

    The x range is cut into ``columns`` equal bins; each bin with points keeps its first and
    last point and the first occurrence of its minimum and of its maximum of ``y`` (NaN
    ignored; a bin of NaNs keeps its NaNs there so the line still breaks), in time order
    (M4 aggregation). Drawn as a line, the result covers in every column the span the full
    series covers, and joins the neighbouring columns as it does. Series of at most
    ``4 * columns`` points are returned as they are.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(x)
    if n <= 4 * columns or not np.isfinite(x).all() or x[-1] <= x[0]:
        return x, y
    col = np.minimum(((x - x[0]) / (x[-1] - x[0]) * columns).astype(np.int64), columns - 1)
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    if np.any(np.diff(col[starts]) < 0):      # x not monotonic: leave it to Agg
        return x, y
    ends = np.r_[starts[1:], n]
    keep = np.unique(np.r_[starts, ends - 1, run_extremes(starts, y)])
    return x[keep], y[keep]


# line style of each energy kind in the power and cumulative panels (colour = the run)
KIND_STYLES = (('fuel_power_w', 'fuel', '-'), ('electric_power_w', 'electric', '--'),
               ('metabolic_power_w', 'metabolic', ':'))
LEGEND_IN = 2.3                  # the legend column right of the panels [inch]


def plot_runs(runs, path, title=''):
    """Plot one or more runs (list of (label, outputs dict)) into a PNG at ``path``.

    Panels: speed; wheel/fuel/battery/metabolic power; SoC (when present); cumulative energy
    [MJ]. A run keeps its colour in every panel (its name is in the legend of the speed
    panel); the energy kind is the line style (legend of the power panel: fuel solid,
    electric dashed, metabolic dotted). The legends stand right of the panels, off the data.
    Returns the path.
    """
    from matplotlib.lines import Line2D
    has_soc = any('soc' in out for _, out in runs)
    n = 4 if has_soc else 3
    fig, axes = _figure(n, LEGEND_IN)
    ax_v, ax_p, *rest = axes
    ax_e = rest[-1]
    kinds = []
    for k, (label, out) in enumerate(runs):
        t = out['t_s']
        colour = f'C{k % 10}'
        _line(ax_v, t, out['speed_mps'] * 3.6, color=colour, lw=0.8, label=label)
        for key, kind, style in KIND_STYLES:
            if key in out:
                kinds += [] if kind in kinds else [kind]
                _line(ax_p, t, out[key] / 1e3, style, color=colour, lw=0.7)
                _line(ax_e, t, np.cumsum(out[key] * out['dt_s']) / 1e6, style, color=colour,
                      lw=0.9)
        if has_soc and 'soc' in out:
            _line(rest[0], t, out['soc'], color=colour, lw=0.9)
    _line(ax_p, runs[0][1]['t_s'], runs[0][1]['wheel_power_w'] / 1e3, 'k', lw=0.4, alpha=0.5)
    styles = {kind: style for _, kind, style in KIND_STYLES}
    handles = [Line2D([], [], color='0.3', ls=styles[kind], lw=0.9, label=kind)
               for kind in kinds]
    handles.append(Line2D([], [], color='k', lw=0.4, alpha=0.5,
                          label=f'wheel ({runs[0][0]})' if len(runs) > 1 else 'wheel'))
    ax_p.legend(handles=handles, fontsize=7, loc='upper left', bbox_to_anchor=(1.01, 1.0),
                borderaxespad=0.0, frameon=False)
    ax_v.set_ylabel('speed [km/h]')
    ax_p.set_ylabel('power [kW]')
    ax_e.set_ylabel('cumulative [MJ]')
    ax_e.set_xlabel('time [s]')
    if has_soc:
        rest[0].set_ylabel('SoC [-]')
    # the power panel's lines carry no label: _finish leaves its legend of styles as it is
    return _finish(fig, axes, path, title, outside=True)


def plot_evaluation(series, path, title=''):
    """Plot a bag evaluation (``vehicle-energy evaluate``) into a PNG at ``path``.

    ``series`` is a (possibly decimated) dict of arrays: ``t_s``, ``speed_mps``, powers
    [W], ``soc`` / ``soc_measured`` / ``equivalence_factor`` / ``fatigue`` when present, and
    the cumulative energies already integrated over every interval (``fuel_energy_j``,
    ``battery_energy_j``, ``metabolic_energy_j``, ``wheel_energy_j``). Returns the path.
    """
    state_keys = [k for k in ('soc', 'soc_measured', 'equivalence_factor', 'fatigue')
                  if k in series and np.isfinite(series[k]).any()]
    n = 4 if state_keys else 3
    fig, axes = _figure(n)
    t = series['t_s'] - series['t_s'][0]
    _line(axes[0], t, series['speed_mps'] * 3.6, lw=0.8)
    axes[0].set_ylabel('speed [km/h]')
    for key in ('wheel_power_w', 'fuel_power_w', 'electric_power_w', 'metabolic_power_w'):
        if key in series:
            _line(axes[1], t, series[key] / 1e3, lw=0.6, label=key.replace('_power_w', ''))
    axes[1].set_ylabel('power [kW]')
    if state_keys:
        for key in state_keys:
            _line(axes[2], t, series[key], lw=0.9, label=key)
        axes[2].set_ylabel('SoC / ζ / fatigue [-]')
    for key in ('wheel_energy_j', 'fuel_energy_j', 'battery_energy_j', 'metabolic_energy_j'):
        if key in series:
            _line(axes[-1], t, series[key] / 1e6, lw=0.9, label=key.replace('_energy_j', ''))
    axes[-1].set_ylabel('cumulative [MJ]')
    axes[-1].set_xlabel('time since start [s]')
    return _finish(fig, axes, path, title)
