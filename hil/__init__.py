"""Hardware-in-the-loop bridge: the controllers on the NI DAQ rig or a virtual rig at 1 kHz.

Modules: :mod:`hil.config` (rig TOML, testbed defaults), :mod:`hil.daq` (raw-signal
interface), :mod:`hil.nidaq` (NI card through nidaqmx 1.7), :mod:`hil.nidaq_double`
(strict test double of nidaqmx), :mod:`hil.virtual` (the plant behind raw signals),
:mod:`hil.bridge` (Plant protocol, pacing, safety, watchdog), :mod:`hil.rt` (Linux
real-time tuning, pacer), :mod:`hil.log` (streamed ``timeseries.csv``),
:mod:`hil.cli` (``pneumatic-hil``). See docs/hil.md.
"""
