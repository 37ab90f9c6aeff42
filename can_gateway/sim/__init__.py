"""Physical simulator of a wheel loader and its drivers in the truck-loading (Y) cycle.

The paper's measurements are not public; this package produces the labelled
signals instead. It trains the shipped model, drives the demo and feeds the
tests. Layers, each in its own module:

- driver.py: driver profiles and the Y-cycle planner; its docstring defines
  exactly where each phase label begins and ends;
- machine.py: vectorised physics (longitudinal dynamics, hydrostatic drive,
  boom and bucket hydraulics) with the paper's parameters;
- sensors.py: lag, noise and quantisation to the DBC;
- simulate.py: `simulate()` and its result;
- buslog.py: candump `-L` bus log and truth CSV; player.py: real-time player.
"""

from can_gateway.sim.buslog import read_truth_csv, write_bus_log, write_truth_csv
from can_gateway.sim.driver import DRIVER_PROFILES, PROFILES, DriverProfile
from can_gateway.sim.machine import MATERIALS, SITES, MachineParams
from can_gateway.sim.player import MachinePlayer, endless_cycles
from can_gateway.sim.simulate import CycleInfo, SimulationResult, simulate

__all__ = [
    "DRIVER_PROFILES",
    "MATERIALS",
    "PROFILES",
    "SITES",
    "CycleInfo",
    "DriverProfile",
    "MachineParams",
    "MachinePlayer",
    "SimulationResult",
    "endless_cycles",
    "read_truth_csv",
    "simulate",
    "write_bus_log",
    "write_truth_csv",
]
