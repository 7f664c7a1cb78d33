"""The paper's faults by name, and the schedule syntax ``nominal:30,high-friction:30``."""

from __future__ import annotations

from dataclasses import dataclass

from fdi_audit.errors import ScheduleError
from fdi_audit.sim.servo import ServoParams

#: Paper section 4: (a) no speed feedback, (b) Ra 3.2 -> 1.6 ohm, (c) F 0.001 -> 0.005.
FAULTS: dict[str, dict[str, float]] = {
    "nominal": {},
    "no-speed-feedback": {"K2": 0.0},
    "low-armature-resistance": {"Ra": 1.6},
    "high-friction": {"F": 0.005},
}
ALIASES = {"a": "no-speed-feedback", "b": "low-armature-resistance", "c": "high-friction"}


@dataclass(frozen=True)
class Condition:
    """One stretch of a schedule: ``name`` as written, resolved overrides, duration [s]."""

    name: str
    overrides: tuple[tuple[str, float], ...]
    duration: float


def resolve_condition(token: str) -> tuple[str, dict[str, float]]:
    """``high-friction``, ``c``, ``F=0.003`` or ``c+J=6e-4`` -> (canonical name, overrides)."""
    overrides: dict[str, float] = {}
    names = []
    for part in token.split("+"):
        part = part.strip()
        if "=" in part:
            key, _, value = part.partition("=")
            key = key.strip()
            if key not in ServoParams.names():
                raise ScheduleError(
                    f"unknown servo parameter {key!r} in {token!r}; use one of "
                    f"{', '.join(ServoParams.names())}")
            try:
                overrides[key] = float(value)
            except ValueError:
                raise ScheduleError(f"parameter {key} in {token!r} needs a number, got {value!r}") from None
            names.append(f"{key}={overrides[key]:g}")
        else:
            name = ALIASES.get(part, part)
            if name not in FAULTS:
                raise ScheduleError(
                    f"unknown condition {part!r}; use one of {', '.join(FAULTS)} "
                    f"(aliases a, b, c) or a parameter override such as F=0.003")
            overrides.update(FAULTS[name])
            names.append(name)
    return "+".join(names), overrides


def parse_overrides(items: list[str]) -> dict[str, float]:
    """``["La=0.01", "J=6e-4"]`` -> {"La": 0.01, "J": 0.0006}; only parameter overrides."""
    overrides: dict[str, float] = {}
    for item in items:
        if "=" not in item:
            raise ScheduleError(f"--set needs KEY=VALUE, e.g. --set La=0.01; got {item!r}")
        overrides.update(resolve_condition(item)[1])
    return overrides


def parse_schedule(text: str) -> list[Condition]:
    """Parse ``COND:SECONDS[,COND:SECONDS...]`` into conditions, in order."""
    conditions = []
    for item in text.split(","):
        token, sep, seconds = item.strip().rpartition(":")
        if not sep or not token:
            raise ScheduleError(
                f"schedule item {item.strip()!r} needs the form CONDITION:SECONDS, "
                "e.g. nominal:30,high-friction:30")
        try:
            duration = float(seconds)
        except ValueError:
            raise ScheduleError(f"duration {seconds!r} in {item.strip()!r} is not a number of seconds") from None
        if not duration > 0:
            raise ScheduleError(f"duration in {item.strip()!r} must be positive")
        name, overrides = resolve_condition(token)
        conditions.append(Condition(name, tuple(sorted(overrides.items())), duration))
    return conditions
