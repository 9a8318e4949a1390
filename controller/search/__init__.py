"""The DVMPC search: prediction, bounds, scratch arrays and the mode-sequence search.

One job per module:

* :mod:`~controller.search.predictor`: the prediction model, Algorithm 1 on the
  plant's own right-hand side (:func:`euler_step`), and the valve-delay rule;
* :mod:`~controller.search.problem`: what a solve is asked (:class:`SearchProblem`,
  built and checked by :func:`make_problem`; :class:`SearchStart`) and the ``STAT_*``
  counts it returns;
* :mod:`~controller.search.bounds`: lower bounds on the rest of a horizon, the extreme
  speed profiles and the reach tube;
* :mod:`~controller.search.work`: the scratch arrays, built once (:func:`new_work`)
  and carved per solve;
* :mod:`~controller.search.sdfs`: the sorted depth-first search (:func:`sdfs_solve`,
  :func:`sdfs_solve_in`), the cost of one sequence and the exhaustive reference.

This package re-exports what the controllers, tests and benchmarks call; the
internals are read from their modules.
"""

from controller.search._stamp import search_files
from controller.search.predictor import P_FLOOR, V_CAP, euler_step, lyapunov
from controller.search.problem import (
    BOX_STEP_WORK,
    N_STATS,
    NO_BUDGET,
    STAT_BOX_STEPS,
    STAT_BUDGET_CUT,
    STAT_FEASIBLE,
    STAT_GAP,
    STAT_LEAVES,
    STAT_NODES,
    STAT_STEPS,
    SearchProblem,
    SearchStart,
    make_problem,
    new_stats,
)
from controller.search.sdfs import exhaustive_solve, sdfs_solve, sdfs_solve_in, sequence_cost
from controller.search.work import SearchWork, new_work

#: every file of the search (and the clock it reads): the stamp of compiled code that
#: calls into it (:func:`plant_fmu.jit.stamp_with_physics`)
FILES = search_files("")

__all__ = [
    "BOX_STEP_WORK",
    "FILES",
    "NO_BUDGET",
    "N_STATS",
    "P_FLOOR",
    "STAT_BOX_STEPS",
    "STAT_BUDGET_CUT",
    "STAT_FEASIBLE",
    "STAT_GAP",
    "STAT_LEAVES",
    "STAT_NODES",
    "STAT_STEPS",
    "V_CAP",
    "SearchProblem",
    "SearchStart",
    "SearchWork",
    "euler_step",
    "exhaustive_solve",
    "lyapunov",
    "make_problem",
    "new_stats",
    "new_work",
    "sdfs_solve",
    "sdfs_solve_in",
    "sequence_cost",
]
