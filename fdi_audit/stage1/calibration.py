"""Derive a configuration from a log: noise structure, thresholds in the log's units,
excitation and a window length. Pure computation on arrays (no I/O)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fdi_audit.config import Config
from fdi_audit.stage1.excitation import ExcitationMonitor
from fdi_audit.stage1.refine import noise_structure, refine_iv
from fdi_audit.stage1.regressor import regressor_matrix
from fdi_audit.stage1.run import check_samples
from fdi_audit.stage1.structure import StructureError, choose_structure, head_samples
from fdi_audit.stage1.quantiles import chi2_isf, f_isf


def slowest_time_constant(theta: np.ndarray, na: int, sample_time: float) -> float:
    """Time constant [s] of the slowest pole of 1 - a1 z^-1 - ... (inf if not stable)."""
    poles = np.roots(np.concatenate([[1.0], -theta[:na]])) if na else np.array([0.0])
    radius = float(np.max(np.abs(poles)))
    if radius >= 1.0:
        return np.inf
    return -sample_time / np.log(radius) if radius > 0 else sample_time


#: samples handled at a time: memory stays bounded on logs of any length
BLOCK = 1 << 16


def window_traces(u: np.ndarray, y: np.ndarray, config: Config) -> list[float]:
    """trace(R^-1) of every full window of N regressors (R = Phi' Phi over the window; u, y
    shape (n,)) whose R has full rank, in order, computed BLOCK samples at a time."""
    m, n_win = config.model, config.detection.window
    first = max(m.na, m.nk + m.nb - 1)
    per_block = max(1, BLOCK // n_win)
    traces = []
    for j in range(0, (len(y) - first) // n_win, per_block):
        rows = min(per_block, (len(y) - first) // n_win - j) * n_win
        Phi = regressor_matrix(u[j * n_win:j * n_win + first + rows], y[j * n_win:j * n_win + first + rows],
                               m.na, m.nb, m.nk)[0]
        for Pw in Phi.reshape(-1, n_win, m.dim):
            R = Pw.T @ Pw
            if np.linalg.matrix_rank(R) == m.dim:
                traces.append(float(np.trace(np.linalg.inv(R))))
    return traces


def calibrate(u: np.ndarray, y: np.ndarray, sample_time: float, config: Config, choose: bool = False) -> dict:
    """What the default pipeline derives from u, y (shape (n,)) at ``sample_time`` [s].

    ``choose``: propose the model structure from the first ``structure.head_samples(N)``
    samples (``structure.choose_structure``) and calibrate the rest with it; where they
    cannot tell (too short, not excited) the configured structure stays, with a warning.
    Returns a JSON-ready dict: ``model`` (na, nb, nk, ``source`` "data" or "configured",
    the ``choice`` with its table, a ``warning`` or None), the noise structure, the estimator (the configured one; for
    "auto" sriv under sensor noise, rls under equation error), the model estimate, the
    noise variance, the thresholds as numbers in the log's units (A, B, the parameter
    test's F bounds, an equivalent absolute aT and aP), the excitation of the input per
    window as ``analyze`` checks it (``detection.excitation``: the weakest direction's
    information in samples, worst over windows, the threshold, and the unexcited spans in
    seconds) and a window length of about six slowest time constants (the paper's rule)."""
    check_samples(len(y), config)  # what analyze needs; fewer rows broke the fits below
    config, model = proposed_model(u, y, sample_time, config, choose)
    m, d = config.model, config.detection
    n = min(len(y), 4 * d.window)
    u0, y0 = u[:n], y[:n]
    noise = noise_structure(u0, y0, m.na, m.nb, m.nk)
    Phi, Y, _ = regressor_matrix(u0, y0, m.na, m.nb, m.nk)
    theta = np.linalg.lstsq(Phi, Y, rcond=None)[0]
    if noise == "output-error":
        theta, _ = refine_iv(u0, y0, theta, m.na, m.nb, m.nk, prefilter=True)
    residual = Y - Phi @ theta
    noise_var = float(residual @ residual / max(len(Y) - m.dim, 1))
    tau = slowest_time_constant(theta, m.na, sample_time)
    window = int(np.clip(np.ceil(6 * tau / sample_time), 50, 2000)) if np.isfinite(tau) else d.window
    traces = window_traces(u, y, config)
    excitation = ExcitationMonitor(m.dim, d.window)
    for start in range(0, len(u), BLOCK):
        excitation.feed(u[start:start + BLOCK])
    alpha = d.parameter_alpha / len(d.parameter_scales)
    c = config.clustering
    estimator = config.estimator.name
    if estimator == "auto":
        estimator = "sriv" if noise == "output-error" else "rls"
    return {
        "model": model,
        "noise": noise,
        "estimator": estimator,
        "theta": theta.tolist(),
        "noise_variance": noise_var,
        "slowest_time_constant_s": tau,
        "suggested_window": window,
        "excitation": {
            "worst_information": min(excitation.information) if excitation.information else None,
            "threshold": excitation.min_information,
            "unexcited_windows": sum(excitation.flags),
            "windows": len(excitation.information),
            "unexcited_s": [[a * sample_time, b * sample_time] for a, b in excitation.spans()],
        },
        "thresholds": {
            "accept_A": c.accept if c.accept is not None else chi2_isf(c.accept_alpha, m.dim),
            "new_B": c.new if c.new is not None else chi2_isf(c.new_alpha, m.dim),
            "parameter_F": [f_isf(alpha, m.dim, s * d.window - m.dim) for s in d.parameter_scales],
            "energy_aT": d.energy_threshold if d.energy_threshold is not None
            else noise_var * chi2_isf(d.energy_alpha, d.window),
            "trace_aP": d.trace_threshold if d.trace_threshold is not None
            else (float(np.median(traces)) if traces else None),
        },
    }


def proposed_model(u: np.ndarray, y: np.ndarray, sample_time: float, config: Config,
                   choose: bool) -> tuple[Config, dict]:
    """(config with the structure calibration goes on with, the report's ``model``)."""
    m = config.model
    out = {"na": m.na, "nb": m.nb, "nk": m.nk, "source": "configured", "choice": None, "warning": None}
    if not choose:
        return config, out
    n = head_samples(config.detection.window)
    try:
        choice = choose_structure(u[:n], y[:n], where=f"the first {min(n, len(y))} samples")
    except StructureError as err:
        out["warning"] = f"{err}; calibrated with the configured ARX({m.na}, {m.nb}, {m.nk})"
        return config, out
    out.update(na=choice.na, nb=choice.nb, nk=choice.nk, source="data", choice=choice.as_dict(sample_time))
    return replace(config, model=replace(m, na=choice.na, nb=choice.nb, nk=choice.nk, auto=False)), out


def calibrated_config_toml(report: dict, config: Config) -> str:
    """A TOML config that pins what calibration found: the estimator and the clustering
    thresholds as numbers, and the model structure calibrated with (chosen from the data:
    pinned, ``auto = false``). The window stays as configured (the suggestion is a
    comment); aT and aP stay derived per window, since their scale depends on the estimator."""
    t, model = report["thresholds"], report["model"]
    lines = ["# written by fdi-audit calibrate",
             f"# noise: {report['noise']}; noise variance {report['noise_variance']:.6g}; "
             f"slowest time constant {report['slowest_time_constant_s']:.4g} s",
             f"# the paper's rule (window = 6 time constants) suggests window = {report['suggested_window']}",
             f"# energy test at this noise level: energy_threshold = {t['energy_aT']:.6g}"]
    if model["source"] == "data":
        c = model["choice"]
        lines.append(f"# structure chosen from samples {c['stretch']['start']}..{c['stretch']['end']} "
                     f"({c['criterion']})")
    lines.append("[model]")
    lines += [f"{k} = {model[k]}" for k in ("na", "nb", "nk")]
    lines.append(f"auto = {'false' if model['source'] == 'data' else str(config.model.auto).lower()}")
    lines += ["[estimator]", f'name = "{report["estimator"]}"']
    if config.estimator.nc is not None:
        lines.append(f"nc = {config.estimator.nc}")
    lines += ["[detection]", f"window = {config.detection.window}",
              "[clustering]", f"accept = {t['accept_A']!r}", f"new = {t['new_B']!r}"]
    return "\n".join(lines) + "\n"
