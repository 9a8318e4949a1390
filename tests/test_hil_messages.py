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
