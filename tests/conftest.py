"""Shared fixtures, and a clean exit for processes that loaded the FMU.

pythonfmu 0.7.0's native library sometimes aborts the process while it is torn
down at exit (glibc "corrupted double-linked list", a few runs in a hundred). The
test session therefore leaves through ``os._exit`` with pytest's own exit status,
after pytest has printed everything, so that a passing run can never end in that
abort. Nothing is skipped: all reporting and fixture teardown is done by then.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

_EXIT_STATUS: list[int] = []


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    _EXIT_STATUS.append(int(exitstatus))


def pytest_unconfigure(config: pytest.Config) -> None:
    if _EXIT_STATUS and "fmpy" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[-1])


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The plant FMU, built once per test session."""
    from plant_fmu.build import build_fmu

    return build_fmu(tmp_path_factory.mktemp("fmu") / "PneumaticCylinder.fmu")
