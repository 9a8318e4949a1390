"""Figures quoted in docs/plant.md: the flow jump at the choked/subsonic boundary of
eqs. (16)-(17) with Table 1's coefficients, and the sub-step convergence of a 4 s
open-loop run.

    python benchmarks/plant_figures.py
"""

from __future__ import annotations

import numpy as np

from plant_fmu import core
from plant_fmu.demo import demo_commands
from plant_fmu.model import simulate
from plant_fmu.params import InitialState, PlantParams


def flow_boundary(p: PlantParams) -> None:
    v, s = p.valves, p.supply
    r = v.critical_ratio
    pf = r * s.p_supply
    choked_f = v.c_choked * s.p_supply
    sub_f = v.c_fill * np.sqrt(s.p_supply - pf)
    pd = s.p_atm / r
    choked_d = v.c_choked * pd
    sub_d = v.c_dis * (pd - s.p_atm)
    print("flow at the choked/subsonic boundary, Table 1 coefficients")
    print(f"  fill  (16) at P = {r} Ps = {pf:.0f} Pa: choked {choked_f:.4e} kg/s, "
          f"subsonic {sub_f:.4e} kg/s, ratio {choked_f / sub_f:.2f}")
    print(f"  dis   (17) at P = P0/{r} = {pd:.0f} Pa: choked {choked_d:.4e} kg/s, "
          f"subsonic {sub_d:.4e} kg/s, ratio {choked_d / sub_d:.2f}")
    c_fill_cont = choked_f / np.sqrt(s.p_supply - pf)
    c_dis_cont = choked_d / (pd - s.p_atm)
    print(f"  continuity would need c_fill = {c_fill_cont:.3e} (m kg)^0.5 or "
          f"c_choked = {sub_f / s.p_supply:.3e} m s (fill), "
          f"c_dis = {c_dis_cont:.3e} m s or c_choked = {sub_d / pd:.3e} m s (dis)")
    # the consequence: a filling chamber held on the boundary while the piston moves
    _, valves = demo_commands()
    out = simulate(p, InitialState(y0=0.2), valves.astype(float))
    on_boundary = np.mean(out[:, core.X_PA] == pf) + np.mean(out[:, core.X_PB] == pf)
    print(f"  demo run: a chamber sits exactly on P = {pf:.0f} Pa (sliding mode) in "
          f"{100 * on_boundary:.1f} % of the samples")


def convergence(p: PlantParams) -> None:
    _, valves = demo_commands()
    v = valves.astype(float)
    init = InitialState(y0=0.2)
    rng = np.random.default_rng(1)
    modes = np.array([(1, 0, 0, 1), (0, 1, 1, 0), (0, 0, 0, 0)], float)
    seqs = [v]
    for _ in range(5):
        c = np.zeros((4000, 4))
        k = 0
        while k < 4000:
            d = int(rng.integers(5, 200))
            c[k:k + d] = modes[rng.integers(0, 3)]
            k += d
        seqs.append(c)
    print("sub-step convergence: max |y_h - y_h/2| over a 4 s open-loop run "
          "(demo sequence, then 5 random mode sequences, seed 1)")
    for h in (1e-3, 5e-4, 2.5e-4, 1.25e-4):
        errs = []
        for c in seqs:
            a = simulate(p.with_values(substep=h), init, c)
            b = simulate(p.with_values(substep=h / 2), init, c)
            errs.append(1e3 * np.max(np.abs(a[:, 0] - b[:, 0])))
        print(f"  h = {h:.3e} s: " + "  ".join(f"{e:.4f}" for e in errs) + "  mm")


if __name__ == "__main__":
    params = PlantParams()
    flow_boundary(params)
    convergence(params)
