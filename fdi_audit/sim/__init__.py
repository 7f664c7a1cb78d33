"""DC-motor position servo simulator (the paper's demonstration plant)."""

from fdi_audit.sim.faults import FAULTS, parse_schedule, Condition
from fdi_audit.sim.servo import ServoParams, discretise, true_arx
from fdi_audit.sim.simulate import SimResult, simulate

__all__ = [
    "FAULTS", "Condition", "ServoParams", "SimResult", "discretise", "parse_schedule",
    "simulate", "true_arx",
]
