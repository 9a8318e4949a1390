"""Figures like the paper's Figs 5-7: (a) y_d and y, (b) error e, (c) commanded mode."""

from __future__ import annotations

from pathlib import Path

from .experiment import RunResult


def plot_run(result: RunResult, path: str | Path, title: str | None = None) -> Path:
    """Write a three-panel PNG of ``result`` to ``path`` (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(7.0, 7.5), sharex=True,
                           gridspec_kw={"height_ratios": [2.0, 1.2, 1.0]})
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
    ax[2].set_yticks(sorted(set(int(m) for m in result.mode)) or [1])
    ax[2].set_title("(c)", loc="left", fontsize=9)
    m = result.metrics
    fig.suptitle(title or (f"{result.controller.upper()}, M = {result.mass:g} kg: "
                           f"ITAE {m.itae_s_mm:.2f} s mm, RMSE {m.rmse_mm:.1f} mm, "
                           f"SPS {m.sps_per_s:.2f} /s"), fontsize=9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
