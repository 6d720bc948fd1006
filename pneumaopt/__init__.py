"""pneumaopt — workbench for pneumatic position servos with on/off solenoid valves.

The core package: plant parameter sets and symbolic CasADi models, valve timing, the simulator,
logs, metrics, scenarios and the command line.  ``identification`` and ``tuning`` build on it.
"""
__version__ = "0.1.0"

from .errors import ConfigError, DataError, LogError, ModelError, PneumaOptError, SolverError  # noqa: E402
from .params import load_plant, read_plant  # noqa: E402

__all__ = ["__version__", "PneumaOptError", "DataError", "ConfigError", "LogError", "ModelError",
           "SolverError", "load_plant", "read_plant"]
