"""Run a command many times and count abnormal exits (pythonfmu's destructor abort).

    python benchmarks/exit_aborts.py -n 100 -- pneumatic-plant demo --out out/demo

Prints the number of runs, of non-zero exits, of deaths by signal and of runs whose
stderr mentions a glibc heap abort ("corrupted", "double free").
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=100, help="number of runs (default 100)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="command after --")
    args = ap.parse_args()
    cmd = [c for c in args.command if c != "--"]
    if not cmd:
        ap.error("give the command to run after --")
    nonzero = signals = heap = 0
    t0 = time.perf_counter()
    for i in range(args.n):
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            nonzero += 1
        if r.returncode < 0:
            signals += 1
        if "corrupted" in r.stderr or "double free" in r.stderr:
            heap += 1
        if r.returncode != 0:
            print(f"run {i}: exit {r.returncode}: {r.stderr.strip()[-200:]}", file=sys.stderr)
    wall = time.perf_counter() - t0
    print(f"runs={args.n} nonzero_exits={nonzero} killed_by_signal={signals} "
          f"heap_abort_messages={heap} wall_s={wall:.1f}")
    return 0 if nonzero == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
