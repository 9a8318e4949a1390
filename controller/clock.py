"""The sample period, and a monotonic clock readable from compiled code (the solve timer
and the search's deadline).

:data:`TS` is the one home of the experiments' sampling period (Table 1's T_s): every
default sample period of the project is this constant.

:func:`now_ns` reads ``CLOCK_MONOTONIC`` (the clock of ``time.perf_counter_ns`` on
Linux) by calling the C library's ``clock_gettime`` from nopython code, so a solve is
timed, and its deadline checked, without leaving compiled code; the functions stay
cacheable (the symbol is bound by name when the cache is loaded).
"""

from __future__ import annotations

from llvmlite import ir  # type: ignore[import-untyped]  # no stubs
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from plant_fmu.checks import Range, check_value
from plant_fmu.jit import jit as _jit
from plant_fmu.jit import stamp_with_physics

stamp_with_physics(__file__)

#: Sampling period of the experiments and of the rig's loop (s), Table 1's T_s.
TS = 1.0e-3


def check_ts(owner: str, ts: float, error: type[Exception] = ValueError) -> float:
    """A sampling period (s): a finite number > 0, by the one input rule
    (:func:`plant_fmu.checks.check_value`); ``error`` names ``owner.ts``."""
    return check_value("", f"{owner}.ts" if owner else "ts", ts, float, "s",  # type: ignore[return-value]
                       Range(0.0, lo_open=True), error=error)

_CLOCK_MONOTONIC = 1  # <time.h> on Linux


@intrinsic
def _clock_ns(typingctx):  # pragma: no cover - compiled
    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        i32 = ir.IntType(32)
        timespec = ir.LiteralStructType([i64, i64])
        fnty = ir.FunctionType(i32, [i32, timespec.as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        slot = cgutils.alloca_once(builder, timespec)
        builder.call(fn, [ir.Constant(i32, _CLOCK_MONOTONIC), slot])
        sec = builder.load(cgutils.gep_inbounds(builder, slot, 0, 0))
        nsec = builder.load(cgutils.gep_inbounds(builder, slot, 0, 1))
        return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)

    return types.int64(), codegen


@_jit
def now_ns() -> int:
    """``CLOCK_MONOTONIC`` in ns (what ``time.perf_counter_ns()`` returns on Linux)."""
    return _clock_ns()  # type: ignore[call-arg]  # numba supplies typingctx
