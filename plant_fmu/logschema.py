"""The run log's schema, declared once: the columns every time-series log of the project
starts with, their units, and the ones ``pneumatic-plant fit`` needs.

``pneumatic-servo run`` writes exactly :data:`COLUMNS` (``timeseries.csv``,
:meth:`controller.experiment.RunResult.write_csv`); the rig's sample log
(:class:`hil.log.LogRow`, ``pneumatic-hil run`` and ``identify``) starts with them and
adds the raw signals and the timing; ``pneumatic-plant fit`` reads :data:`FIT_COLUMNS`
and :data:`SENSOR_FILTER_COLUMN` by name (:mod:`plant_fmu.fitlog`), so it reads a log of
either. SI units (s, m, m/s, Pa absolute); an empty field is a value the log does not
have (the plant's true state on a real rig, an unknown filter).
"""

from __future__ import annotations

#: Column -> unit, in the order of the log ("" for a count or a 0/1 state).
UNITS: dict[str, str] = {
    "t": "s",  # the run's time k Ts
    "y_ref": "m",  # the reference y_d
    "y": "m",  # measured position (what the controller saw)
    "y_true": "m",  # the plant's position (the measurement on a real rig)
    "ydot_true": "m/s",  # the plant's speed (empty on a real rig)
    "pa": "Pa",  # measured chamber A pressure, absolute
    "pb": "Pa",  # measured chamber B pressure, absolute
    "mode": "",  # 1-based mode of the applied valve states (0: none of the mode set)
    "v1": "",  # valve states applied over [t_k, t_k + Ts): V1 fills A
    "v2": "",  # V2 exhausts A
    "v3": "",  # V3 fills B
    "v4": "",  # V4 exhausts B
    # the cut-off of the first-order filter in front of the logged pa, pb (0: none;
    # empty: unknown), the same in every row, so that fit need not assume the
    # testbed's 95 Hz
    "sensor_filter_hz": "Hz",
}
#: The columns every log starts with, in order.
COLUMNS: tuple[str, ...] = tuple(UNITS)
#: The column that records the pressure sensors' filter.
SENSOR_FILTER_COLUMN = "sensor_filter_hz"
#: What ``pneumatic-plant fit`` needs of a log (read by name, in any order).
FIT_COLUMNS: tuple[str, ...] = ("t", "y", "pa", "pb", "v1", "v2", "v3", "v4")

__all__ = ["COLUMNS", "FIT_COLUMNS", "SENSOR_FILTER_COLUMN", "UNITS"]
