"""The shipped re-tuned presets do what they claim in this simulation."""

from __future__ import annotations

import pytest

from controller.tuning.objective import evaluate
from controller.tuning.paramfile import load_controller_params


@pytest.mark.parametrize("controller", ["smc3", "dvmpc1", "dvmpc2", "dvmpc7"])
def test_retuned_preset_beats_the_papers_parameters_within_the_sps_bound(controller) -> None:
    tuned = evaluate({"controller": controller,
                      "params": load_controller_params("sim-sps15", controller)})
    paper = evaluate({"controller": controller,
                      "params": load_controller_params("paper", controller)})
    assert tuned["ok"] and paper["ok"]
    assert tuned["sps_per_s"] <= 15.0
    assert tuned["itae_s_mm"] < paper["itae_s_mm"]


def test_single_controller_presets_match_the_combined_one() -> None:
    from controller.config import CONTROLLERS

    for c in CONTROLLERS:
        assert load_controller_params(f"sim-sps15-{c}", c) == load_controller_params(
            "sim-sps15", c)
    nm4 = load_controller_params("sim-sps15-nm4-dvmpc2", "dvmpc2")
    assert nm4["n_moves"] <= 4
