"""What the specifications can tell: error left when no vehicle of the same group is known.

The spec-sheet model's error on the EPA list is a floor of test-retest scatter
(:mod:`nodes.validation.floor`) plus what the inputs do not determine. This module measures
the second part from the other side: how far any correction *learned from the inputs* of
other vehicles can lower the error when the vehicles it learns from share no group with the
one it corrects. A group is a vehicle's engine family (:func:`nodes.validation.family.
family_key`), its model (make and the first word of the model name) or its make
(:func:`group_keys`).

- :func:`nearest`, :func:`neighbour_error`: copy to each held-out vehicle the mean error of
  its k nearest training vehicles in the standardised input columns, neighbours of its own
  group left out (with no group left out this is :func:`nodes.validation.report.
  neighbour_bound`);
- :func:`leave_group_out_linear`: the best linear correction of the error on the columns,
  fitted on the vehicles of every other group, applied to each group's vehicles;
- :func:`sibling_factor_errors`: the engine-family efficiency factor (W10) fitted on the
  measured tests of training siblings, siblings of the vehicle's own model left out, i.e.
  what measured tests of *other* vehicles with the same engine tell.

If a correction that may not see the vehicle's own group cannot lower the error, the
residual is a property of the group (engine calibration, the maker's test choices) that the
inputs do not carry, and no spec-sheet model of those inputs can remove it. All functions
are pure on arrays; errors are relative (predicted / measured − 1 of fuel economy).
"""
import numpy as np

from nodes.validation import family


def model_key(row):
    """A row's model group: make and the first word of the model name, upper case."""
    words = (row.get('model') or '').upper().split()
    return (row.get('make', '').strip().upper(), words[0] if words else '')


def group_keys(rows, table, level):
    """Group key of each row at ``level`` ``'family'``, ``'model'`` or ``'make'``.

    ``table``: the engine spec table (its line is the family where the row joins one; else
    make, displacement and cylinders, :func:`nodes.validation.family.family_key`).
    """
    if level == 'family':
        return [family.family_key(r, table) for r in rows]
    if level == 'model':
        return [model_key(r) for r in rows]
    if level == 'make':
        return [r.get('make', '').strip().upper() for r in rows]
    raise ValueError(f'level {level!r}: allowed family, model, make')


def _codes(groups):
    """Integer code per group key (equal keys, equal codes)."""
    index = {}
    return np.array([index.setdefault(g, len(index)) for g in groups])


def nearest(x, train, groups=None, k=1):
    """The k nearest training vehicles of each scored one, its own group excluded.

    ``x``: (n, m) standardised input columns; ``train``: (n,) bool, the vehicles that may be
    neighbours (the others are scored); ``groups``: a key per vehicle (None: none excluded).
    Returns (scored indices, (scored, k) indices of the neighbours in ``x``, (scored,) bool:
    k admissible neighbours found).
    """
    x, train = np.asarray(x, float), np.asarray(train, bool)
    ti, hi = np.flatnonzero(train), np.flatnonzero(~train)
    if not len(hi):
        raise ValueError('no vehicle to score (every row is training)')
    d2 = ((x[hi, None, :] - x[None, ti, :]) ** 2).sum(-1)
    if groups is not None:
        code = _codes(groups)
        d2[code[hi][:, None] == code[ti][None, :]] = np.inf
    order = np.argsort(d2, axis=1, kind='stable')[:, :k]
    enough = (np.isfinite(np.take_along_axis(d2, order, axis=1)).all(axis=1)
              & (order.shape[1] == k))
    return hi, ti[order], enough


def neighbour_error(x, err, train, groups=None, k=1):
    """Held-out mean |error| after copying the mean error of the k nearest training vehicles.

    ``x``, ``train``, ``groups``, ``k``: as :func:`nearest`; ``err``: (n, c) errors per
    cycle. Returns (before, after, scored): mean |err| of the scored vehicles, the same
    after the correction, and how many were scored (a vehicle with fewer than k admissible
    neighbours keeps its error).
    """
    err = np.asarray(err, float)
    hi, nn, enough = nearest(x, train, groups, k)
    corr = np.where(enough[:, None], err[nn].mean(axis=1), 0.0)
    return (float(np.abs(err[hi]).mean()), float(np.abs(err[hi] - corr).mean()),
            int(len(hi)))


def leave_group_out_linear(x, err, groups, ridge=0.0):
    """Mean |error| before and after a linear correction fitted without the vehicle's group.

    For each group, least squares of each cycle's error on the columns ``x`` plus a constant
    over the vehicles of all other groups, applied to the group's own vehicles; ``ridge`` > 0
    adds the penalty ridge × |b|² on the column coefficients (not the constant). Returns
    (before, after) over all vehicles and cycles.
    """
    x, err = np.asarray(x, float), np.asarray(err, float)
    a = np.column_stack([np.ones(len(x)), x])
    penalty = ridge * np.diag([0.0] + [1.0] * x.shape[1])
    code = _codes(groups)
    pred = np.zeros_like(err)
    for g in np.unique(code):
        own = code == g
        if own.all():
            continue                       # one group: nothing to learn from
        if ridge > 0:
            b = np.linalg.solve(a[~own].T @ a[~own] + penalty, a[~own].T @ err[~own])
        else:
            b = np.linalg.lstsq(a[~own], err[~own], rcond=None)[0]
        pred[own] = a[own] @ b
    return float(np.abs(err).mean()), float(np.abs(err - pred).mean())


def sibling_factor_errors(err, train, families, models):
    """Errors after the family factor (W10) of training siblings of *other* models.

    ``err``: (n, c) errors; ``train``: (n,) bool; ``families``, ``models``: a key per
    vehicle. For each scored (non-training) vehicle the siblings are the training vehicles of
    its family and another model; f from their tests as
    :func:`nodes.validation.family.fit_efficiency_factor` (fuel per distance ∝ 1/(1 + e)),
    the vehicle's corrected error (1 + e) f − 1. Returns (indices of the scored vehicles
    that have such siblings, their errors before, after).
    """
    err, train = np.asarray(err, float), np.asarray(train, bool)
    fam, mod = _codes(families), _codes(models)
    idx, after = [], []
    for i in np.flatnonzero(~train):
        sib = train & (fam == fam[i]) & (mod != mod[i])
        if not sib.any():
            continue
        q = 1.0 / (1.0 + err[sib])             # predicted / measured fuel per distance
        f = family.fit_efficiency_factor(q.ravel(), np.ones(q.size))
        idx.append(i)
        after.append((1.0 + err[i]) * f - 1.0)
    idx = np.array(idx, dtype=int)
    return idx, err[idx], np.array(after).reshape(len(idx), err.shape[1])
