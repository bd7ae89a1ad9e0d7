"""Plots: the data drawn keeps every peak of the series; the figure is rendered once.

Independent check: the minimum and maximum of the full-resolution series in every pixel
column (or block of samples), computed here with a plain loop, against what is drawn/kept.
"""
import os

import numpy as np
import pytest

pytest.importorskip('matplotlib')

from nodes.common import plots  # noqa: E402


def spiky(n, seed=0):
    """A noisy series with isolated one-sample spikes (what stride decimation loses)."""
    rng = np.random.default_rng(seed)
    y = np.cumsum(rng.normal(0, 1, n))
    at = np.arange(40) * (n // 40) + rng.integers(0, n // 80, 40)     # far apart
    y[at] += rng.choice([-1, 1], 40) * 500
    gaps = rng.choice(n, 30, replace=False)
    y[gaps[~np.isin(gaps, at)]] = np.nan
    return y, at


def column_spans(x, y, columns):
    """{column: (min, max)} of the finite values, by a loop (equal-width bins of x)."""
    spans = {}
    for xi, yi in zip(x, y):
        c = min(int((xi - x[0]) / (x[-1] - x[0]) * columns), columns - 1)
        if np.isfinite(yi):
            lo, hi = spans.get(c, (np.inf, -np.inf))
            spans[c] = (min(lo, yi), max(hi, yi))
    return spans


def test_minmax_columns_keeps_the_span_of_every_pixel_column():
    n, columns = 50_000, 300
    x = np.linspace(0.0, 1369.0, n)
    y, _ = spiky(n)
    xs, ys = plots.minmax_columns(x, y, columns)
    assert len(xs) <= 4 * columns
    assert np.all(np.diff(xs) >= 0)
    idx = np.searchsorted(x, xs)
    np.testing.assert_array_equal(x[idx], xs)              # real samples, in order
    np.testing.assert_array_equal(y[idx], ys)
    assert column_spans(xs, ys, columns) == column_spans(x, y, columns)
    assert ys[0] == y[0] and ys[-1] == y[-1]
    short = np.arange(10.0)
    assert plots.minmax_columns(short, short, 300)[1] is not None
    np.testing.assert_array_equal(plots.minmax_columns(short, short, 300)[1], short)


def test_plot_evaluation_draws_every_peak_and_renders_once(tmp_path, monkeypatch):
    """The lines of the saved figure hold each column's extremes; one draw, no layout pass."""
    import matplotlib.figure
    draws = []
    original = matplotlib.figure.Figure.draw

    def draw(self, renderer):
        draws.append(1)
        return original(self, renderer)

    monkeypatch.setattr(matplotlib.figure.Figure, 'draw', draw)
    kept = []
    save = plots.save_figure

    def capture(fig, path, **kw):
        kept.append([[line.get_xydata().copy() for line in ax.lines] for ax in fig.axes])
        return save(fig, path, **kw)

    monkeypatch.setattr(plots, 'save_figure', capture)
    n = 40_000
    t = 1000.0 + np.arange(n) * 0.05
    p, _ = spiky(n, seed=1)
    series = dict(t_s=t, speed_mps=np.abs(np.sin(t / 60)) * 20, wheel_power_w=p * 100,
                  fuel_energy_j=np.cumsum(np.ones(n)))
    out = plots.plot_evaluation(series, tmp_path / 'e.png', title='spiky')
    assert out.stat().st_size > 0 and draws == [1]
    umask = os.umask(0o022)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask       # as any new file, not 0600
    (speed,), (power,), (energy,) = kept[0]
    columns = int(np.ceil((1 - (plots.MARGINS_IN['left'] + plots.MARGINS_IN['right']) / 10)
                          * 10 * plots.DPI))
    x = t - t[0]
    assert len(power) <= 4 * columns
    assert column_spans(power[:, 0], power[:, 1], columns) == \
        column_spans(x, series['wheel_power_w'] / 1e3, columns)
    assert np.nanmax(power[:, 1]) == np.nanmax(p) * 100 / 1e3
    assert energy[-1, 1] == series['fuel_energy_j'][-1] / 1e6


@pytest.mark.parametrize('expected', [None, 120_000])
def test_evaluation_decimator_keeps_block_extremes_and_stays_bounded(expected):
    """The streaming copy for the plot: bounded, and each block's min/max of every column kept.

    Without a size hint the stride grows by re-selecting the kept rows; with one it is fixed
    from the start (blocks of reshaped chunks). Compared with a stride-only copy (every k-th
    row), which loses spikes.
    """
    from nodes.bags.evaluate import _Decimator
    n = 120_000
    y, spikes = spiky(n, seed=2)
    cols = dict(t_s=np.arange(n) * 0.005, dt_s=np.full(n, 0.005), wheel_power_w=y,
                fuel_energy_j=np.arange(n, dtype=float))
    dec = _Decimator(expected, blocks=500, max_rows=6000)
    for a in range(0, n, 7001):                      # chunks not aligned with the blocks
        dec.add({k: v[a:a + 7001] for k, v in cols.items()})
    got = dec.series()
    assert len(got['t_s']) <= 6000 and dec.stride > 1
    if expected:
        assert dec.stride == 240
    idx = np.rint(got['t_s'] / 0.005).astype(int)
    assert np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(got['wheel_power_w'], y[idx])
    assert set(spikes) <= set(idx)                   # every isolated spike survives
    for b in range(0, n, dec.stride):
        block = y[b:b + dec.stride]
        inside = (idx >= b) & (idx < b + dec.stride)
        assert idx[inside][0] == b and idx[inside][-1] == min(n, b + dec.stride) - 1
        if np.isfinite(block).any():
            assert np.nanmax(got['wheel_power_w'][inside]) == np.nanmax(block)
            assert np.nanmin(got['wheel_power_w'][inside]) == np.nanmin(block)
    assert got['fuel_energy_j'][0] == 0 and got['fuel_energy_j'][-1] == n - 1
    stride_only = y[::dec.stride * 4]
    assert np.nanmax(stride_only) < np.nanmax(y)     # what the old copy did


def test_opaque_png_has_savefigs_pixels_in_rgb(tmp_path):
    """``save_figure(opaque_png=True)`` writes RGB with the pixels ``savefig`` renders (RGBA).

    A translucent figure keeps its alpha channel.
    """
    from PIL import Image
    from nodes.common.outputs import save_figure
    fig, axes = plots._figure(3)
    for k, ax in enumerate(axes):
        ax.plot(np.arange(50.0), np.sin(np.arange(50.0) / (k + 2)), label='x')
        ax.legend()
    fig.savefig(tmp_path / 'ref.png', dpi=plots.DPI)
    save_figure(fig, tmp_path / 'rgb.png', dpi=plots.DPI, opaque_png=True)
    ref, got = Image.open(tmp_path / 'ref.png'), Image.open(tmp_path / 'rgb.png')
    assert ref.mode == 'RGBA' and got.mode == 'RGB'
    np.testing.assert_array_equal(np.asarray(ref)[..., :3], np.asarray(got))
    fig.patch.set_alpha(0.5)
    save_figure(fig, tmp_path / 'alpha.png', dpi=plots.DPI, opaque_png=True)
    assert Image.open(tmp_path / 'alpha.png').mode == 'RGBA'


def test_plot_runs_keeps_a_run_in_one_colour_and_the_legends_off_the_data(tmp_path,
                                                                          monkeypatch):
    """A run has one colour in every panel, the kind the line style, legends off the panels.

    The energy kind: fuel solid, electric dashed; every legend lies right of its panel.
    Independent check: the colours, styles and window extents read back from the figure.
    """
    from matplotlib.colors import to_rgba
    figures = []
    save = plots.save_figure

    def capture(fig, path, **kw):
        fig.canvas.draw()
        figures.append(fig)
        return save(fig, path, **kw)

    monkeypatch.setattr(plots, 'save_figure', capture)
    t = np.arange(1.0, 101.0)
    v = np.abs(np.sin(t / 10)) * 15
    runs = [('car', dict(t_s=t, dt_s=np.ones(100), speed_mps=v, wheel_power_w=v * 900,
                         fuel_power_w=v * 3000)),
            ('ev', dict(t_s=t, dt_s=np.ones(100), speed_mps=v, wheel_power_w=v * 900,
                        electric_power_w=v * 1000, soc=np.linspace(0.9, 0.8, 100)))]
    plots.plot_runs(runs, tmp_path / 'r.png', title='two runs')
    fig, = figures
    ax_v, ax_p, ax_soc, ax_e = fig.axes
    colour = {line.get_label(): line.get_color() for line in ax_v.lines}
    assert set(colour) == {'car', 'ev'} and colour['car'] != colour['ev']
    for ax in (ax_p, ax_e):
        styles = {(line.get_color(), line.get_linestyle()) for line in ax.lines
                  if to_rgba(line.get_color()) != (0.0, 0.0, 0.0, 1.0)}   # not the wheel
        assert styles == {(colour['car'], '-'), (colour['ev'], '--')}
    assert [line.get_color() for line in ax_soc.lines] == [colour['ev']]
    assert [text.get_text() for text in ax_p.get_legend().get_texts()] == \
        ['fuel', 'electric', 'wheel (car)']
    renderer = fig.canvas.get_renderer()
    for ax in (ax_v, ax_p):
        legend = ax.get_legend().get_window_extent(renderer)
        assert legend.x0 >= ax.get_window_extent(renderer).x1
        assert legend.x1 <= fig.bbox.x1
    assert ax_soc.get_legend() is None and ax_e.get_legend() is None
