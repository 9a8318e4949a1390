"""Console progress: one line when numba compiles, so a first run is never silent.

The kernels (:mod:`plant_fmu.core`, :mod:`controller.search`) are compiled by numba on
their first use and cached on disk (``cache=True``); a cold cache costs 12-20 s of
compilation during which nothing else happens. :func:`announce_compilation` listens
to numba's ``numba:compile`` event, which fires only on a real compilation (a cache
hit loads without it), and prints one line the first time it fires in the process.
"""

from __future__ import annotations

from collections.abc import Callable

from plant_fmu.fileio import stderr_line

MESSAGE = ("compiling the numba kernels (first run only: later runs load them from the "
           "cache), 15-40 s...")

_installed: list[object] = []


def announce_compilation(sink: Callable[[str], None] | None = None, who: str = "") -> bool:
    """Print :data:`MESSAGE` (to ``sink``, stderr by default) when numba first compiles.

    Installs a listener once per process (later calls do nothing and return False);
    the line is printed at most once. ``who`` names the process in the line (e.g. a
    pool worker). Returns True when the listener was installed.
    """
    if _installed:
        return False
    try:
        from numba.core import event
    except ImportError:  # no numba, nothing will compile
        return False
    out = sink or stderr_line
    line = MESSAGE if not who else f"[{who}] {MESSAGE}"

    class _Once(event.Listener):
        said = False

        def on_start(self, ev: object) -> None:
            if not self.said:
                self.said = True
                out(line)

        def on_end(self, ev: object) -> None:
            pass

    listener = _Once()
    event.register("numba:compile", listener)
    _installed.append(listener)
    return True


def stop_announcing() -> None:
    """Remove the listener installed by :func:`announce_compilation` (tests)."""
    from numba.core import event

    while _installed:
        event.unregister("numba:compile", _installed.pop())
