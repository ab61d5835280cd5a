"""fjrtune: tune flexible-joint robot joint controllers directly from measured FRF data.

The names a script or a notebook needs, from one place::

    import fjrtune

    frf = fjrtune.FRFData.from_csv("joint3.csv")
    result = fjrtune.design(frf, fjrtune.DesignOptions(spec=fjrtune.Spec(gm=2.0, pm_deg=30.0)))
    print(result.zeta_rad_s, result.controller)

The packages behind it: :mod:`fjrtune.solver` (FRF data, specs, controllers, synthesis,
analysis), :mod:`fjrtune.robot` (the simulated Panda), :mod:`fjrtune.app` (dashboard and command
line). Everything not listed in ``__all__`` is internal and may change.
"""

from importlib.metadata import PackageNotFoundError, version as _version

from fjrtune.solver.analysis import ConfigAnalysis, analyze
from fjrtune.solver.controller import Controller, Structure
from fjrtune.solver.coupled import CoupledCheck, check_decentralized
from fjrtune.solver.design import Design, DesignError, DesignOptions, DesignPreview, design
from fjrtune.solver.frf import FRFConfig, FRFData
from fjrtune.solver.frf_matrix import FRFMatrixConfig, FRFMatrixData
from fjrtune.solver.gains import Gains, read_gains, write_gains
from fjrtune.solver.interop import frf_from_control, frf_to_control, from_control, to_control
from fjrtune.solver.specs import Spec
from fjrtune.solver.result import Status
from fjrtune.solver.scheduled import ScheduledController
from fjrtune.solver.scheduled_design import ScheduledDesign, design_scheduled

try:
    __version__ = _version("fjrtune")
except PackageNotFoundError:  # run from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = [
    "__version__",
    # data
    "FRFData", "FRFConfig", "FRFMatrixData", "FRFMatrixConfig",
    # what to design, and how
    "Spec", "Structure", "DesignOptions",
    # designing and judging
    "design", "Design", "DesignPreview", "DesignError", "Status", "Controller", "analyze", "ConfigAnalysis",
    # gain scheduling on theta
    "design_scheduled", "ScheduledDesign", "ScheduledController",
    # the whole arm: all joint loops closed together on matrix data
    "check_decentralized", "CoupledCheck",
    # files
    "Gains", "read_gains", "write_gains",
    # python-control
    "to_control", "from_control", "frf_to_control", "frf_from_control",
]
