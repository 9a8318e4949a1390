"""Hardware-in-the-loop bridge: the controllers on the NI DAQ rig or a virtual rig at 1 kHz.

Modules: :mod:`hil.config` (rig TOML, testbed defaults), :mod:`hil.daq` (raw-signal
interface), :mod:`hil.nidaq` (NI card through nidaqmx 1.7; its strict test double of nidaqmx is
``tests/nidaq_double.py``), :mod:`hil.virtual` (the plant behind raw signals),
:mod:`hil.bridge` (the Plant protocol on a rig: wiring only), :mod:`hil.scaling`
(raw <-> SI), :mod:`hil.safety` (pure safety logic), :mod:`hil.clock` (time sources,
pacer, sample clocks), :mod:`hil.timing` (timing statistics), :mod:`hil.watchdog`,
:mod:`hil.signals` (stop requests: signals, a closed standard output), :mod:`hil.rt`
(Linux real-time tuning), :mod:`hil.log` (streamed ``timeseries.csv``),
:mod:`hil.session` (what ``run`` and ``identify`` share: inputs, DAQ, exit status),
:mod:`hil.cli` (``pneumatic-hil``). See docs/hil.md.
"""
