"""Physical simulator of a wheel loader and its drivers in the truck-loading (Y) cycle.

The paper's measurements are not public; this package produces the labelled
signals instead. It trains the shipped model, drives the demo and feeds the
tests. Layers, each in its own module:

- driver.py: driver profiles and the Y-cycle planner; its docstring defines
  exactly where each phase label begins and ends;
- machine.py: vectorised physics (longitudinal dynamics, hydrostatic drive,
  boom and bucket hydraulics) with the paper's parameters;
- sensors.py: lag, noise and quantisation to the DBC;
- simulate.py: `simulate()` (the classic profile) and `simulate_domain()`, and their result;
- domains.py: the axes of domain randomisation (machine classes, sensor setups,
  sites, cycle variants) as data, and `Domain`; splits.py: held-out splits;
- buslog.py: candump `-L` bus log and truth CSV; player.py: real-time player.
"""

from can_gateway.sim.buslog import read_truth_csv, write_bus_log, write_truth_csv
from can_gateway.sim.domains import AXES, Domain, draw_machine, draw_sensors, random_domain
from can_gateway.sim.driver import ALL_DRIVERS, DRIVER_PROFILES, PROFILES, DriverProfile
from can_gateway.sim.machine import MATERIALS, SITES, MachineParams
from can_gateway.sim.player import MachinePlayer, endless_cycles
from can_gateway.sim.simulate import CycleInfo, SimulationResult, simulate, simulate_domain
from can_gateway.sim.splits import DomainRun, DomainSplit, SplitError, check_split, leave_out_split

__all__ = [
    "ALL_DRIVERS",
    "AXES",
    "DRIVER_PROFILES",
    "MATERIALS",
    "PROFILES",
    "SITES",
    "CycleInfo",
    "Domain",
    "DomainRun",
    "DomainSplit",
    "SplitError",
    "check_split",
    "draw_machine",
    "draw_sensors",
    "leave_out_split",
    "random_domain",
    "simulate_domain",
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
