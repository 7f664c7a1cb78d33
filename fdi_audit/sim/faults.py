"""Plants and their faults by name, and the schedule syntax ``nominal:30,high-friction:30``
(an item's input may be changed from the PRBS: ``nominal@hold:10``, ``nominal@sine=4:20``)."""

from __future__ import annotations

from dataclasses import dataclass

from fdi_audit.errors import ScheduleError
from fdi_audit.sim.msd import MSD_FAULTS, MassSpringDamperParams
from fdi_audit.sim.servo import SERVO_ALIASES, SERVO_FAULTS, ServoParams


@dataclass(frozen=True)
class Plant:
    """A simulated plant: default parameters, named faults (parameter overrides), aliases."""

    name: str
    params: object
    faults: dict[str, dict[str, float]]
    aliases: dict[str, str]
    sample_time: float


PLANTS = {
    "servo": Plant("servo", ServoParams(), SERVO_FAULTS, SERVO_ALIASES, 0.02),
    "msd": Plant("msd", MassSpringDamperParams(), MSD_FAULTS, {}, 0.05),
}
FAULTS = SERVO_FAULTS


def get_plant(name: str) -> Plant:
    try:
        return PLANTS[name]
    except KeyError:
        raise ScheduleError(f"unknown plant {name!r}; choose from {', '.join(PLANTS)}") from None


@dataclass(frozen=True)
class Condition:
    """One stretch of a schedule: ``name`` as written, resolved overrides, duration [s] and
    the input: "prbs" (the default), "hold" (the last input value held) or "sine=PERIOD"
    (one sinusoid of PERIOD seconds with the PRBS's variance)."""

    name: str
    overrides: tuple[tuple[str, float], ...]
    duration: float
    input: str = "prbs"


def parse_input(text: str, item: str) -> str:
    """``hold``, ``prbs`` or ``sine=PERIOD`` (PERIOD > 0 s) after the ``@`` of ``item``."""
    kind, _, period = text.strip().partition("=")
    if kind in ("prbs", "hold") and not period:
        return kind
    if kind == "sine":
        try:
            if float(period) > 0:
                return f"sine={float(period):g}"
        except ValueError:
            pass
    raise ScheduleError(f"input {text!r} in {item!r} must be prbs, hold or sine=PERIOD "
                        "(seconds > 0), e.g. nominal@hold:10 or nominal@sine=4:20")


def resolve_condition(token: str, plant: Plant = PLANTS["servo"]) -> tuple[str, dict[str, float]]:
    """``high-friction``, ``c``, ``F=0.003``, ``c+J=6e-4`` or ``J*2`` (a factor on
    ``plant.params``) -> (canonical name, overrides)."""
    names_of = plant.params.names()
    overrides: dict[str, float] = {}
    names = []
    for part in token.split("+"):
        part = part.strip()
        op = "*" if "*" in part and "=" not in part else "=" if "=" in part else None
        if op:
            key, _, text = (x.strip() for x in part.partition(op))
            if key not in names_of:
                raise ScheduleError(
                    f"unknown {plant.name} parameter {key!r} in {token!r}; use one of "
                    f"{', '.join(names_of)}")
            try:
                number = float(text)
            except ValueError:
                what = "factor of" if op == "*" else "parameter"
                raise ScheduleError(f"{what} {key} in {token!r} needs a number, got {text!r}") from None
            overrides[key] = getattr(plant.params, key) * number if op == "*" else number
            names.append(f"{key}{op}{number if op == '*' else overrides[key]:g}")
        else:
            name = plant.aliases.get(part, part)
            if name not in plant.faults:
                aliases = f" (aliases {', '.join(plant.aliases)})" if plant.aliases else ""
                raise ScheduleError(
                    f"unknown {plant.name} condition {part!r}; use one of "
                    f"{', '.join(plant.faults)}{aliases} or a parameter override such as "
                    f"{names_of[0]}=2.0")
            overrides.update(plant.faults[name])
            names.append(name)
    return "+".join(names), overrides


def parse_overrides(items: list[str], plant: Plant = PLANTS["servo"]) -> dict[str, float]:
    """``["La=0.01", "J=6e-4"]`` -> {"La": 0.01, "J": 0.0006}; only parameter overrides."""
    overrides: dict[str, float] = {}
    for item in items:
        if "=" not in item:
            raise ScheduleError(f"--set needs KEY=VALUE, e.g. --set La=0.01; got {item!r}")
        overrides.update(resolve_condition(item, plant)[1])
    return overrides


def parse_schedule(text: str, plant: Plant = PLANTS["servo"]) -> list[Condition]:
    """Parse ``COND[@INPUT]:SECONDS[,...]`` into conditions, in order (INPUT: ``parse_input``)."""
    conditions = []
    for item in text.split(","):
        token, sep, seconds = item.strip().rpartition(":")
        if not sep or not token:
            raise ScheduleError(
                f"schedule item {item.strip()!r} needs the form CONDITION:SECONDS, "
                "e.g. nominal:30,high-friction:30 (nominal@hold:10 holds the input)")
        try:
            duration = float(seconds)
        except ValueError:
            raise ScheduleError(f"duration {seconds!r} in {item.strip()!r} is not a number of seconds") from None
        if not duration > 0:
            raise ScheduleError(f"duration in {item.strip()!r} must be positive")
        token, at, input_ = token.partition("@")
        input_ = parse_input(input_, item.strip()) if at else "prbs"
        name, overrides = resolve_condition(token, plant)
        conditions.append(Condition(name, tuple(sorted(overrides.items())), duration, input_))
    return conditions
