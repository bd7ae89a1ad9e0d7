"""The online step on vectors allocated once per estimator (the compiled path's glue).

:meth:`energy_models.OnlineEstimator.step` closes one interval per sample. When the
powertrain's kernels are compiled (:mod:`energy_models.jit`) and the sample carries no
measured signal, one compiled call per sample (the kernel module's ``*_online``) takes the
two samples as floats and does the whole interval on the vectors of a :class:`StepVectors`:

- the interval (Δt, midpoint speed and slope, acceleration: the arithmetic of
  :func:`energy_models.profile.one_interval`) into the kernel's interval vector, whose last
  slot also carries the gear or SoC from one interval to the next;
- the powertrain kernel (its state vector, if it has one, updated in place);
- the published outputs into one float64 vector (the kernel's result itself, or gathered
  from it: the hybrids);
- the running totals added into a float64 vector
  (:func:`energy_models.interval_kernel.accumulate_totals`: the additions of
  :func:`energy_models.summary.accumulate_one`, in its order, so the totals are the same to
  the last bit).

The call itself goes to the kernel's ``*_packed`` wrapper when it has one: every array of
the call (interval, configuration and tables, result, state, outputs, totals) is a view into
one float64 and one int64 block (:func:`energy_models.interval_kernel.pack_arrays`), so the
compiled call unboxes two arrays instead of 9-23 (cold, about 0.7 µs each).

No Python object is built per sample but the outputs list behind an :class:`Outputs` view
(a read-only mapping name → float/bool/int in the chain's order). The powertrain state and
the totals dict are built from the vectors only when they are read
(:class:`energy_models.estimator.EstimatorState` attributes ``powertrain`` and ``totals``:
summary, snapshot, ``to_dict``), and loaded into them again when something else set them.

A powertrain takes part by four methods: ``_online_key()`` (None where its compiled kernel
does not cover the configuration now; else what its constant arguments were built from: the
vectors are rebuilt when it changes), ``_online_spec()`` (a :class:`StepSpec`),
``_online_load(vectors, state)`` (the carried values of ``state`` into the vectors; returns
the state the later ones derive from) and ``_online_state(vectors, base)`` (a state object
of the vectors' values).
"""
from collections.abc import Mapping

import numpy as np

from .interval_kernel import pack_arrays
from .jit import fast
from .summary import totals_plan


class Outputs(Mapping):
    """One interval's outputs: a read-only mapping name → value over a list (chain order).

    Behaves as the dict the element-wise chain returns (``==`` a dict of the same items,
    ``dict(outputs)``, ``keys``/``items``/``get``); values are Python floats, flags bools
    and codes ints. ``kinds``: (flag positions, code positions, the set of both) of a list
    that still holds them as floats, typed on the first read of one of them or of all (the
    node publishes the float outputs before anything reads a flag or a code).
    """

    __slots__ = ('_values', '_index', '_kinds')

    def __init__(self, values, index, kinds=None):
        self._values, self._index, self._kinds = values, index, kinds

    def _typed(self):
        """The values list, its flags and codes typed (once)."""
        vals, kinds = self._values, self._kinds
        if kinds is not None:
            for j in kinds[0]:
                vals[j] = vals[j] > 0.5
            for j in kinds[1]:
                vals[j] = int(vals[j])
            self._kinds = None
        return vals

    def __getitem__(self, name):
        i = self._index[name]
        kinds = self._kinds
        return (self._typed() if kinds is not None and i in kinds[2] else self._values)[i]

    def __iter__(self):
        return iter(self._index)

    def __len__(self):
        return len(self._index)

    def __contains__(self, name):
        return name in self._index

    def get(self, name, default=None):
        """The value of output ``name``, else ``default``."""
        i = self._index.get(name)
        if i is None:
            return default
        kinds = self._kinds
        return (self._typed() if kinds is not None and i in kinds[2] else self._values)[i]

    def __repr__(self):
        return f'Outputs({dict(self)!r})'


class StepSpec:
    """What a powertrain's online kernel needs: its vectors' sizes and the published layout.

    ``kernel``: the compiled ``*_online`` function; ``args``: its arguments between the
    interval vector and the result vector (configuration, tables); ``names``: the published
    outputs in order; ``flags``/``ints``: their positions published as bool/int;
    ``n_interval``, ``n_result``, ``n_state``: sizes of the interval, result and state
    vectors (``n_state`` 0: none); ``src``: for a kernel whose result is not the published
    vector, the positions of the outputs in it (see
    :func:`energy_models.interval_kernel.gather_outputs`), else None; ``key``: what the
    layout was built from (the vectors are rebuilt when the powertrain's key changes);
    ``state_cls``: the state class the kernel carries (other states take the generic path);
    ``packed``: the compiled ``*_packed`` wrapper of ``kernel`` (its arrays in two blocks,
    :func:`energy_models.interval_kernel.pack_arrays`) and ``layout`` the kinds of the
    arrays it slices (``PACKED_LAYOUT`` of the kernel module), or None: the arrays one by one.
    """

    __slots__ = ('kernel', 'args', 'names', 'flags', 'ints', 'n_interval', 'n_result',
                 'n_state', 'src', 'key', 'state_cls', 'packed', 'layout')

    def __init__(self, kernel, args, names, flags, ints, n_interval, n_result, n_state=0,
                 src=None, key=None, state_cls=None, packed=None, layout=None):
        self.kernel, self.args, self.names = kernel, tuple(args), tuple(names)
        self.packed, self.layout = packed, layout
        self.state_cls = state_cls
        self.flags, self.ints = tuple(flags), tuple(ints)
        self.n_interval, self.n_result, self.n_state = n_interval, n_result, n_state
        self.src, self.key = src, key


class StepVectors:
    """The preallocated vectors of one estimator's online step and their bookkeeping.

    ``held``: the powertrain state object the vectors hold (identity), ``state_dirty``:
    the vectors are ahead of the state object (a step ran since it was built); likewise
    ``totals_held`` and ``totals_dirty`` for the totals dict.
    """

    def __init__(self, spec, powertrain):
        self.spec = spec
        self.state_cls = spec.state_cls
        self._make_state = powertrain._online_state
        self.ivec = np.zeros(spec.n_interval)
        self.res = np.zeros(spec.n_result)
        self.st = np.zeros(max(spec.n_state, 1))
        n = len(spec.names)
        if spec.src is not None:
            self.src = np.ascontiguousarray(spec.src, dtype=np.int64)
            self.out = np.zeros(n)
            self.vectors = (self.res, self.src, self.out)
        else:
            self.out = self.res[:n]
            self.vectors = (self.res,)
        if spec.n_state:
            self.vectors = (self.st,) + self.vectors
        self.index = {name: i for i, name in enumerate(spec.names)}
        self.slots, self.counts, self.plan = totals_plan(spec.names)
        self.slot_of = {name: i for i, name in enumerate(self.slots)}
        self.tot = np.zeros(len(self.slots))
        self.present = np.zeros(len(self.slots))
        self.call_args = (self.ivec,) + spec.args + self.vectors + (
            self.plan, self.tot, self.present)
        self.call = spec.kernel     # the dispatcher, then its machine-code entry (jit.fast)
        if spec.packed is not None:
            self._pack(spec)
        self.flags, self.ints = spec.flags, spec.ints
        self.kinds = (spec.flags, spec.ints, frozenset(spec.flags + spec.ints)) \
            if spec.flags or spec.ints else None
        self.held = self.base = self.totals_held = None
        self.state_dirty = self.totals_dirty = False

    def _pack(self, spec):
        """The call on two blocks (``spec.packed``): the vectors become views into them.

        Left as it is (the arrays one by one) when the arrays are not of the wrapper's
        layout.
        """
        packed = pack_arrays(self.call_args)
        if packed is None or packed[2] != spec.layout:
            return
        f, n, _, views = packed
        self.ivec, self.tot, self.present = views[0], views[-2], views[-1]
        k = 1 + len(spec.args)
        vectors = views[k:k + len(self.vectors)]
        if spec.n_state:
            self.st, vectors = vectors[0], vectors[1:]
        self.res = vectors[0]
        if spec.src is not None:
            self.src, self.out = vectors[1], vectors[2]
        else:
            self.out = self.res[:len(spec.names)]
        self.vectors = tuple(views[k:k + len(self.vectors)])
        self.call_args, self.call = (f, n), spec.packed

    def run(self, t0, v0, a0, t1, v1, a1):
        """One interval (the samples as floats) on the vectors: its :class:`Outputs`."""
        call = self.call
        call(t0, v0, a0, t1, v1, a1, *self.call_args)
        if call is self.spec.kernel or call is self.spec.packed:   # the dispatcher has seen
            self.call = fast(call)                                 # these arguments' types
        self.state_dirty = self.totals_dirty = True
        return Outputs(self.out.tolist(), self.index, self.kinds)

    # -- the fields of an EstimatorState that holds these vectors (estimator._FromVectors)

    def read_powertrain(self, d):
        """The state's powertrain state (``d``: its instance dict), built when behind."""
        if self.state_dirty:
            d['_powertrain'] = self.state_object()
        return d['_powertrain']

    def read_totals(self, d):
        """The state's totals dict (``d``: its instance dict), brought up to date.

        The caller may change the dict: it is loaded again at the next step.
        """
        if self.totals_dirty:
            if d['_totals'] is None:
                d['_totals'] = {}
            self.totals_into(d['_totals'])
        self.totals_held = None
        return d['_totals']

    def forget(self, key):
        """The state's ``'_powertrain'`` or ``'_totals'`` was set: the vectors load it next."""
        if key == '_powertrain':
            self.state_dirty, self.held = False, None
        else:
            self.totals_dirty, self.totals_held = False, None

    def state_object(self):
        """The powertrain state the vectors hold, as a new state object (then held)."""
        obj = self._make_state(self, self.base)
        self.held, self.state_dirty = obj, False
        return obj

    # -- the totals

    def load_totals(self, tot):
        """Load the totals dict ``tot`` into the vectors; False for a value not a number."""
        vec, present = self.tot, self.present
        for i, name in enumerate(self.slots):
            x = tot.get(name)
            if x is None:
                vec[i], present[i] = 0.0, 0.0
            elif x.__class__ in (float, int):
                vec[i], present[i] = x, 1.0
            else:
                return False
        self.totals_held = tot
        return True

    def totals_into(self, tot):
        """The vectors' totals written into the dict ``tot`` (in place; counts as ints).

        Totals ``tot`` has keep their place; new ones follow in the order
        :func:`energy_models.summary.accumulate_one` would have added them.
        """
        vals = self.tot.tolist()
        for name, x, count, there in zip(self.slots, vals, self.counts, self.present.tolist()):
            if there:
                tot[name] = int(x) if count else x
        self.totals_dirty = False
        return tot

    def total(self, name, default=None):
        """A running total [J, s, m or a count] straight from the vectors (None: not there)."""
        i = self.slot_of.get(name)
        if i is None or not self.present[i]:
            return default
        x = self.tot[i]
        return int(x) if self.counts[i] else float(x)
