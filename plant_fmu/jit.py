"""numba decorators for the physics, with a compilation cache that sees the whole physics.

numba's cache (``cache=True``) stamps each compiled function with its own source file
only. A function that calls or inlines one from another module (the integrator calls
the flow laws; the controllers' predictor inlines them) would keep its stale machine
code after that other module changed. Functions compiled with the decorators of this
module are stamped instead with a digest of every physics module of this package
(:data:`PHYSICS_MODULES`) plus their own file, so a change to any of them recompiles
all of them, and nothing else does.

The stamping uses numba's cache-locator hook (``CacheImpl._locator_classes``). If a
numba release drops it, the decorators still compile and cache, stamped per file as
numba does by default.
"""

from __future__ import annotations

import functools
import hashlib
import os
from typing import Any

from numba import njit

_HERE = os.path.dirname(os.path.abspath(__file__))

#: The modules of this package whose functions are compiled together (this one first:
#: it decides the stamp). Kept in plant_fmu.build.RUNTIME_MODULES too.
PHYSICS_MODULES = ("jit.py", "layout.py", "flow.py", "friction.py", "dynamics.py",
                   "valves.py", "integrator.py", "core.py")

_PHYSICS: frozenset[str] = frozenset(os.path.join(_HERE, name) for name in PHYSICS_MODULES)
#: Each stamped file outside the physics -> the other stamped files its compiled code
#: inlines or calls (:func:`stamp_with_physics`).
_EXTRA: dict[str, frozenset[str]] = {}


def _is_stamped(path: str) -> bool:
    return path in _PHYSICS or path in _EXTRA


@functools.cache
def _file_digest(path: str, mtime_ns: int, size: int) -> bytes:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).digest()


def _stamp_files(py_file: str) -> set[str]:
    """The physics modules, ``py_file`` and what it depends on (transitively)."""
    files = set(_PHYSICS)
    stack = [os.path.abspath(py_file)]
    while stack:
        f = stack.pop()
        if f not in files:
            files.add(f)
            stack.extend(_EXTRA.get(f, ()))
    return files


def source_stamp(py_file: str) -> str:
    """Digest of the physics modules, ``py_file`` and the stamped files it depends on
    (the stamp of its compiled code). It depends only on these files, never on which
    other modules this process imported, so processes that import different parts of
    the project share each other's caches."""
    h = hashlib.sha256()
    for path in sorted(_stamp_files(py_file)):
        st = os.stat(path)
        h.update(path.encode())
        h.update(_file_digest(path, st.st_mtime_ns, st.st_size))
    return h.hexdigest()


def stamp_with_physics(py_file: str, *depends_on: str) -> None:
    """Stamp the compiled functions of ``py_file`` (a module that inlines the physics,
    e.g. ``controller/search/predictor.py``) with the physics' digest and the digests of the
    stamped modules ``depends_on`` whose compiled functions it calls; call before
    decorating."""
    _EXTRA[os.path.abspath(py_file)] = frozenset(os.path.abspath(d) for d in depends_on)


def _install_locators() -> None:
    try:
        from numba.core import caching

        def public_or_private(name: str) -> type:  # numba < 0.62 names them _Name
            found = getattr(caching, name, None) or getattr(caching, "_" + name, None)
            if not isinstance(found, type):
                raise AttributeError(name)
            return found

        impl = public_or_private("CacheImpl")
        bases = [public_or_private(n) for n in ("UserProvidedCacheLocator",
                                                "InTreeCacheLocator", "UserWideCacheLocator")]
    except (ImportError, AttributeError):
        return
    if not isinstance(getattr(impl, "_locator_classes", None), list):
        return  # not the hook this relies on
    # each copy of this package (the FMU loads its own) puts locators for its own files
    stamped = []
    for base in bases:
        def from_function(cls, py_func, py_file, _base=base):
            if not _is_stamped(os.path.abspath(py_file)):
                return None
            return _base.from_function.__func__(cls, py_func, py_file)

        def get_source_stamp(self) -> str:
            return source_stamp(self._py_file)

        stamped.append(type(f"Physics{base.__name__}", (base,), {
            "from_function": classmethod(from_function),
            "get_source_stamp": get_source_stamp, "__module__": __name__}))
    impl._locator_classes = [*stamped, *impl._locator_classes]  # type: ignore[attr-defined]  # numba internal, no stubs


_install_locators()

#: IEEE semantics (no fastmath: the FMU and the in-process path must agree bit for
#: bit); numpy's error model drops Python's zero-division checks from the hot path.
jit = njit(cache=True, error_model="numpy")
#: The same, inlined by numba into each caller (the arithmetic is unchanged). For the
#: physics the controllers' Euler predictor calls every step (controller.search.predictor): as
#: separate calls, the atomic reference counting of ``prm`` around each took about
#: 40 % of a DVMPC2 solve.
jit_inline = njit(cache=True, error_model="numpy", inline="always")


def _without_refcounts() -> object:
    """``njit`` with numba's ``_nrt=False`` option, or :data:`jit` where the installed
    numba does not have it."""
    try:
        from numba.core.cpu import CPUTargetOptions
    except ImportError:
        return jit
    if not hasattr(CPUTargetOptions, "_nrt"):
        return jit
    options: dict[str, Any] = {"_nrt": False}  # (not in numba's type stubs)
    return njit(cache=True, error_model="numpy", **options)


#: The same, without numba's reference counting (its ``_nrt=False`` option): for a
#: function that allocates nothing and only reads and writes arrays its caller owns
#: (``controller.search.sdfs._search``). Numba otherwise increments and decrements, with
#: atomic instructions, the count of every array argument and every view it takes; in
#: the DVMPC search that was about a sixth of a solve. If a numba release drops the
#: option, this is :data:`jit`.
jit_borrowed: Any = _without_refcounts()
