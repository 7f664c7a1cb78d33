"""Every tunable, as frozen and validated dataclasses, loadable from TOML.

Two presets: ``default`` (robust, thresholds derived from the data) and ``paper`` (the
paper's literal set-up: window 100, energy + trace tests, aT = 0.01, causal segmentation)."""

from __future__ import annotations

import math
import numbers
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, ClassVar

from fdi_audit.errors import ConfigError
from fdi_audit.logs.regular_file import NotRegularFile, open_regular

RESIDUAL_TESTS = ("whiteness", "mean", "energy", "trace", "parameter")
#: the window estimate's covariance: its formula, or scaled by the spread of the tiles
SPREADS = ("tiles", "formula")
#: the estimators stage 1 runs (``stage1.tracker.KINDS`` gives each its recursion in the C loop)
ESTIMATOR_NAMES = ("auto", "rls", "els", "iv", "sriv", "kalman")
#: the longest window [samples]: its buffers are allocated before the log's length is known
MAX_WINDOW = 1_000_000
MAX_DEAD_TIME = 10_000
MAX_CONFIG_BYTES = 1 << 20


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def _interval(low, high, low_open: bool, high_open: bool, whole: bool) -> str:
    """'in 10..1000000', 'in (0, 1]', '> 0', '>= 0': the allowed range in words."""
    if high is None:
        return f"{'>' if low_open else '>='} {low:g}"
    if whole:
        return f"in {low}..{high}"
    return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def _check_number(cfg, name: str, low=None, high=None, *, whole: bool = False, low_open: bool = False,
                  high_open: bool = False, optional: bool = False, hint: str = "") -> None:
    """Check field ``name`` of the frozen dataclass ``cfg``: a finite int (``whole``) or real
    number (never a bool, which Python counts as an int) in the range; store it as int or
    float. ``optional``: None is allowed too."""
    value = getattr(cfg, name)
    if value is None and optional:
        return
    kind = "a whole number" if whole else "a number"
    allowed = f"{kind} {_interval(low, high, low_open, high_open, whole)}" if low is not None else kind
    if optional:
        allowed += ", or omitted"
    message = f"[{cfg.section}] {name} must be {allowed}{hint}, not {value!r}"
    ok = not isinstance(value, bool) and isinstance(value, numbers.Integral if whole else numbers.Real)
    try:
        number = (int if whole else float)(value) if ok else None
    except (OverflowError, ValueError):
        number = None
    _require(number is not None and math.isfinite(number), message)
    _require(low is None or (number > low if low_open else number >= low), message)
    _require(high is None or (number < high if high_open else number <= high), message)
    object.__setattr__(cfg, name, number)


def _check_names(cfg, name: str, choices: tuple[str, ...]) -> tuple[str, ...]:
    """Field ``name`` of ``cfg``: a list of distinct names out of ``choices``, as a tuple."""
    value = getattr(cfg, name)
    where = f"[{cfg.section}] {name}"
    _require(isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value),
             f"{where} must be a list of names out of {', '.join(choices)}, e.g. [\"{choices[-1]}\"], "
             f"not {value!r}")
    unknown = [v for v in value if v not in choices]
    _require(not unknown, f"unknown {where} {', '.join(map(repr, unknown))}; choose from {', '.join(choices)}")
    twice = sorted({v for v in value if value.count(v) > 1})
    _require(not twice, f"{where} lists {', '.join(twice)} more than once")
    return tuple(value)


@dataclass(frozen=True)
class ModelConfig:
    """ARX structure: na output lags, nb input lags, dead time nk [samples]. ``auto``: the
    analysis chooses (na, nb, nk) from the head of the first log before stage 1 starts
    (``stage1.structure``; a registry system keeps the structure it was created with), and
    the config it reports holds the chosen structure with ``auto`` still true."""

    section: ClassVar[str] = "model"
    na: int = 2
    nb: int = 2
    nk: int = 1
    auto: bool = False

    def __post_init__(self):
        _require(isinstance(self.auto, bool), f"[model] auto must be true or false, not {self.auto!r}")
        paper = " (the paper: na = nb = 2, nk = 1)"
        _check_number(self, "na", 0, 20, whole=True, hint=paper)
        _check_number(self, "nb", 1, 20, whole=True, hint=paper)
        _check_number(self, "nk", 0, MAX_DEAD_TIME, whole=True, hint=" samples of dead time")
        _require(self.na + self.nb <= 20, f"[model] na + nb must be at most 20, not {self.na + self.nb}")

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

    section: ClassVar[str] = "estimator"
    name: str = "auto"
    p0: float = 1000.0
    forgetting: float = 1.0
    process_noise: float = 0.0
    nc: int | None = None

    def __post_init__(self):
        _require(self.name in ESTIMATOR_NAMES,
                 f"unknown [estimator] name {self.name!r}; choose from {', '.join(ESTIMATOR_NAMES)}")
        _check_number(self, "p0", 0, low_open=True, hint=" (e.g. 1000)")
        _check_number(self, "forgetting", 0, 1, low_open=True, hint="; 1 turns it off")
        _check_number(self, "process_noise", 0, hint=" (kalman)")
        _check_number(self, "nc", 0, 10, whole=True, optional=True, hint=" for nc = na (els noise order)")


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
    straddling an undetected change is dropped; None = two windows. ``spread``: the window
    estimate's covariance, "formula" (lambda (Z'Phi)^-1 Z'Z (Z'Phi)^-T: white residuals
    around an exact ARX model, the paper's assumption) or "tiles" (the parameter test's
    thresholds scaled by how far consecutive disjoint window estimates really spread against
    it: honest when the residuals are coloured or the model is a little wrong)."""

    section: ClassVar[str] = "detection"
    window: int = 150
    lags: int = 10
    tests: tuple[str, ...] = ("parameter", "trace")
    whiteness_z: float = 1.96
    mean_z: float = 1.96
    energy_threshold: float | None = None
    energy_alpha: float = 1e-6
    trace_threshold: float | None = None
    parameter_alpha: float = 1e-4
    parameter_scales: tuple[int, ...] = (1, 2)
    commit_lag: int | None = None
    spread: str = "tiles"

    def __post_init__(self):
        _require(self.spread in SPREADS, f"unknown [detection] spread {self.spread!r}; choose from {', '.join(SPREADS)}")
        _check_number(self, "window", 10, MAX_WINDOW, whole=True, hint=" samples (the paper: 100)")
        _check_number(self, "lags", 1, self.window - 1, whole=True, hint=" (below the window; e.g. 10)")
        object.__setattr__(self, "tests", _check_names(self, "tests", RESIDUAL_TESTS))
        _require(bool(self.tests), f"[detection] tests: enable at least one of {', '.join(RESIDUAL_TESTS)}")
        self._check_scales()
        for name in ("whiteness_z", "mean_z"):
            _check_number(self, name, 0, low_open=True, hint=" (1.96 = 95 %)")
        for name in ("energy_threshold", "trace_threshold"):
            _check_number(self, name, 0, low_open=True, optional=True, hint=" to derive it from the data")
        for name in ("parameter_alpha", "energy_alpha"):
            _check_number(self, name, 0, 0.5, low_open=True, high_open=True, hint=", e.g. 1e-6")
        _check_number(self, "commit_lag", 0, 100 * MAX_WINDOW, whole=True, optional=True,
                      hint=" for two windows (in samples)")

    def _check_scales(self) -> None:
        scales = self.parameter_scales
        message = ("[detection] parameter_scales must be increasing whole multiples of the window "
                   f"starting at 1, e.g. [1, 2], not {scales!r}")
        _require(isinstance(scales, (list, tuple)) and bool(scales), message)
        _require(all(isinstance(s, numbers.Integral) and not isinstance(s, bool) for s in scales), message)
        scales = tuple(int(s) for s in scales)
        _require(scales[0] == 1 and list(scales) == sorted(set(scales)), message)
        _require(scales[-1] * self.window <= 10 * MAX_WINDOW,
                 f"[detection] the longest parameter-test window, max(parameter_scales) * window = "
                 f"{scales[-1] * self.window}, must be at most {10 * MAX_WINDOW} samples")
        object.__setattr__(self, "parameter_scales", scales)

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

    section: ClassVar[str] = "clustering"
    accept: float | None = None
    new: float | None = None
    accept_alpha: float = 1e-3
    new_alpha: float = 1e-15
    r0: float | None = None
    floor: float = 1.0
    max_condition: float = 1e4

    def __post_init__(self):
        derived = " to derive it from accept_alpha / new_alpha"
        _check_number(self, "accept", 0, low_open=True, optional=True, hint=derived)
        _check_number(self, "new", 0, low_open=True, optional=True, hint=derived)
        if self.accept is not None and self.new is not None:
            _require(self.accept < self.new, "[clustering] thresholds need 0 < accept (A) < new (B), "
                                             f"not accept = {self.accept:g}, new = {self.new:g}")
        for name in ("accept_alpha", "new_alpha"):
            _check_number(self, name, 0, 0.5, low_open=True, high_open=True)
        _require(self.new_alpha < self.accept_alpha, "[clustering] needs 0 < new_alpha < accept_alpha < 0.5, "
                 f"not new_alpha = {self.new_alpha:g}, accept_alpha = {self.accept_alpha:g}")
        _check_number(self, "r0", 0, low_open=True, optional=True, hint=" to derive it from the data")
        _check_number(self, "floor", 0, 1, low_open=True)
        _check_number(self, "max_condition", 1, hint=" (e.g. 1e4)")


@dataclass(frozen=True)
class SegmentationConfig:
    """``two_sided``: use the whole log (``offline``): each change located between the
    models of the stretches on both sides, with a confidence interval at ``level``, and the
    start-up zone classified from the first sample the model explains; false: stage 1's
    causal zones as they are (the paper's online method)."""

    section: ClassVar[str] = "segmentation"
    two_sided: bool = True
    level: float = 0.95

    def __post_init__(self):
        _require(isinstance(self.two_sided, bool),
                 f"[segmentation] two_sided must be true or false, not {self.two_sided!r}")
        _check_number(self, "level", 0, 1, low_open=True, high_open=True, hint=" (0.95 = 95 %)")


@dataclass(frozen=True)
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    clustering: ClusteringConfig = field(default_factory=ClusteringConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)

    def __post_init__(self):
        lag = max(self.model.na, self.model.nk + self.model.nb - 1)
        _require(lag < self.detection.window,
                 f"the model's longest lag max(na, nk + nb - 1) = {lag} must be shorter than the "
                 f"[detection] window N = {self.detection.window} samples; lengthen the window or shorten nk")

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["detection"]["tests"] = list(self.detection.tests)
        out["detection"]["parameter_scales"] = list(self.detection.parameter_scales)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Config":
        """Inverse of ``as_dict`` (a section missing from ``data`` keeps its defaults)."""
        base = cls()
        return replace(base, **{f.name: type(getattr(base, f.name))(**data[f.name]) for f in fields(cls) if f.name in data})

    def with_overrides(self, section: str, source: str | None = None, **values: Any) -> "Config":
        """Replace fields of one section, ignoring values that are None (``with_settings``)."""
        return self.with_settings({section: values}, source)

    def with_settings(self, settings: dict[str, dict[str, Any]], source: str | None = None) -> "Config":
        """Replace fields of several sections at once, ignoring values that are None; the
        result is checked as a whole (nk against the window). ``source`` (the file, the
        options) leads the message of a ConfigError."""
        sections = {}
        for section, values in settings.items():
            values = {k: v for k, v in values.items() if v is not None}
            if values:
                try:
                    sections[section] = replace(getattr(self, section), **values)
                except TypeError as err:  # a field that does not exist
                    raise ConfigError(f"{source + ': ' if source else ''}bad [{section}] setting: {err}") from None
                except ConfigError as err:
                    raise ConfigError(f"{source}: {err}" if source else str(err)) from None
        if not sections:
            return self
        try:
            return replace(self, **sections)
        except ConfigError as err:
            raise ConfigError(f"{source}: {err}" if source else str(err)) from None


PRESETS = {
    "default": Config(),
    "paper": Config(estimator=EstimatorConfig(name="rls"),
                    detection=DetectionConfig(window=100, tests=("energy", "trace"),
                                              energy_threshold=0.01, parameter_scales=(1,), spread="formula"),
                    segmentation=SegmentationConfig(two_sided=False)),
}


def read_config_file(path: str | Path) -> dict:
    """The TOML table of the config file ``path``; ConfigError (naming the file) if it is
    missing, not a regular file, too large, not UTF-8 or not TOML."""
    where = f"config file {path}"
    try:
        with open_regular(path) as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except NotRegularFile as err:
        raise ConfigError(f"{where} is a directory; pass a TOML file to --config" if err.kind == "a directory"
                          else f"{where} is not a regular file; pass a TOML file to --config") from None
    except FileNotFoundError:
        raise ConfigError(f"{where} not found; check the --config path") from None
    except (OSError, ValueError) as err:  # ValueError: a NUL in the path
        raise ConfigError(f"cannot read {where}: {getattr(err, 'strerror', None) or err}; "
                          "check the --config path") from None
    _require(len(raw) <= MAX_CONFIG_BYTES, f"{where} is larger than {MAX_CONFIG_BYTES >> 20} MiB; "
                                           "a config is a few lines of TOML")
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ConfigError(f"{where} is not UTF-8 text (byte {err.start}); save it as UTF-8 TOML") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{where} is not valid TOML: {err}") from None
    except RecursionError:
        raise ConfigError(f"{where} nests arrays or tables too deeply to be a config; "
                          "a config is a few flat [sections]") from None


def load_config(path: str | Path | None = None, preset: str = "default") -> Config:
    """Start from ``preset`` (or the file's top-level ``preset = "..."``) and apply the
    file's [model], [estimator], [detection], [clustering] and [segmentation] sections, if a
    file is given."""
    data: dict = {}
    where = f"config file {path}"
    if path is not None:
        data = read_config_file(path)
        preset = data.pop("preset", preset)
    if not isinstance(preset, str) or preset not in PRESETS:
        raise ConfigError(f"{where + ': ' if path is not None else ''}unknown preset {preset!r}; "
                          f"choose from {', '.join(PRESETS)}")
    config = PRESETS[preset]
    sections = [f.name for f in fields(Config)]
    for section, values in data.items():  # checked before any is applied
        if section not in sections:
            raise ConfigError(f"{where}: unknown section [{section}]; use {', '.join(f'[{s}]' for s in sections)} "
                              "(and preset = \"default\" or \"paper\" at the top)")
        if not isinstance(values, dict):
            raise ConfigError(f"{where}: {section} must be a section [{section}] with keys, not {values!r}")
        known = {f.name for f in fields(getattr(config, section))}
        unknown = set(values) - known
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} in [{section}]; "
                              f"known: {', '.join(sorted(known))}")
    return config.with_settings(data, source=where)
