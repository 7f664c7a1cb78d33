"""An engineer's figures of continuous-time models (``continuous.Continuous``), vectorised
over K models: modes (natural frequency and damping ratio of pole pairs, time constants of
real poles), DC gain, -3 dB bandwidth, step rise time (10-90 %), overshoot and 2 % settling
time. Each figure is a (K,) float array, NaN where it does not exist for that model (an
unstable model has no settling time, a model without a -3 dB drop in the searched band no
bandwidth)."""

from __future__ import annotations

import numpy as np

from fdi_audit.meaning.continuous import Continuous

#: imag / |p| above this makes a pole complex (a member of a pair)
COMPLEX = 1e-9
#: points of the step-response and frequency grids
STEP_POINTS = 1500
FREQUENCY_POINTS = 600
#: the step horizon, in slowest envelope time constants (2 % needs ~3.9)
HORIZON = 12.0
#: the frequency band searched for the bandwidth, in decades either side of the poles
DECADES = 3.0
SETTLING_BAND = 0.02

#: figure names, units, and how two models are compared: "ratio" or "difference"
UNITS = {"dc_gain": "", "bandwidth": "rad/s", "rise_time": "s", "overshoot": "%", "settling_time": "s",
         "natural_frequency": "rad/s", "damping_ratio": "", "time_constant": "s"}
TITLES = {"dc_gain": "DC gain", "bandwidth": "bandwidth", "rise_time": "rise time", "overshoot": "overshoot",
          "settling_time": "settling time", "natural_frequency": "natural frequency",
          "damping_ratio": "damping ratio", "time_constant": "time constant"}


def base_name(key: str) -> str:
    """'natural_frequency_2' -> 'natural_frequency'."""
    head, _, tail = key.rpartition("_")
    return head if tail.isdigit() else key


def mode_pattern(poles: np.ndarray) -> str:
    """'p' for a pole pair, 'r' for a real pole, in the order of the poles (sorted by |p|):
    a second-order model is always one pair (its two real poles, if real, make one pair
    with damping ratio >= 1, so a draw across critical damping stays comparable)."""
    if len(poles) == 2:
        return "p"
    out, i = [], 0
    while i < len(poles):
        if abs(poles[i].imag) > COMPLEX * abs(poles[i]) and i + 1 < len(poles):
            out.append("p")
            i += 2
        else:
            out.append("r")
            i += 1
    return "".join(out)


def modes(model: Continuous, pattern: str) -> dict[str, np.ndarray]:
    """Per mode of ``pattern`` (``mode_pattern`` of the reference model): natural frequency
    [rad/s] and damping ratio of pairs, time constant [s] of real poles; NaN for models
    whose own pattern differs. With one pair and no other mode the keys have no index;
    time_constant_1/_2 [s] are added for a pair of real poles."""
    k = len(model.poles)
    count = {"p": pattern.count("p"), "r": pattern.count("r")}
    out: dict[str, np.ndarray] = {}
    same = np.array([model.valid[i] and mode_pattern(model.poles[i]) == pattern for i in range(k)])
    seen = {"p": 0, "r": 0}
    col = 0
    for m in pattern:
        seen[m] += 1
        suffix = f"_{seen[m]}" if count[m] > 1 or len(pattern) > 1 else ""
        if m == "p":
            p1, p2 = model.poles[:, col], model.poles[:, col + 1]
            with np.errstate(all="ignore"):
                wn = np.sqrt(np.real(p1 * p2))
                zeta = -np.real(p1 + p2) / (2 * wn)
            out[f"natural_frequency{suffix}"] = np.where(same, wn, np.nan)
            out[f"damping_ratio{suffix}"] = np.where(same, zeta, np.nan)
            if len(pattern) == 1:
                real = same & (np.abs(p1.imag) <= COMPLEX * np.abs(p1))
                with np.errstate(all="ignore"):
                    out["time_constant_1"] = np.where(real, -1 / p1.real, np.nan)
                    out["time_constant_2"] = np.where(real, -1 / p2.real, np.nan)
            col += 2
        else:
            with np.errstate(all="ignore"):
                out[f"time_constant{suffix}"] = np.where(same, -1 / model.poles[:, col].real, np.nan)
            col += 1
    return out


def stable(model: Continuous) -> np.ndarray:
    return model.valid & np.all(model.poles.real < 0, axis=-1)


def bandwidth(model: Continuous) -> np.ndarray:
    """(K,) the lowest frequency [rad/s] where |G| falls to |G(0)| / sqrt(2) (log-log
    interpolated on a grid DECADES around the poles); NaN if unstable or never."""
    k = len(model.poles)
    out = np.full(k, np.nan)
    ok = stable(model)
    if not ok.any():
        return out
    m = Continuous(model.poles[ok], model.residues[ok], model.delay, model.valid[ok], model.why[ok])
    mags = np.abs(m.poles)
    lo, hi = np.log(mags.min(axis=1) * 10 ** -DECADES), np.log(mags.max(axis=1) * 10 ** DECADES)
    w = np.exp(lo[:, None] + (hi - lo)[:, None] * np.linspace(0, 1, FREQUENCY_POINTS)[None, :])
    g = np.abs(m.response(w))
    level = np.abs(m.dc_gain())[:, None] / np.sqrt(2)
    below = g < level
    first = np.argmax(below, axis=1)
    has = below.any(axis=1) & (first > 0)
    rows = np.flatnonzero(has)
    j = first[rows]
    lw0, lw1 = np.log(w[rows, j - 1]), np.log(w[rows, j])
    lg0, lg1, ll = np.log(g[rows, j - 1]), np.log(g[rows, j]), np.log(level[rows, 0])
    res = np.full(len(m.poles), np.nan)
    res[rows] = np.exp(lw0 + (ll - lg0) * (lw1 - lw0) / (lg1 - lg0))
    out[ok] = res
    return out


def crossing(t: np.ndarray, y: np.ndarray, level: np.ndarray) -> np.ndarray:
    """(K,) the first time y (K, T) reaches level (K,), linearly interpolated; NaN if never."""
    above = y >= level[:, None]
    first = np.argmax(above, axis=1)
    has = above.any(axis=1)
    out = np.full(len(y), np.nan)
    rows = np.flatnonzero(has & (first > 0))
    j = first[rows]
    y0, y1 = y[rows, j - 1], y[rows, j]
    t0, t1 = t[rows, j - 1], t[rows, j]
    out[rows] = t0 + (level[rows] - y0) * (t1 - t0) / (y1 - y0)
    out[has & (first == 0)] = t[has & (first == 0), 0]
    return out


def step_figures(model: Continuous) -> dict[str, np.ndarray]:
    """(K,) rise time 10-90 % [s], overshoot [% of the final value] and 2 % settling time
    [s] (from the step, the dead time included) of the unit step response; NaN if unstable."""
    k = len(model.poles)
    out = {name: np.full(k, np.nan) for name in ("rise_time", "overshoot", "settling_time")}
    ok = stable(model)
    if not ok.any():
        return out
    p, r = model.poles[ok], model.residues[ok]
    m = Continuous(p, r, model.delay, model.valid[ok], model.why[ok])
    horizon = model.delay + HORIZON / np.min(-p.real, axis=1)
    t = horizon[:, None] * np.linspace(0, 1, STEP_POINTS)[None, :]
    y = m.step(t)
    final = m.dc_gain()
    sign = np.where(final < 0, -1.0, 1.0)
    ys, fs = y * sign[:, None], final * sign
    out["rise_time"][ok] = crossing(t, ys, 0.9 * fs) - crossing(t, ys, 0.1 * fs)
    out["overshoot"][ok] = np.maximum(0.0, 100 * (ys.max(axis=1) - fs) / fs)
    band = SETTLING_BAND * fs[:, None]
    excess = np.abs(ys - fs[:, None]) - band  # > 0 outside the band
    outside = excess > 0
    last = np.minimum(t.shape[1] - 1 - np.argmax(outside[:, ::-1], axis=1), t.shape[1] - 2)
    rows = np.arange(len(t))
    e0, e1 = excess[rows, last], excess[rows, last + 1]
    t0, t1 = t[rows, last], t[rows, last + 1]
    # where |y - final| leaves the band for the last time, interpolated
    settle = np.where(e0 > e1, t0 + e0 * (t1 - t0) / np.where(e0 > e1, e0 - e1, 1.0), t1)
    out["settling_time"][ok] = np.where(outside.any(axis=1), settle, 0.0)
    return out


def figures(model: Continuous, pattern: str) -> dict[str, np.ndarray]:
    """All figures of the K models, each (K,): modes (``modes``), dc_gain, bandwidth,
    rise_time, overshoot, settling_time."""
    out = modes(model, pattern)
    out["dc_gain"] = np.where(model.valid, model.dc_gain(), np.nan)
    out["bandwidth"] = bandwidth(model)
    out.update(step_figures(model))
    return out
