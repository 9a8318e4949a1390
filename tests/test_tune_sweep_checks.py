"""sweep checks the values its runs will use, and a sweep of failed runs is no success
(issue 22, family 3).

The range check used to apply a scale factor to Table 1's value while the run applied
it to the grid's (or the --params [plant] table's) value: a valid point was refused
and an invalid one passed, then failed in every run with exit 0.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from controller.tuning import cli
from controller.tuning.space import TuningInputError
from controller.tuning.sweep import sweep

BASE = ["sweep", "--controller", "smc3", "--trajectory", "short", "--workers", "0",
        "--no-plots"]


def _sweep(tmp_path: Path, *args: str) -> int:
    return cli.main([*BASE, "--out", str(tmp_path / "out"), *args])


def test_a_scale_is_checked_on_the_value_it_scales_in_its_run(tmp_path, capsys) -> None:
    # 0.001 s x 30 = 0.03 s is a valid valve delay (it was refused as 4 ms x 30 = 0.12 s)
    assert _sweep(tmp_path, "--grid", "tau_open=0.001", "--grid", "valve_delay_scale=30") == 0
    assert "1 runs, 0 failed" in capsys.readouterr().out


@pytest.mark.parametrize("args", [
    ["--grid", "tau_open=0.08", "--grid", "valve_delay_scale=1.5"],
    ["--grid", "tau_open=0.02,0.08", "--grid", "valve_delay_scale=1,1.5"],
    ["--random", "20", "--range", "tau_open=0.05:0.08", "--range", "valve_delay_scale=1:1.5"],
])
def test_a_point_its_run_would_refuse_is_refused_before_any_run(tmp_path, capsys,
                                                                 args) -> None:
    # each value alone is valid; together the run's tau_open is 0.12 s > 0.1 s
    assert _sweep(tmp_path, *args) == 2
    err = capsys.readouterr().err
    assert "tau_open" in err and "valve_delay_scale multiplies tau_open" in err
    assert "ValveParams.tau_open = 0.1" in err
    assert not (tmp_path / "out" / "results.csv").exists()


def test_the_params_plant_table_is_what_a_factor_scales(tmp_path, capsys) -> None:
    params = tmp_path / "p.toml"
    params.write_text("[plant]\ntau_open = 0.07\n")
    assert _sweep(tmp_path, "--params", str(params), "--grid", "valve_delay_scale=1,1.5") == 2
    err = capsys.readouterr().err
    assert "--grid valve_delay_scale=1.5 over the base plant tau_open=0.07" in err
    assert "0.105" in err


class _AllFail:
    label = "all-fail"

    def map_unordered(self, tasks: Any):
        for i, _ in enumerate(tasks):
            yield i, {"ok": False, "error": "diverged"}

    def close(self) -> None:
        pass


def test_a_sweep_whose_every_run_failed_does_not_exit_0(tmp_path, capsys,
                                                        monkeypatch) -> None:
    monkeypatch.setattr(cli, "_evaluator", lambda args: _AllFail())
    assert _sweep(tmp_path, "--grid", "mass=1,2") == cli.EXIT_FAILED
    err = capsys.readouterr().err
    assert "every one of the 2 runs failed" in err
    assert (tmp_path / "out" / "results.csv").exists()  # the table is still written


def test_the_library_sweep_refuses_before_running(tmp_path) -> None:
    seen: list[Any] = []

    class Recorder(_AllFail):
        def map_unordered(self, tasks: Any):
            seen.extend(tasks)
            return super().map_unordered(tasks)

    with pytest.raises(TuningInputError, match=r"sweep point tau_open=0.08 over the base "
                       r"plant valve_delay_scale=1.5 \(smc3\): ValveParams.tau_open = 0.12"):
        sweep(["smc3"], [{"tau_open": 0.02}, {"tau_open": 0.08}],
              base_plant={"valve_delay_scale": 1.5}, evaluator=Recorder(),
              trajectory="short", out_dir=tmp_path / "o", plots=False)
    assert seen == [] and not (tmp_path / "o").exists()


@pytest.mark.parametrize("args", [
    ["--grid", "mass=1", "--grid", "mass=2"],
    ["--random", "3", "--range", "mass=1:2", "--range", "mass=2:3"],
])
def test_a_factor_given_twice_is_refused_not_replaced(tmp_path, capsys, args) -> None:
    assert _sweep(tmp_path, *args) == 2
    assert "mass: given more than once" in capsys.readouterr().err


def test_a_bound_given_twice_is_refused_not_replaced(tmp_path, capsys) -> None:
    assert cli.main(["tune", "--controller", "smc3", "--bound", "omega=20:200", "--bound",
                     "omega=30:40", "--out", str(tmp_path / "x.toml")]) == 2
    assert "--bound omega: given more than once" in capsys.readouterr().err
