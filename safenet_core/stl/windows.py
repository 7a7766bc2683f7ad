"""Vectorised kernels behind the temporal operators, all O(N·T) over arrays of shape (N, T).

The kernels work for any totally ordered dtype with ``np.minimum``/``np.maximum`` as meet and
join, so one implementation serves robustness (float, identities ±inf) and Boolean satisfaction
(bool, identities True/False):

- :func:`window_reduce`: ``out[:, t] = reduce(x[:, t+lo : t+hi+1])`` with the window cut at the
  trace end and the identity for an empty window; van Herk/Gil-Werman blocks make it O(N·T)
  whatever the window length.
- :func:`until_unbounded`: ``u(t) = max(ψ(t), min(φ(t), u(t+1)))`` without a loop over steps:
  each step is a clamp ``v ↦ clamp(v, ψ(t), max(φ(t), ψ(t)))``, clamps compose into clamps, and a
  work-efficient parallel scan composes them in O(N·T) work and O(log T) numpy calls.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["naive_window_reduce", "shift", "until_unbounded", "window_reduce"]

Array = np.ndarray[Any, Any]
_DIRECT_MAX_WIDTH = 4  # up to this width, shifted elementwise reduction beats van Herk


def _full(n: int, t: int, fill: Any, dtype: Any) -> Array:
    return np.full((n, t), fill, dtype=dtype)


def shift(x: Array, k: int, fill: Any) -> Array:
    """``out[:, t] = x[:, t+k]``, and ``fill`` where ``t+k`` is past the end."""
    n, t = x.shape
    out = _full(n, t, fill, x.dtype)
    if k < t:
        out[:, : t - k] = x[:, k:]
    return out


def window_reduce(x: Array, lo: int, hi: int | None, *, use_max: bool, identity: Any) -> Array:
    """Reduce over the forward window ``[t+lo, t+hi]`` of every step, cut at the trace end.

    Args:
        x: Values, shape (N, T).
        lo: First offset of the window, ``>= 0``.
        hi: Last offset, ``>= lo``, or ``None`` for the rest of the trace.
        use_max: Reduce with maximum (F) instead of minimum (G).
        identity: The result for an empty window (``-inf``/False for max, ``+inf``/True for min).
    """
    ufunc = np.maximum if use_max else np.minimum
    n, t = x.shape
    if lo > t - 1 or t == 0:
        return _full(n, t, identity, x.dtype)
    if hi is None or hi >= t - 1:
        # The window reaches the end of the trace for every step: a suffix reduction.
        suffix = ufunc.accumulate(x[:, ::-1], axis=1)[:, ::-1]
        return shift(suffix, lo, identity)
    w = hi - lo + 1
    if w <= _DIRECT_MAX_WIDTH:
        out = shift(x, lo, identity)
        for k in range(lo + 1, hi + 1):
            ufunc(out, shift(x, k, identity), out=out)
        return out
    # van Herk / Gil-Werman: split y = x[:, lo:] (padded with the identity) into blocks of w;
    # a window of length w spans the suffix of one block and the prefix of the next.
    length = t + w - 1
    blocks = -(-length // w)
    y = _full(n, blocks * w, identity, x.dtype)
    y[:, : t - lo] = x[:, lo:]
    yb = y.reshape(n, blocks, w)
    prefix = ufunc.accumulate(yb, axis=2).reshape(n, blocks * w)
    suffix = ufunc.accumulate(yb[:, :, ::-1], axis=2)[:, :, ::-1].reshape(n, blocks * w)
    return ufunc(suffix[:, :t], prefix[:, w - 1 : w - 1 + t])


def naive_window_reduce(x: Array, lo: int, hi: int | None, *, use_max: bool, identity: Any) -> Array:
    """Reference implementation of :func:`window_reduce`, one window at a time (for tests)."""
    n, t = x.shape
    out = _full(n, t, identity, x.dtype)
    for s in range(t):
        a = s + lo
        b = t - 1 if hi is None else min(s + hi, t - 1)
        if a <= b:
            seg = x[:, a : b + 1]
            out[:, s] = seg.max(axis=1) if use_max else seg.min(axis=1)
    return out


def _clamp(v: Array, lo: Array, hi: Array) -> Array:
    return np.minimum(np.maximum(v, lo), hi)


def _suffix_compose(p: Array, q: Array) -> tuple[Array, Array]:
    """Compose clamps ``f_t = clamp(·, p_t, q_t)`` (p ≤ q) into suffixes ``f_t ∘ … ∘ f_{T-1}``."""
    t = p.shape[1]
    if t == 1:
        return p, q
    m = t // 2
    pe, qe = p[:, 0 : 2 * m : 2], q[:, 0 : 2 * m : 2]  # outer clamp of each pair
    po, qo = p[:, 1 : 2 * m : 2], q[:, 1 : 2 * m : 2]  # inner clamp of each pair
    pc, qc = _clamp(po, pe, qe), _clamp(qo, pe, qe)
    if t % 2:
        pc = np.concatenate((pc, p[:, -1:]), axis=1)
        qc = np.concatenate((qc, q[:, -1:]), axis=1)
    sp, sq = _suffix_compose(pc, qc)
    out_p = np.empty_like(p)
    out_q = np.empty_like(q)
    out_p[:, 0 : 2 * m : 2] = sp[:, :m]
    out_q[:, 0 : 2 * m : 2] = sq[:, :m]
    # An odd step 2k+1 is its own clamp composed with the suffix of the pairs after it.
    if t % 2:
        nxt_p, nxt_q = sp[:, 1 : m + 1], sq[:, 1 : m + 1]
        out_p[:, -1], out_q[:, -1] = p[:, -1], q[:, -1]
        out_p[:, 1 : 2 * m : 2] = _clamp(nxt_p, po, qo)
        out_q[:, 1 : 2 * m : 2] = _clamp(nxt_q, po, qo)
    else:
        out_p[:, 1 : 2 * m - 1 : 2] = _clamp(sp[:, 1:m], po[:, :-1], qo[:, :-1])
        out_q[:, 1 : 2 * m - 1 : 2] = _clamp(sq[:, 1:m], po[:, :-1], qo[:, :-1])
        out_p[:, -1], out_q[:, -1] = p[:, -1], q[:, -1]
    return out_p, out_q


_DENSE_MAX_STEPS = 64  # below this, an (N, T, T) evaluation costs fewer numpy calls than the scan
_DENSE_MAX_CELLS = 1 << 16


def _next_index(mask: Array) -> Array:
    """For every step t, the first step >= t where ``mask`` is true, or T if none."""
    t = mask.shape[1]
    idx = np.where(mask, np.arange(t), t)
    return np.minimum.accumulate(idx[:, ::-1], axis=1)[:, ::-1]


def until_unbounded(phi: Array, psi: Array) -> Array:
    """``(φ U ψ)(t) = max over t' ≥ t of min(ψ(t'), min of φ over [t, t'))``, for every t.

    Equivalent to the backward recursion ``u(t) = max(ψ(t), min(φ(t), u(t+1)))`` with
    ``u(T)`` the bottom element, evaluated without a loop over steps:

    - Boolean: true iff there is a ψ step at or after t and the first one comes no later than
      the first step where φ fails (two reverse running minima of step indices).
    - Robustness: a parallel scan of clamps; tiny inputs (T <= 64 and N·T² <= 65,536) use one
      dense (N, T, T) evaluation instead, which is the same function with fewer numpy calls.
    """
    n, t = phi.shape
    if t <= 1:
        return psi.copy()
    if phi.dtype == np.bool_:
        goal = _next_index(psi)
        return (goal < t) & (goal <= _next_index(~phi))
    if t <= _DENSE_MAX_STEPS and n * t * t <= _DENSE_MAX_CELLS:
        return _until_dense(phi, psi)
    p = psi
    q = np.maximum(phi, psi)
    sp, _ = _suffix_compose(p, q)
    # Applying the composed clamp to the bottom element returns its lower bound.
    return sp


def _until_dense(phi: Array, psi: Array) -> Array:
    n, t = phi.shape
    upper = np.triu(np.ones((t, t), dtype=bool))  # upper[s, k]: k >= s
    # held[:, s, k] = min of φ over [s, k), from a running minimum of φ(s..) shifted by one.
    from_s = np.where(upper, phi[:, None, :], np.inf)
    shifted = np.concatenate((np.full((n, t, 1), np.inf), from_s[:, :, :-1]), axis=2)
    held = np.minimum.accumulate(shifted, axis=2)
    cand = np.minimum(held, psi[:, None, :])
    cand[:, ~upper] = -np.inf  # only t' >= t
    return cand.max(axis=2)
