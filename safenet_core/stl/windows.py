"""Vectorised kernels behind the temporal operators, all O(N·T), on time-major arrays.

Arrays have shape (T, N): time on axis 0, the N traces of a batch on axis 1, so that every
numpy call works on whole rows of N values. The kernels work for any totally ordered dtype with
``np.minimum``/``np.maximum`` as meet and join, so one implementation serves robustness (float,
identities ±inf) and Boolean satisfaction (bool, identities True/False):

- :func:`window_reduce`: ``out[t] = reduce(x[t+lo : t+hi+1])`` with the window cut at the end of
  ``x`` and the identity for an empty window; van Herk/Gil-Werman blocks make it O(N·T) whatever
  the window length.
- :func:`until_unbounded`: ``u(t) = max(ψ(t), min(φ(t), u(t+1)))`` without a loop over steps:
  each step is a clamp ``v ↦ clamp(v, ψ(t), max(φ(t), ψ(t)))``, clamps compose into clamps, and a
  work-efficient parallel scan composes them in O(N·T) work and O(log T) numpy calls.
- :func:`until_at`: the same at a single step, from running minima of φ.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["naive_window_reduce", "shift", "until_at", "until_unbounded", "window_reduce"]

Array = np.ndarray[Any, Any]
_DIRECT_MAX_WIDTH = 4  # up to this width, shifted elementwise reduction beats van Herk


def shift(x: Array, k: int, fill: Any, length: int | None = None) -> Array:
    """``out[t] = x[t+k]``, and ``fill`` where ``t+k`` is past the end of ``x``.

    Args:
        x: Values, shape (L, N).
        k: Offset, ``>= 0``.
        fill: Value past the end.
        length: Rows of the output (default L).
    """
    m = x.shape[0] if length is None else length
    out = np.full((m, *x.shape[1:]), fill, dtype=x.dtype)
    rows = min(m, x.shape[0] - k)
    if rows > 0:
        out[:rows] = x[k : k + rows]
    return out


def window_reduce(
    x: Array, lo: int, hi: int | None, *, use_max: bool, identity: Any, length: int | None = None
) -> Array:
    """Reduce over the forward window ``[t+lo, t+hi]`` of every step, cut at the end of ``x``.

    Args:
        x: Values, shape (L, N).
        lo: First offset of the window, ``>= 0``.
        hi: Last offset, ``>= lo``, or ``None`` for the rest of ``x``.
        use_max: Reduce with maximum (F) instead of minimum (G).
        identity: The result for an empty window (``-inf``/False for max, ``+inf``/True for min).
        length: Rows of the output (default L); rows whose window starts past the end of ``x``
            get the identity.
    """
    ufunc = np.maximum if use_max else np.minimum
    t = x.shape[0]
    m = t if length is None else length
    if lo > t - 1:
        return np.full((m, *x.shape[1:]), identity, dtype=x.dtype)
    if hi is None or hi >= t - 1:
        # The window reaches the end of x for every step: a suffix reduction.
        suffix = ufunc.accumulate(x[::-1], axis=0)[::-1]
        return shift(suffix, lo, identity, m)
    w = hi - lo + 1
    if w <= _DIRECT_MAX_WIDTH:
        out = shift(x, lo, identity, m)
        for k in range(lo + 1, hi + 1):
            ufunc(out, shift(x, k, identity, m), out=out)
        return out
    # van Herk / Gil-Werman: split y = x[lo:] (padded with the identity) into blocks of w;
    # a window of length w spans the suffix of one block and the prefix of the next.
    blocks = -(-(m + w - 1) // w)
    rest = x.shape[1:]
    y = np.full((blocks * w, *rest), identity, dtype=x.dtype)
    n_real = min(t - lo, blocks * w)
    y[:n_real] = x[lo : lo + n_real]
    yb = y.reshape(blocks, w, *rest)
    prefix = ufunc.accumulate(yb, axis=1).reshape(blocks * w, *rest)
    suffix = ufunc.accumulate(yb[:, ::-1], axis=1)[:, ::-1].reshape(blocks * w, *rest)
    return ufunc(suffix[:m], prefix[w - 1 : w - 1 + m])


def naive_window_reduce(x: Array, lo: int, hi: int | None, *, use_max: bool, identity: Any) -> Array:
    """Reference implementation of :func:`window_reduce`, one window at a time (for tests)."""
    t = x.shape[0]
    out = np.full(x.shape, identity, dtype=x.dtype)
    for s in range(t):
        a = s + lo
        b = t - 1 if hi is None else min(s + hi, t - 1)
        if a <= b:
            seg = x[a : b + 1]
            out[s] = seg.max(axis=0) if use_max else seg.min(axis=0)
    return out


def _clamp(v: Array, lo: Array, hi: Array) -> Array:
    return np.minimum(np.maximum(v, lo), hi)


def _suffix_compose(p: Array, q: Array) -> tuple[Array, Array]:
    """Compose clamps ``f_t = clamp(·, p_t, q_t)`` (p ≤ q) into suffixes ``f_t ∘ … ∘ f_{T-1}``."""
    t = p.shape[0]
    if t == 1:
        return p, q
    m = t // 2
    pe, qe = p[0 : 2 * m : 2], q[0 : 2 * m : 2]  # outer clamp of each pair
    po, qo = p[1 : 2 * m : 2], q[1 : 2 * m : 2]  # inner clamp of each pair
    pc, qc = _clamp(po, pe, qe), _clamp(qo, pe, qe)
    if t % 2:
        pc = np.concatenate((pc, p[-1:]), axis=0)
        qc = np.concatenate((qc, q[-1:]), axis=0)
    sp, sq = _suffix_compose(pc, qc)
    out_p = np.empty_like(p)
    out_q = np.empty_like(q)
    out_p[0 : 2 * m : 2] = sp[:m]
    out_q[0 : 2 * m : 2] = sq[:m]
    out_p[-1], out_q[-1] = p[-1], q[-1]
    # An odd step 2k+1 is its own clamp composed with the suffix of the pairs after it.
    k = m if t % 2 else m - 1
    out_p[1 : 2 * k : 2] = _clamp(sp[1 : k + 1], po[:k], qo[:k])
    out_q[1 : 2 * k : 2] = _clamp(sq[1 : k + 1], po[:k], qo[:k])
    return out_p, out_q


_DENSE_MAX_STEPS = 64  # below this, a (T, T, N) evaluation costs fewer numpy calls than the scan
_DENSE_MAX_CELLS = 1 << 16


def _next_index(mask: Array) -> Array:
    """For every step t, the first step >= t where ``mask`` is true, or T if none."""
    t = mask.shape[0]
    steps = np.arange(t).reshape(t, *([1] * (mask.ndim - 1)))
    idx = np.where(mask, steps, t)
    return np.minimum.accumulate(idx[::-1], axis=0)[::-1]


def until_unbounded(phi: Array, psi: Array) -> Array:
    """``(φ U ψ)(t) = max over t' ≥ t of min(ψ(t'), min of φ over [t, t'))``, for every t.

    Equivalent to the backward recursion ``u(t) = max(ψ(t), min(φ(t), u(t+1)))`` with
    ``u(T)`` the bottom element, evaluated without a loop over steps:

    - Boolean: true iff there is a ψ step at or after t and the first one comes no later than
      the first step where φ fails (two reverse running minima of step indices).
    - Robustness: a parallel scan of clamps; tiny inputs (T <= 64 and N·T² <= 65,536) use one
      dense (T, T, N) evaluation instead, which is the same function with fewer numpy calls.
    """
    t = phi.shape[0]
    if t <= 1:
        return psi.copy()
    if phi.dtype == np.bool_:
        goal = _next_index(psi)
        return (goal < t) & (goal <= _next_index(~phi))
    if t <= _DENSE_MAX_STEPS and phi.size * t <= _DENSE_MAX_CELLS:
        return _until_dense(phi, psi)
    sp, _ = _suffix_compose(psi, np.maximum(phi, psi))
    # Applying the composed clamp to the bottom element returns its lower bound.
    return sp


def _until_dense(phi: Array, psi: Array) -> Array:
    t = phi.shape[0]
    rest = phi.shape[1:]
    upper = np.triu(np.ones((t, t), dtype=bool)).reshape(t, t, *([1] * len(rest)))  # k >= s
    # held[s, k] = min of φ over [s, k), from a running minimum of φ(s..) shifted by one.
    from_s = np.where(upper, phi[None], np.inf)
    shifted = np.concatenate((np.full((t, 1, *rest), np.inf), from_s[:, :-1]), axis=1)
    held = np.minimum.accumulate(shifted, axis=1)
    cand = np.where(upper, np.minimum(held, psi[None]), -np.inf)  # only t' >= t
    return cand.max(axis=1)


def until_at(phi: Array, psi: Array, lo: int, hi: int | None, *, top: Any, bottom: Any) -> Array:
    """``φ U[lo,hi] ψ`` at step 0 of ``phi``/``psi`` (shape (L, N)), cut at their end; shape (N,).

    ``max over t' in [lo, hi] of min(ψ(t'), min φ[0, t'))`` with the running minimum of φ.
    """
    t = psi.shape[0]
    last = t - 1 if hi is None else min(hi, t - 1)
    if lo > last:
        return np.full(psi.shape[1:], bottom, dtype=psi.dtype)
    held = np.empty((last + 1, *psi.shape[1:]), dtype=psi.dtype)
    held[0] = top
    if last > 0:
        np.minimum.accumulate(phi[:last], axis=0, out=held[1:])
    return np.minimum(psi[lo : last + 1], held[lo:]).max(axis=0)
