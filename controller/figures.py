"""Figures like the paper's Figs 5-7: (a) y_d and y, (b) error e, (c) commanded mode.

The title says which run is drawn (controller, mass, sensor-noise seed, and, for a
figure beside an averaged table, which of the averaged seeds it is); the mode axis
is labelled with the names of the controller's modes
(:class:`controller.modes.ModeSet` ``labels``).
"""

from __future__ import annotations

from pathlib import Path

from .outputs import atomic_open
from .result import RunResult


def seed_note(result: RunResult, seeds: int | None = None) -> str:
    """``"noise seed 0 (one of the 5 seeds averaged in the table)"``, or
    ``"no sensor noise"``."""
    if result.noise_seed is None:
        return "no sensor noise"
    if seeds is not None and seeds > 1:
        return f"noise seed {result.noise_seed} (one of the {seeds} seeds averaged in the table)"
    return f"noise seed {result.noise_seed}"


def mode_ticks(result: RunResult) -> tuple[list[int], list[str]]:
    """Tick positions and labels ``"1 fill A, exhaust B"``: every mode of the controller's
    mode set when its names are known, else the modes seen (at least 1)."""
    labels = result.mode_labels
    seen = set(int(m) for m in result.mode)
    ticks = sorted(seen | set(range(1, len(labels) + 1))) or [1]
    names = [f"{m} {labels[m - 1]}" if 1 <= m <= len(labels) else str(m) for m in ticks]
    return ticks, names


def plot_run(result: RunResult, path: str | Path, title: str | None = None,
             seeds: int | None = None) -> Path:
    """Write a three-panel PNG of ``result`` to ``path`` atomically (matplotlib, Agg).

    ``seeds`` is the number of seeds averaged in the table this figure accompanies
    (the title then says which one is drawn).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(7.0, 7.5), sharex=True,
                           gridspec_kw={"height_ratios": [2.0, 1.2, 1.0]})
    try:
        t = result.t
        ax[0].plot(t, result.y_ref * 1e3, "k--", lw=1.0, label="$y_d$")
        ax[0].plot(t, result.y * 1e3, "b", lw=1.0, label="$y$")
        ax[0].set_ylabel("position (mm)")
        ax[0].legend(loc="best")
        ax[0].set_title("(a)", loc="left", fontsize=9)
        ax[1].plot(t, (result.y_ref - result.y) * 1e3, "r", lw=0.8)
        ax[1].set_ylabel("e (mm)")
        ax[1].set_title("(b)", loc="left", fontsize=9)
        ax[2].step(t, result.mode, where="post", lw=0.8)
        ax[2].set_ylabel("mode u")
        ax[2].set_xlabel("time (s)")
        ticks, names = mode_ticks(result)
        ax[2].set_yticks(ticks)
        ax[2].set_yticklabels(names, fontsize=7)
        ax[2].set_title("(c)", loc="left", fontsize=9)
        m = result.metrics
        fig.suptitle(title or (f"{result.controller.upper()}, M = {result.mass:g} kg, "
                               f"{seed_note(result, seeds)}\nITAE {m.itae_s_mm:.2f} s mm, "
                               f"RMSE {m.rmse_mm:.1f} mm, SPS {m.sps_per_s:.2f} /s"),
                     fontsize=9)
        fig.tight_layout()
        out = Path(path)
        with atomic_open(out, "wb") as fh:
            fig.savefig(fh, dpi=110, format="png")
    finally:
        plt.close(fig)
    return out
