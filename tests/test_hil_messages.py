"""One message style on the rig (issue 22, family 6): an OS error as one line without
its raw ``[Errno N]`` prefix, naming the file."""

from __future__ import annotations

import pytest

from hil.bridge import RigPlant
from hil.clock import ManualTime
from hil.virtual import VirtualDaq


def test_an_os_error_in_the_loop_trips_with_a_plain_reason() -> None:
    clock = ManualTime()
    rig = RigPlant(VirtualDaq(time_source=clock), install_signals=False, realtime=False,
                   time_source=clock)
    with pytest.raises(OSError), rig:
        rig.reset()
        raise OSError(28, "No space left on device", "/x/timeseries.csv")
    reason = rig.trip_reason
    assert reason == "exception: OSError: No space left on device (/x/timeseries.csv)"
    assert "[Errno" not in reason


def test_a_report_that_cannot_be_written_is_exit_4_in_one_line(tmp_path) -> None:
    """Standard output on a full disk: the run's files are written, the report is not:
    one line saying so (no BrokenPipe/OSError traceback, no silent exit 0)."""
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "out"
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--rig", "virtual",
                               "--controller", "smc3", "--duration", "0.2", "--no-realtime",
                               "--max-lateness", "1.0", "--out", str(out)],
                              cwd=Path(__file__).resolve().parents[1], stdout=full,
                              stderr=subprocess.PIPE, text=True, timeout=300)
    assert proc.returncode == 4, proc.stderr
    assert "standard output: No space left on device" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert (out / "metrics.json").is_file() and (out / "timeseries.csv").is_file()


@pytest.mark.parametrize(("option", "text", "words"), [
    ("--params", "[dvmpc7]\ndeadline_us = 2000.0\n", ["p.toml' [dvmpc7] deadline_us = 2000"]),
    ("--params", '[dvmpc7]\nsearch = "exhaustive"\n', ["p.toml' [dvmpc7]: search"]),
    ("--config", "[loop]\nsolve_deadline_us = 5000.0\n",
     ["rig config", "p.toml' [loop] solve_deadline_us = 5000"]),
])
def test_a_solve_that_cannot_fit_the_sample_names_its_file(
        tmp_path, capsys: pytest.CaptureFixture[str], option: str, text: str,
        words: list[str]) -> None:
    """'[dvmpc7] deadline_us = 2000 us: ...' named no file."""
    from hil.cli import main

    f = tmp_path / "p.toml"
    f.write_text(text)
    rc = main(["run", "--rig", "virtual", "--controller", "dvmpc7", option, str(f),
               "--duration", "0.1", "--no-realtime", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2, err
    for w in words:
        assert w in err, err


def test_a_run_with_stdout_closed_at_start_runs(tmp_path) -> None:
    """``pneumatic-hil run ... >&-``: Python starts without sys.stdout; the run is done
    and its files written, as print() drops its lines."""
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--rig", "virtual",
                           "--controller", "smc3", "--duration", "0.2", "--no-realtime",
                           "--max-lateness", "1.0", "--out", str(out)],
                          cwd=Path(__file__).resolve().parents[1], stdout=None,
                          stderr=subprocess.PIPE, text=True, timeout=300,
                          pass_fds=(), close_fds=True,
                          preexec_fn=lambda: __import__("os").close(1))
    assert proc.returncode == 0, proc.stderr
    assert (out / "metrics.json").is_file()
