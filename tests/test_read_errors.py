"""Every reader reports a file it cannot read the same way (plant_fmu.fileio.reading)."""

from __future__ import annotations

import re

import pytest

from controller.config import ConfigError, read_toml
from controller.references import ReferenceError as TrajectoryError
from controller.references import from_csv
from hil import log as hil_log
from plant_fmu import fitlog


def _readers():
    return {
        "toml": (lambda p: read_toml(p, "rig config", ConfigError), ConfigError),
        "trajectory": (from_csv, TrajectoryError),
        "fit log": (fitlog.read_log, fitlog.LogError),
        "sample log": (hil_log.read_log, fitlog.LogError),
    }


def _cause(message: str, path) -> str:
    """The message after ``'PATH': `` (what the reader says of the file)."""
    m = re.search(re.escape(repr(str(path))) + r": (.*)$", message)
    assert m, message
    return re.sub(r"expected .*$", "expected ...", m.group(1))


@pytest.mark.parametrize("case", ["missing", "folder", "not utf-8"])
def test_each_reader_names_the_file_and_the_same_cause(tmp_path, case):
    path = tmp_path / "input.txt"
    if case == "folder":
        path.mkdir()
    elif case == "not utf-8":
        path.write_bytes(b"t,y\n\xff\xfe\x00,1\n")
    causes = {}
    for name, (read, error) in _readers().items():
        with pytest.raises(error) as err:
            read(path)
        causes[name] = _cause(str(err.value), path)
    assert len(set(causes.values())) == 1, causes
    want = {"missing": "no such file", "folder": "is a directory",
            "not utf-8": "not a UTF-8 text file"}[case]
    assert all(c.startswith(want) for c in causes.values()), causes
