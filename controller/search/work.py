"""The DVMPC search's scratch arrays: built once per controller, carved per solve.

:func:`new_work` builds a :class:`SearchWork` (three flat buffers and the sizes it was
built for); :func:`carve` cuts it into the search's :class:`Work` arrays and the reach
rows (:class:`controller.search.bounds.Reach`), so a solve allocates nothing.
:func:`check_work_types` refuses, while numba compiles its caller, buffers of other
types.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba.core import types
from numba.core.errors import TypingError
from numba.extending import overload

from controller.search._stamp import search_files as _search_files
from controller.search.problem import SearchProblem
from plant_fmu.jit import jit as _jit
from plant_fmu.jit import jit_inline as _jit_inline
from plant_fmu.jit import stamp_with_physics

# before any function is compiled: the search's compiled code inlines and calls across
# its modules, so each is stamped with all of them (and the physics)
stamp_with_physics(__file__, *_search_files(__file__))

class Work(NamedTuple):
    """The search's scratch arrays (views of a :class:`SearchWork`'s buffers, shapes in
    :func:`carve`; used by :func:`_search`)."""

    cmdbuf: np.ndarray
    states: np.ndarray
    costs: np.ndarray
    rest: np.ndarray
    sterms: np.ndarray
    keys: np.ndarray
    lbs: np.ndarray
    tterms: np.ndarray
    scratch: np.ndarray
    base: np.ndarray
    live: np.ndarray
    order: np.ndarray
    pos: np.ndarray
    path: np.ndarray
    node: np.ndarray
    lagbuf: np.ndarray
    lagstate: np.ndarray
    rrow: np.ndarray
    tflags: np.ndarray
    best_seq: np.ndarray
    unc_seq: np.ndarray
    warm: np.ndarray
    warm_cost: np.ndarray
    warm_state: np.ndarray
    on_warm: np.ndarray
    sub_inf: np.ndarray


class SearchWork(NamedTuple):
    """The scratch arrays of the SDFS solves of one problem, built once by
    :func:`new_work` and reused by every solve (:func:`sdfs_solve_in`), so that a solve
    allocates nothing (``malloc``, and the page faults of a heap that ``free`` had
    trimmed, were a large and erratic part of a short solve): three flat buffers, which
    :func:`carve` cuts into the search's :class:`Work` and reach rows (:class:`Reach`)
    (three arrays also cross from Python to compiled code faster than thirty). A
    SearchWork serves one solve at a time.
    """

    f: np.ndarray  #: (n_f,) float64
    i: np.ndarray  #: (n_i,) int64
    b: np.ndarray  #: (n_b,) bool
    #: (6,) int64, what it was built for: commands sent (``SearchStart.past`` rows),
    #: N_m, modes, N_delta, n_open, n_close
    dims: np.ndarray



@_jit_inline
def _take1(buf: np.ndarray, o: int, a: int) -> tuple:
    return buf[o:o + a], o + a


@_jit_inline
def _take2(buf: np.ndarray, o: int, a: int, b: int) -> tuple:
    return buf[o:o + a * b].reshape((a, b)), o + a * b


@_jit_inline
def _take3(buf: np.ndarray, o: int, a: int, b: int, c: int) -> tuple:
    return buf[o:o + a * b * c].reshape((a, b, c)), o + a * b * c


@_jit_inline
def carve(problem: SearchProblem, h: int, f: np.ndarray, iv: np.ndarray,
           bv: np.ndarray) -> tuple:
    """The search's arrays, cut from the buffers ``f``, ``iv``, ``bv`` of a
    :class:`SearchWork` (views; shapes as below, M modes, nm = N_m, Np = N_m N_delta,
    h commands sent, L = max(n_open, n_close, 1)). Returns ``(work, ab, ylo, yhi, vlo,
    vhi, n_f, n_i, n_b)``: the :class:`Work`, the reach rows and how much of each buffer
    was used."""
    nm = problem.n_moves
    m = problem.modes.shape[0]
    np_ = nm * problem.n_delta
    lag = max(problem.n_open, problem.n_close, 1)
    o = 0
    cmdbuf, o = _take2(f, o, h + np_, 4)  # the commands sent, then the path's
    states, o = _take3(f, o, nm, m, 4)  # each child's state at the end of its block
    costs, o = _take2(f, o, nm, m)  # each child's partial cost (inf: cut)
    rest, o = _take2(f, o, nm + 1, np_ + 2)  # bound on samples j.. below depth d
    sterms, o = _take3(f, o, nm, m, np_ + 2)  # per-sample speed-profile bounds
    keys, o = _take2(f, o, nm, m)  # sort keys
    lbs, o = _take2(f, o, nm, m)  # speed-profile bounds computed for the sort (-1: none)
    tterms, o = _take1(f, o, np_ + 2)  # per-sample tube bounds of a child
    scratch, o = _take1(f, o, np_ + 2)
    base, o = _take1(f, o, m)  # each child's cost before its block
    node, o = _take1(f, o, 4)  # state at the start of the block being expanded
    lagbuf, o = _take3(f, o, m, lag, 4)  # valve flows during the delays
    lagstate, o = _take3(f, o, m, lag + 2, 5)  # states and terms during the delays
    tflags, o = _take2(f, o, max(problem.n_open, problem.n_close), 4)  # a tube's valves
    warm_cost, o = _take1(f, o, nm)
    warm_state, o = _take2(f, o, nm, 4)
    ab, o = _take3(f, o, nm + 1, np_, 4)  # reach rows (Reach)
    ylo, o = _take2(f, o, nm + 1, np_ + 1)
    yhi, o = _take2(f, o, nm + 1, np_ + 1)
    vlo, o = _take2(f, o, nm + 1, np_ + 1)
    vhi, o = _take2(f, o, nm + 1, np_ + 1)
    k = 0
    live, k = _take1(iv, k, m)  # children still predicted
    order, k = _take2(iv, k, nm, m)  # children by key
    pos, k = _take1(iv, k, nm)  # next child to visit at each depth
    path, k = _take1(iv, k, nm)  # the modes of the current path
    rrow, k = _take1(iv, k, nm + 1)  # which reach row bounds the node at each depth
    best_seq, k = _take1(iv, k, nm)
    unc_seq, k = _take1(iv, k, nm)
    warm, k = _take1(iv, k, nm)
    q = 0
    on_warm, q = _take1(bv, q, nm + 1)
    sub_inf, q = _take1(bv, q, nm + 1)
    work = Work(cmdbuf, states, costs, rest, sterms, keys, lbs, tterms, scratch, base, live,
                 order, pos, path, node, lagbuf, lagstate, rrow, tflags, best_seq, unc_seq,
                 warm, warm_cost, warm_state, on_warm, sub_inf)
    return work, ab, ylo, yhi, vlo, vhi, o, k, q


@_jit
def work_sizes(problem: SearchProblem, h: int) -> tuple:
    """How much of each buffer :func:`carve` uses: ``(n_f, n_i, n_b)``."""
    nm = problem.n_moves
    m = problem.modes.shape[0]
    np_ = nm * problem.n_delta
    lag = max(problem.n_open, problem.n_close, 1)
    n_f = ((h + np_) * 4 + nm * m * 4 + nm * m + (nm + 1) * (np_ + 2)
           + nm * m * (np_ + 2) + 2 * nm * m + 2 * (np_ + 2) + m + 4 + m * lag * 4
           + m * (lag + 2) * 5 + max(problem.n_open, problem.n_close) * 4 + nm + nm * 4
           + (nm + 1) * np_ * 4 + 4 * (nm + 1) * (np_ + 1))
    n_i = m + nm * m + 2 * nm + (nm + 1) + 3 * nm
    n_b = 2 * (nm + 1)
    return n_f, n_i, n_b


@_jit
def _work_dims(problem: SearchProblem, h: int) -> np.ndarray:
    """:attr:`SearchWork.dims` of ``problem`` with ``h`` commands sent."""
    dims = np.empty(6, dtype=np.int64)
    dims[0] = h
    dims[1] = problem.n_moves
    dims[2] = problem.modes.shape[0]
    dims[3] = problem.n_delta
    dims[4] = problem.n_open
    dims[5] = problem.n_close
    return dims


@_jit
def new_work(problem: SearchProblem, h: int) -> SearchWork:
    """The :class:`SearchWork` of ``problem``'s SDFS solves with ``h`` commands sent
    (``SearchStart.past`` rows)."""
    n_f, n_i, n_b = work_sizes(problem, h)
    work = SearchWork(np.zeros(n_f), np.zeros(n_i, dtype=np.int64), np.zeros(n_b, dtype=np.bool_),
                      _work_dims(problem, h))
    used = carve(problem, h, work.f, work.i, work.b)
    if used[6] != n_f or used[7] != n_i or used[8] != n_b:
        raise ValueError("new_work: the carved arrays do not match work_sizes")
    return work



def check_work_types(work: SearchWork) -> None:
    """Compiled away; refuses, while numba compiles its caller, a :class:`SearchWork`
    whose buffers are not float64, int64 and bool, or whose ``dims`` are not int64
    (built other than by :func:`new_work`): a float32 buffer would otherwise run the
    search in single precision and return a different optimum without a word."""


_CACHED: Any = {"cache": True}  # (numba's type stubs do not list it)


@overload(check_work_types, jit_options=_CACHED)
def _check_work_types_typed(work: Any) -> Any:
    want = (("f", types.float64), ("i", types.int64), ("b", types.boolean),
            ("dims", types.int64))
    fields = getattr(work, "types", ())
    for k, (name, dtype) in enumerate(want):
        got = fields[k] if k < len(fields) else None
        if not (isinstance(got, types.Array) and got.dtype == dtype and got.ndim == 1):
            raise TypingError(f"SearchWork.{name} is {got}: expected a 1-d {dtype} array "
                              "(build it with controller.search.new_work)")

    def no_check(work: Any) -> None:  # the types are right: nothing left to do
        return None

    return no_check
