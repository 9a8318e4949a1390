"""The plant's physics, one import: a facade over the modules that hold it.

The physics lives in pure numba-compiled functions, one module per concern (SI
units; equation numbers from Section 2 of the paper):

* :mod:`plant_fmu.layout` -- parameter (``P_*``), state (``X_*``) and output
  (``AUX_*``) vector layouts, status codes;
* :mod:`plant_fmu.flow` -- valve flow laws (12)-(17) and chamber inflows (10)-(11);
* :mod:`plant_fmu.friction` -- Stribeck friction with stiction (19) and its regimes;
* :mod:`plant_fmu.dynamics` -- adiabatic chambers (2)-(9) and Newton's law (18);
* :mod:`plant_fmu.valves` -- the valve delays' command history (12)-(15);
* :mod:`plant_fmu.integrator` -- RK4 with frozen regimes and located events, one
  communication step, the in-process fast path :func:`simulate`.

The FMU slave (through :mod:`plant_fmu.model`), the in-process backends and the
controllers' predictor (:mod:`controller.search`) all use these functions: the
integrator and the predictor evaluate the same :func:`chamber_inflows`,
:func:`pressure_rates` and :func:`acceleration_in_regime`. The build copies the whole
runtime package into the FMU (``plant_fmu.build.RUNTIME_MODULES``).
"""

from __future__ import annotations

# each room declares its public names once (its __all__); this facade re-exports them
from . import dynamics, flow, friction, integrator, layout, valves
from .dynamics import *
from .flow import *
from .friction import *
from .integrator import *
from .layout import *
from .valves import *

__all__ = [name for room in (layout, flow, friction, dynamics, valves, integrator)
           for name in room.__all__]
