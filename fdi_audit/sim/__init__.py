"""Plant simulators: the paper's DC-motor position servo and a mass-spring-damper."""

from fdi_audit.sim.discrete import discretise, true_arx
from fdi_audit.sim.faults import FAULTS, PLANTS, Condition, Plant, get_plant, parse_schedule
from fdi_audit.sim.msd import MassSpringDamperParams
from fdi_audit.sim.servo import ServoParams
from fdi_audit.sim.simulate import SimResult, simulate

__all__ = [
    "FAULTS", "PLANTS", "Condition", "MassSpringDamperParams", "Plant", "ServoParams",
    "SimResult", "discretise", "get_plant", "parse_schedule", "simulate", "true_arx",
]
