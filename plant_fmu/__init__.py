"""Pneumatic cylinder plant: physics core, parameters and an FMI 2.0 co-simulation FMU.

Importing this package is cheap on purpose (the FMU's resources carry a copy of
it); the compiled core lives in :mod:`plant_fmu.core`, the parameters in
:mod:`plant_fmu.params`, the FMU build in :mod:`plant_fmu.build`.
"""

__version__ = "0.1.0"
