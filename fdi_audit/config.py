"""Every tunable, as frozen and validated dataclasses, loadable from TOML.

Two presets: ``default`` (robust, thresholds derived from the data) and ``paper`` (the
paper's literal set-up: window 100, energy + trace tests, aT = 0.01)."""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from fdi_audit.errors import ConfigError

RESIDUAL_TESTS = ("whiteness", "mean", "energy", "trace", "parameter")


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


@dataclass(frozen=True)
class ModelConfig:
    """ARX structure: na output lags, nb input lags, dead time nk [samples]."""

    na: int = 2
    nb: int = 2
    nk: int = 1

    def __post_init__(self):
        _require(self.na >= 0 and self.nb >= 1 and self.nk >= 0,
                 "model orders need na >= 0, nb >= 1, nk >= 0 (the paper: na = nb = 2, nk = 1)")
        _require(self.na + self.nb <= 20, "na + nb must be at most 20")

    @property
    def dim(self) -> int:
        return self.na + self.nb


@dataclass(frozen=True)
class EstimatorConfig:
    """Recursive estimator: "auto" (default: SRIV under sensor noise, RLS under equation
    error, decided from the data), "rls" (the paper), "els" (extended least squares, ARMAX
    with ``nc`` noise coefficients; None = na, which covers white sensor noise, C = A),
    "iv", "sriv" or "kalman" (filterpy, random-walk parameters with variance
    ``process_noise`` per sample, in units of the noise variance). ``p0``: P := p0 I at
    start and at every reset. ``forgetting``: exponential forgetting factor lambda in
    (0, 1]; 1 = none (the paper's choice)."""

    name: str = "auto"
    p0: float = 1000.0
    forgetting: float = 1.0
    process_noise: float = 0.0
    nc: int | None = None

    def __post_init__(self):
        _require(self.nc is None or (type(self.nc) is int and 0 <= self.nc <= 10),
                 "nc (els noise order) must be a whole number in 0..10, or omitted for nc = na")
        _require(self.process_noise >= 0, "process_noise (kalman) must be >= 0")
        _require(self.p0 > 0, "estimator p0 must be positive (e.g. 1000)")
        _require(0 < self.forgetting <= 1, "forgetting factor must be in (0, 1]; 1 turns it off")


@dataclass(frozen=True)
class DetectionConfig:
    """Moving-window transition-zone detector.

    ``window``: N samples. ``lags``: M for the whiteness test. ``tests``: enabled tests out of
    whiteness, mean, energy, trace, parameter. ``energy_threshold`` aT and ``trace_threshold``
    aP: absolute numbers, or None to derive them from the data (energy: chi-square bound on
    the residual variance seen while converged; trace: trace of one window's inverse
    information). ``parameter_alpha``: per-sample false-alarm probability of the parameter
    test (F test of the window's least-squares estimate against the running estimate),
    split evenly over ``parameter_scales``: window lengths in multiples of N, so that a small
    change one window cannot resolve is resolved by a longer one.
    ``commit_lag``: samples a pattern waits before it is classified, so that a pattern
    straddling an undetected change is dropped; None = two windows."""

    window: int = 150
    lags: int = 10
    tests: tuple[str, ...] = ("parameter", "trace")
    whiteness_z: float = 1.96
    mean_z: float = 1.96
    energy_threshold: float | None = None
    energy_alpha: float = 1e-6
    trace_threshold: float | None = None
    parameter_alpha: float = 1e-5
    parameter_scales: tuple[int, ...] = (1, 2)
    commit_lag: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "tests", tuple(self.tests))
        object.__setattr__(self, "parameter_scales", tuple(self.parameter_scales))
        scales = self.parameter_scales
        _require(bool(scales) and scales[0] == 1 and all(int(s) == s for s in scales)
                 and list(scales) == sorted(set(scales)),
                 "parameter_scales must be increasing whole multiples of the window starting at 1, e.g. [1, 2]")
        _require(self.window >= 10, "window must be at least 10 samples (the paper: 100)")
        _require(1 <= self.lags < self.window, "lags M must be in 1..window-1 (e.g. 10)")
        unknown = [t for t in self.tests if t not in RESIDUAL_TESTS]
        _require(not unknown, f"unknown detection test(s) {', '.join(unknown)}; "
                              f"choose from {', '.join(RESIDUAL_TESTS)}")
        _require(bool(self.tests), f"enable at least one detection test of {', '.join(RESIDUAL_TESTS)}")
        _require(self.whiteness_z > 0 and self.mean_z > 0, "z thresholds must be positive (1.96 = 95 %)")
        for name in ("energy_threshold", "trace_threshold"):
            value = getattr(self, name)
            _require(value is None or value > 0, f"{name} must be positive, or omitted to derive it from the data")
        for name in ("parameter_alpha", "energy_alpha"):
            _require(0 < getattr(self, name) < 0.5, f"{name} must be in (0, 0.5), e.g. 1e-6")
        _require(self.commit_lag is None or self.commit_lag >= 0, "commit_lag must be >= 0 samples")

    @property
    def lag(self) -> int:
        return 2 * self.window if self.commit_lag is None else self.commit_lag


@dataclass(frozen=True)
class ClusteringConfig:
    """Decision-directed clustering (paper eq. 8-13).

    ``accept`` A and ``new`` B: thresholds on the squared Mahalanobis distance Q; None =
    chi-square quantiles at ``accept_alpha`` / ``new_alpha`` with dim(theta) degrees of
    freedom (eq. 14). ``r0``: covariance of a new cluster, a scalar times I, or None = the
    founding pattern's own covariance lambda (Phi' Phi)^-1. ``floor``: a cluster's
    covariance never shrinks below floor * its R0 (keeps recurring faults recognisable).
    ``max_condition``: a pattern covariance's largest over smallest eigenvalue is capped at
    this (its best-known directions are not trusted beyond 1 / sqrt of it of the worst)."""

    accept: float | None = None
    new: float | None = None
    accept_alpha: float = 1e-3
    new_alpha: float = 1e-15
    r0: float | None = None
    floor: float = 1.0
    max_condition: float = 1e4

    def __post_init__(self):
        if self.accept is not None and self.new is not None:
            _require(0 < self.accept < self.new, "clustering thresholds need 0 < accept (A) < new (B)")
        _require(0 < self.new_alpha < self.accept_alpha < 0.5,
                 "clustering needs 0 < new_alpha < accept_alpha < 0.5")
        _require(self.r0 is None or self.r0 > 0, "r0 must be positive, or omitted to derive it from the data")
        _require(0 < self.floor <= 1, "floor must be in (0, 1]")
        _require(self.max_condition >= 1, "max_condition must be at least 1 (e.g. 1e4)")


@dataclass(frozen=True)
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    clustering: ClusteringConfig = field(default_factory=ClusteringConfig)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["detection"]["tests"] = list(self.detection.tests)
        out["detection"]["parameter_scales"] = list(self.detection.parameter_scales)
        return out

    def with_overrides(self, section: str, **values: Any) -> "Config":
        """Replace fields of one section, ignoring values that are None."""
        values = {k: v for k, v in values.items() if v is not None}
        if not values:
            return self
        try:
            return replace(self, **{section: replace(getattr(self, section), **values)})
        except TypeError as err:
            raise ConfigError(f"bad [{section}] setting: {err}") from None


PRESETS = {
    "default": Config(),
    "paper": Config(estimator=EstimatorConfig(name="rls"),
                    detection=DetectionConfig(window=100, tests=("energy", "trace"),
                                              energy_threshold=0.01, parameter_scales=(1,))),
}


def load_config(path: str | Path | None = None, preset: str = "default") -> Config:
    """Start from ``preset`` (or the file's top-level ``preset = "..."``) and apply the
    file's [model], [estimator], [detection] and [clustering] sections, if a file is given."""
    data: dict = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"config file {path} not found; check the --config path") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ConfigError(f"config file {path} is not valid TOML: {err}") from None
        preset = data.pop("preset", preset)
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    config = PRESETS[preset]
    sections = {f.name for f in fields(Config)}
    for section, values in data.items():
        if section not in sections or not isinstance(values, dict):
            raise ConfigError(f"{path}: unknown section [{section}]; use {', '.join(sorted(sections))}")
        known = {f.name for f in fields(getattr(config, section))}
        unknown = set(values) - known
        if unknown:
            raise ConfigError(f"{path}: unknown key(s) {', '.join(sorted(unknown))} in [{section}]; "
                              f"known: {', '.join(sorted(known))}")
        config = config.with_overrides(section, **values)
    return config
