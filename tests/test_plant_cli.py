"""``pneumatic-plant`` on bad input and signals: a bad ``--fmu`` (file or path) or
``--out`` is one line naming the option and the file, nothing is built or written;
Ctrl-C / SIGTERM end every command with one line and 130 / 143; a demo stopped at any
point leaves no temporary file and no file of an earlier run beside its own."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest

from plant_fmu.cli import main as plant_main

ROOT = Path(__file__).resolve().parent.parent
DEMO_FILES = ("open_loop.csv", "open_loop.json", "open_loop.png")


def _rezip(src: Path, dest: Path, drop: str = "",
           xml: Callable[[str], str] | None = None) -> None:
    """Copy the FMU ``src`` to ``dest`` without the entries starting with ``drop`` and
    with its modelDescription.xml passed through ``xml``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for name in zin.namelist():
            if drop and name.startswith(drop):
                continue
            data = zin.read(name)
            if name == "modelDescription.xml" and xml is not None:
                data = xml(data.decode()).encode()
            zout.writestr(name, data)


def _corrupt(src: Path, dest: Path) -> None:
    data = bytearray(src.read_bytes())
    mid = len(data) // 3
    data[mid:mid + 4000] = bytes(4000)  # the central directory (at the end) stays intact
    dest.write_bytes(bytes(data))


def _y0_block(s: str, new: str) -> str:
    return re.sub(r'(<ScalarVariable name="y0"[^>]*>\s*)<Real [^>]*/>', rf"\g<1>{new}", s)


#: kind -> (make the bad FMU at dest from a good one, a fragment of the message)
BAD_FMUS: dict[str, tuple[Callable[[Path, Path], None], str]] = {
    "empty": (lambda src, d: d.write_bytes(b""), "not an FMU (an empty file)"),
    "text": (lambda src, d: d.write_text("hello\n"), "not an FMU"),
    "csv renamed": (lambda src, d: d.write_text("t,y\n0,0.2\n0.001,0.2\n"), "not an FMU"),
    "truncated zip": (lambda src, d: d.write_bytes(src.read_bytes()[:len(src.read_bytes()) // 2]),
                      "truncated"),
    "truncated end": (lambda src, d: d.write_bytes(src.read_bytes()[:-10]), "truncated"),
    "corrupt entry": (_corrupt, "corrupt"),
    "no modelDescription": (lambda src, d: _rezip(src, d, drop="modelDescription.xml"),
                            "no modelDescription.xml"),
    "malformed xml": (lambda src, d: _rezip(src, d, xml=lambda s: s[:len(s) // 2]),
                      "not well-formed XML"),
    "schema-invalid xml": (lambda src, d: _rezip(
        src, d, xml=lambda s: s.replace("<CoSimulation", "<CoSimulationX", 1)),
        "not a valid FMI 2.0 model description"),
    "FMI 3.0": (lambda src, d: _rezip(
        src, d, xml=lambda s: s.replace('fmiVersion="2.0"', 'fmiVersion="3.0"', 1)), "FMI"),
    "model exchange only": (lambda src, d: _rezip(src, d, xml=lambda s: re.sub(
        r"<CoSimulation [^>]*/>", '<ModelExchange modelIdentifier="PneumaticCylinder"/>', s)),
        "no co-simulation interface"),
    "no binaries": (lambda src, d: _rezip(src, d, drop="binaries/linux64"),
                    "no binary for this platform"),
    "no binaries at all": (lambda src, d: _rezip(src, d, drop="binaries/"),
                           "no binary for this platform"),
    "no y0": (lambda src, d: _rezip(
        src, d, xml=lambda s: s.replace('name="y0"', 'name="y_zero"')),
        "has no variable 'y0'"),
    "no v3": (lambda src, d: _rezip(
        src, d, xml=lambda s: s.replace('name="v3"', 'name="v_three"')),
        "has no variable 'v3'"),
    "y0 an Integer": (lambda src, d: _rezip(
        src, d, xml=lambda s: _y0_block(s, '<Integer start="0"/>')), "variable 'y0' is"),
}


@pytest.mark.parametrize("kind", list(BAD_FMUS))
def test_demo_refuses_a_bad_fmu_file_in_one_line(fmu_path, tmp_path, capsys, kind):
    make, expect = BAD_FMUS[kind]
    bad = tmp_path / "bad.fmu"
    make(fmu_path, bad)
    out = tmp_path / "out"
    assert plant_main(["demo", "--fmu", str(bad), "--out", str(out)]) == 2
    cap = capsys.readouterr()
    err = cap.err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"--fmu {str(bad)!r}" in err and expect in err, err
    assert "building" not in cap.out
    assert not out.exists()  # refused before --out is touched


def _folder(d: Path) -> str:
    (d / "adir").mkdir()
    return "adir"


def _folder_fmu(d: Path) -> str:
    (d / "adir.fmu").mkdir()
    return "adir.fmu"


def _under_file(d: Path) -> str:
    (d / "afile").write_text("x")
    return "afile/x.fmu"


def _under_file_deeper(d: Path) -> str:
    (d / "afile").write_text("x")
    return "afile/sub/x.fmu"


def _fifo(d: Path) -> str:
    os.mkfifo(d / "pipe.fmu")
    return "pipe.fmu"


#: kind -> (make the --fmu value in the folder, a fragment of the message)
BAD_FMU_PATHS: dict[str, tuple[Callable[[Path], str], str]] = {
    "folder": (_folder, "is a folder"),
    "folder named .fmu": (_folder_fmu, "is a folder"),
    "missing, not .fmu": (lambda d: "x.txt", "no such file"),
    "missing, no suffix": (lambda d: "nofmu", "no such file"),
    "dot": (lambda d: ".", "is a folder"),
    "/dev/null": (lambda d: "/dev/null", "not a regular file"),
    "a fifo": (_fifo, "not a regular file"),
    "under a file": (_under_file, "is a file, not a folder"),
    "deeper under a file": (_under_file_deeper, "is a file, not a folder"),
}


@pytest.mark.parametrize("kind", list(BAD_FMU_PATHS))
def test_demo_refuses_an_fmu_path_up_front_naming_fmu(tmp_path, monkeypatch, capsys, kind):
    make, expect = BAD_FMU_PATHS[kind]
    monkeypatch.chdir(tmp_path)
    value = make(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert plant_main(["demo", "--fmu", value, "--out", "out"]) == 2
    cap = capsys.readouterr()
    assert cap.err.count("\n") == 1 and "Traceback" not in cap.err, cap.err
    assert cap.err.startswith(f"pneumatic-plant: error: --fmu {value!r}"), cap.err
    assert expect in cap.err and "--out" not in cap.err, cap.err
    assert "building" not in cap.out
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no FMU, no out/
    assert not list(tmp_path.rglob("PneumaticCylinder.fmu"))


@pytest.mark.parametrize("kind, expect", [
    ("afile", "is a file"),
    ("afile/sub", "afile/sub"),
])
def test_demo_refuses_a_bad_out_naming_out(fmu_path, tmp_path, monkeypatch, capsys, kind,
                                           expect):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    assert plant_main(["demo", "--fmu", str(fmu_path), "--out", kind]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--out {kind!r}" in err and expect in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_demo_refuses_an_out_whose_file_name_is_a_folder(fmu_path, tmp_path, capsys):
    (tmp_path / "out" / "open_loop.png").mkdir(parents=True)
    assert plant_main(["demo", "--fmu", str(fmu_path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err and "open_loop.png" in err, err


class _Unhandled(BaseException):
    """SIGTERM reached the test's own fallback handler: the command installed none."""


def _unhandled(signum: int, frame: object) -> None:
    raise _Unhandled


def _signal_self(signame: str) -> Callable[..., None]:
    """A stand-in for a command's work that sends itself ``signame``, like Ctrl-C or
    ``kill`` would while it runs."""
    def fn(*args: object, **kwargs: object) -> None:
        os.kill(os.getpid(), getattr(signal, signame))
        time.sleep(2)  # the Python handler runs here at the latest
        raise AssertionError(f"{signame} was not delivered")
    return fn


def _main(argv: list[str]) -> int:
    """plant_main, with a signal's exception that escapes it as a test failure (not the
    end of the test session)."""
    before = {s: signal.signal(s, _unhandled) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        status = plant_main(argv)
        for s in before:
            assert signal.getsignal(s) is _unhandled  # given back
        return status
    except (KeyboardInterrupt, _Unhandled) as exc:
        pytest.fail(f"{type(exc).__name__} escaped pneumatic-plant's main")
    finally:
        for s, old in before.items():
            signal.signal(s, old)


@pytest.mark.parametrize("signame, status, word", [("SIGINT", 130, "interrupted"),
                                                   ("SIGTERM", 143, "terminated"),
                                                   ("SIGHUP", 129, "hung up")])
@pytest.mark.parametrize("command", ["build", "demo", "fit"])
def test_every_command_ends_in_one_line_on_a_signal(fmu_path, tmp_path, monkeypatch, capsys,
                                                    command, signame, status, word):
    import plant_fmu.build
    import plant_fmu.demo
    import plant_fmu.fit

    hit = _signal_self(signame)
    monkeypatch.setattr(plant_fmu.build, "build_fmu", hit)
    monkeypatch.setattr(plant_fmu.demo, "run_fmu_open_loop", hit)
    monkeypatch.setattr(plant_fmu.fit, "fit", hit)
    log = tmp_path / "log.csv"
    log.write_text("t,y,pa,pb,v1,v2,v3,v4\n" + "".join(
        f"{k * 1e-3:.3f},0.2,101325,101325,{k // 100 % 2},0,0,{k // 100 % 2}\n"
        for k in range(2000)))
    argv = {"build": ["build", "--out", str(tmp_path / "P.fmu")],
            "demo": ["demo", "--fmu", str(fmu_path), "--out", str(tmp_path / "out")],
            "fit": ["fit", str(log), "--out", str(tmp_path / "fit" / "fitted.toml"),
                    "--no-plots"]}[command]
    assert _main(argv) == status
    assert capsys.readouterr().err == f"pneumatic-plant {command}: {word}\n"


def _earlier_run(out: Path) -> None:
    out.mkdir()
    for name in DEMO_FILES:
        (out / name).write_text("earlier run")
    (out / ".open_loop.png.abc123.tmp.png").write_text("killed earlier run")


def test_demo_removes_the_earlier_runs_files_when_it_claims_the_folder(fmu_path, tmp_path,
                                                                      monkeypatch, capsys):
    import plant_fmu.demo

    out = tmp_path / "out"
    _earlier_run(out)
    (out / "notes.txt").write_text("not the demo's")
    monkeypatch.setattr(plant_fmu.demo, "run_fmu_open_loop", _signal_self("SIGINT"))
    assert _main(["demo", "--fmu", str(fmu_path), "--out", str(out)]) == 130
    assert sorted(p.name for p in out.iterdir()) == [".pneumatic-run.lock", "notes.txt"]


#: The demo in a child process that leaves through os._exit once main has returned, as
#: conftest.py does for the test session: pythonfmu 0.7.0's native library sometimes
#: aborts the interpreter's finalization (SIGABRT after main's line), which is not what
#: these tests are about.
CHILD = ("import os, sys; from plant_fmu.cli import main; s = main(sys.argv[1:]); "
         "sys.stdout.flush(); sys.stderr.flush(); os._exit(s)")


def _json_is_new(out: Path) -> bool:
    try:
        return (out / "open_loop.json").read_text() != "earlier run"
    except FileNotFoundError:
        return False


def _demo_with_signal(fmu: Path, out: Path, tmp: Path, phase: str,
                      signame: str) -> tuple[int, str]:
    """Run the demo into ``out`` (holding an earlier run) and send ``signame`` in
    ``phase``: extracted (the FMU is being extracted; loaded, run and freed next),
    running (a little later, inside the FMU's calls) or plot (the CSV and JSON are
    written, the figure is being drawn). Returns the exit status and stderr."""
    _earlier_run(out)
    env = {**os.environ, "TMPDIR": str(tmp), "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", CHILD, "demo", "--fmu", str(fmu),
                             "--out", str(out)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (_json_is_new(out) if phase == "plot"
                   else list(tmp.glob("*/modelDescription.xml"))):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.002)
        if phase == "running":
            time.sleep(0.3)
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err


@pytest.mark.parametrize("signame, status, word", [("SIGINT", 130, "interrupted"),
                                                   ("SIGTERM", 143, "terminated"),
                                                   ("SIGHUP", 129, "hung up")])
@pytest.mark.parametrize("phase", ["extracted", "running", "plot"])
def test_a_signal_during_the_demo_leaves_only_its_own_files(fmu_path, tmp_path, phase,
                                                            signame, status, word):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    for attempt in range(3):
        out = tmp_path / f"out{attempt}"
        code, err = _demo_with_signal(fmu_path, out, tmp, phase, signame)
        # CPython drops an exception raised inside a weakref callback ("Exception ignored
        # in ... _get_module_lock"): a signal landing there is lost and the run completes
        # (with a whole new set of files); send it again in a new run
        if not (code == 0 and "Exception ignored" in err):
            break
    assert code == status, err
    assert err.strip().splitlines() == [f"pneumatic-plant demo: {word}"], err
    names = sorted(p.name for p in out.iterdir())
    assert set(names) <= {".pneumatic-run.lock", "open_loop.csv", "open_loop.json"}, names
    assert all((out / n).read_text() != "earlier run" for n in names if n in DEMO_FILES)
    assert list(tmp.iterdir()) == []  # the extracted FMU is removed
