"""Which columns or fields of a log hold time, input and output, and reading logs by them."""

from __future__ import annotations

from dataclasses import dataclass

from fdi_audit.errors import SelectorError
from fdi_audit.logs import LogData, read_log


@dataclass(frozen=True)
class Selectors:
    """Which columns/fields hold time, input and output, and how to read the time."""

    time: str | None = "t"
    input: str = "u"
    output: str = "y"
    time_unit: str = "s"
    sample_time: float | None = None

    def __post_init__(self):
        if self.input.strip() == self.output.strip():
            raise SelectorError(f"--input and --output both pick {self.input!r}; the input u and output y must "
                                "be different columns or fields (see `fdi-audit inspect`)")


def read_logs(paths: list[str], selectors: Selectors) -> list[LogData]:
    return [read_log(p, **read_args(selectors)) for p in paths]


def read_args(selectors: Selectors) -> dict:
    return dict(time_col=selectors.time, input_col=selectors.input, output_col=selectors.output,
                time_unit=selectors.time_unit, sample_time=selectors.sample_time)
