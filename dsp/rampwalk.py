"""The speed search's walk along speed ramps (:mod:`dsp.speedsearch`): each segment of the record
scores every candidate speed on its own, and a candidate's score is the best mean over the
segments along a ramp (log speed linear in time, up to +-RAMP_MAX over the record), read as shifts
of the segments' scores on the candidates' logarithmic grid (a relative step ``log_step`` per
cell). Walked for the candidates asked for (every RAMP_STRIDE-th first, then where the decision
lies), with an upper bound of the walk that spares most of it.
"""

from __future__ import annotations

from typing import Union

import numpy as np
from numpy.typing import NDArray

#: Speed ramps searched: log(end speed / start speed) within +-RAMP_MAX.
RAMP_MAX = 0.10
#: The stride of the first walk (every RAMP_STRIDE-th candidate), and of the storage's phases.
RAMP_STRIDE = 8


def window_maxima(values: NDArray[np.float32], width: int) -> NDArray[np.float32]:
    """Along the last axis, the best of each ``width`` consecutive values (as many windows as fit):
    the best of pairs, of fours, ... (doubling), then of the two overlapping powers of two that
    cover each window. Exact (a maximum does not round)."""
    span, best = 1, values
    while 2 * span <= width:
        best = np.maximum(best[..., :-span], best[..., span:])
        span *= 2
    return np.maximum(best[..., :best.shape[-1] - (width - span)], best[..., width - span:])


def stride_maxima(scores: NDArray[np.float32]) -> NDArray[np.float32]:
    """Along the last axis, each candidate's best over the RAMP_STRIDE candidates from
    RAMP_STRIDE / 2 below it (the window of scipy's maximum_filter1d, -inf beyond the ends)."""
    m = RAMP_STRIDE
    padded = np.full(scores.shape[:-1] + (scores.shape[-1] + m - 1,), -np.inf, dtype=scores.dtype)
    padded[..., m // 2:m // 2 + scores.shape[-1]] = scores
    return window_maxima(padded, m)


#: The kinds of score walked along the ramps (:class:`Ramps`): the total, the reference shaft's share.
TOTAL, SHAFT = slice(0, 1), slice(1, 2)
#: How a walk reads its candidates (:meth:`Ramps._layout`): per long run of one stride phase (phase,
#: first stride, places in the candidates, whether summed in place there, window view of the
#: storage), and the candidates gathered.
_Layout = tuple[list[tuple[int, int, Union[slice, NDArray[np.int64]], bool, NDArray[np.float32]]], NDArray[np.int64]]


class Ramps:
    """The segments' scores summed along log-speed ramps (shifts of tau x ramp / ``log_step`` cells):
    per candidate asked for, the best ramp's mean score and that ramp, for each kind of score
    stacked in ``per_segment`` (kinds x segments x candidates; each kind takes its own best ramp),
    ``tau`` the segments' centre times as fractions of the record from its middle, ``log_step``
    the candidate grid's relative step. A shift beyond the candidate range reads -inf: that ramp
    does not count there. The sums are
    single precision: a score is a sum of a few hundred line strengths of 6 dB steps, and ramps
    of the same shifts add the same numbers in the same order (a tie stays a tie)."""

    #: Ramps compared at once (one gather of the shifted scores per block).
    BLOCK = 16
    #: Candidates of one stride phase in a row from which slices beat a gather.
    RUN = 64

    def __init__(self, per_segment: NDArray[np.float64], tau: NDArray[np.float64], log_step: float):
        kinds, segments, count = per_segment.shape
        step = 4 * log_step  # a segment at most one cell off the exact ramp
        ramps = np.arange(-RAMP_MAX, RAMP_MAX + step / 2, step) if segments > 1 else np.zeros(1)
        # the smallest |ramp| first: a later one must score better (by more than rounding) to be
        # taken, so that a tie keeps the steadier hypothesis
        self.ramps = np.array(sorted(ramps, key=abs))
        self.shifts = np.rint(self.ramps[:, None] * tau[None, :] / log_step).astype(np.int64)
        self.pad = int(np.abs(self.shifts).max())
        m = RAMP_STRIDE
        length = -(-(count + 2 * self.pad) // m) * m
        padded = np.full((kinds, segments, length), -np.inf, dtype=np.float32)
        padded[:, :, self.pad:self.pad + count] = per_segment
        # stored phase by phase (every RAMP_STRIDE-th cell together): the walk of every stride's
        # candidate then reads contiguous runs; and as they are, for the gathers of scattered ones
        self.phase = length // m
        self.flat = np.ascontiguousarray(padded.reshape(kinds, segments, self.phase, m).swapaxes(2, 3)).reshape(kinds, -1)
        self.natural = padded.reshape(kinds, -1)
        self.origin = np.arange(segments) * length
        self.segments, self.kinds = segments, kinds

    def _runs(self, at: NDArray[np.int64]) -> tuple[list[tuple[int, int, NDArray[np.int64]]], NDArray[np.int64]]:
        """How the candidates ``at`` are read: the long runs of one stride phase, each as (phase,
        first stride, positions in ``at``), and the positions of the others (gathered)."""
        m = RAMP_STRIDE
        order = np.lexsort((at // m, at % m))  # by phase, then stride
        phase, stride = at[order] % m, at[order] // m
        runs = np.split(np.arange(at.size), np.flatnonzero((np.diff(phase) != 0) | (np.diff(stride) != 1)) + 1)
        long = [(int(phase[r[0]]), int(stride[r[0]]), order[r]) for r in runs if r.size >= self.RUN]
        rest = [order[r] for r in runs if r.size < self.RUN]
        return long, np.concatenate(rest) if rest else np.zeros(0, dtype=np.int64)

    def _layout(self, at: NDArray[np.int64], which: slice) -> _Layout:
        """How :meth:`_sums` reads the candidates ``at`` for the kinds ``which``, the same for every
        block of ramps: per long run of one stride phase (:meth:`_runs`) its phase, first stride,
        places in ``at`` and whether they are contiguous there (then summed in place), and a window
        view of the phase-major storage (a row per start: no copy); and the candidates gathered."""
        long, rest = self._runs(at)
        flat = self.flat[which]
        prepared = []
        for p, first, where in long:
            size = where.size
            # a run's candidates sit at evenly spaced places of ``at`` (every one, or every stride's
            # phase of a stretch): summed in place where they are contiguous, else copied to a slice
            step = int(where[1] - where[0]) if size > 1 else 1
            even = step > 0 and where[-1] - where[0] == step * (size - 1) and bool(np.all(np.diff(where) == step))
            place = slice(int(where[0]), int(where[-1]) + 1, step) if even else where
            prepared.append((p, first, place, even and step == 1,
                             np.lib.stride_tricks.sliding_window_view(flat, size, axis=1)))
        return prepared, rest

    def _sums(self, at: NDArray[np.int64], layout: _Layout, shifts: NDArray[np.int64],
              which: slice) -> NDArray[np.float32]:
        """(kinds x ramps x at) the segments' scores of candidates ``at`` (read as ``layout`` says,
        :meth:`_layout`) summed along the ramps of ``shifts`` (ramps x segments), for the kinds
        ``which``. Long runs of one stride phase are contiguous in storage and summed slice by
        slice; the other candidates gathered."""
        m = RAMP_STRIDE
        e = self.pad + shifts
        natural = self.natural[which]
        kinds = natural.shape[0]
        out = np.empty((kinds, shifts.shape[0], at.size), dtype=np.float32)
        long, rest = layout
        for p, first, place, in_place, windows in long:
            start = self.origin + ((e + p) % m) * self.phase + (e + p) // m + first
            acc = out[:, :, place] if in_place else np.empty((kinds, shifts.shape[0], windows.shape[2]), dtype=np.float32)
            acc[...] = 0
            # each segment's slices of every ramp at once (rows of the window view), added in the
            # segments' order as slice by slice
            for s in range(start.shape[1]):
                acc += windows[:, start[:, s]]
            if not in_place:
                out[:, :, place] = acc
        if rest.size:
            pos = (self.origin[None, :] + e)[:, :, None] + at[rest][None, None, :]
            out[:, :, rest] = np.take(natural, pos, axis=1).sum(axis=2)
        return out

    def bound(self, at: NDArray[np.int64]) -> NDArray[np.float64]:
        """(kinds x at.size) an upper bound of :meth:`best`'s scores: the mean over the segments of
        each one's best score over the strides that the shifts of its ramps touch (the sum of
        maxima is at least the maximum of the sums)."""
        m = RAMP_STRIDE
        length = self.natural.shape[1] // self.segments
        # each stride's best (the storage is a whole number of strides), taken across the phases
        # (whole rows of the phase-major storage, not a reduction of eight per stride), and one
        # stride of -inf beyond: the best over the strides that a window of shifts touches bounds
        # the window's
        blocks = self.flat.reshape(self.kinds, self.segments, m, length // m).max(axis=2)
        blocks = np.concatenate([blocks, np.full((self.kinds, self.segments, 1), -np.inf, np.float32)], axis=2)
        out = np.zeros((self.kinds, at.size))
        for s in range(self.segments):
            lo, hi = int(self.shifts[:, s].min()), int(self.shifts[:, s].max())
            # candidate a reads cells a + pad + lo .. a + pad + hi: at most (hi - lo) // m + 2 strides
            width = (hi - lo) // m + 2
            top = window_maxima(blocks[:, s], width)
            out += top[:, (at + self.pad + lo) // m]
        return out / self.segments

    def best(self, at: NDArray[np.int64], which: slice = slice(None)) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(kinds x at.size) best mean scores of the kinds ``which`` (NaN where no ramp stays in
        range), and the first of them's best ramp (at.size). A kind's walk does not depend on the
        others walked beside it."""
        kinds = len(range(self.kinds)[which])
        best = np.full((kinds, at.size), -np.inf)
        best_ramp = np.zeros(at.size)
        if not at.size:  # nothing asked for (no stride to walk): no block of ramps to read
            return np.full((kinds, 0), np.nan), best_ramp
        layout = self._layout(at, which)
        for b in range(0, self.ramps.size, self.BLOCK):
            shifts, ramps = self.shifts[b:b + self.BLOCK], self.ramps[b:b + self.BLOCK]
            # (kinds, ramps, at): the sum over the segments per ramp
            sums = self._sums(at, layout, shifts, which)
            block_top = sums.max(axis=1)
            top = block_top.astype(np.float64) / self.segments
            better = top > best + 1e-12
            # the first (smallest |ramp|) of the block with its best sum, for the candidates it
            # improves only (after the first block a few: an argmax down the ramps is slow)
            np.copyto(best, top, where=better)
            gained = np.flatnonzero(better[0])
            best_ramp[gained] = ramps[np.argmax(sums[0][:, gained], axis=0)]
        return np.where(np.isfinite(best), best, np.nan), best_ramp
