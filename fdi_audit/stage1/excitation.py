"""Persistent-excitation check of the input, window by window, streaming.

What "excited" means. The window's ARX parameters theta (d = na + nb) are identifiable
from the input when the noise-free regressor phi(t) spans all d directions over the
window. For a system with coprime A, B that holds exactly when the input is persistently
exciting of order na + nb (Soderstrom & Stoica, System Identification, 1989, sec. 5.4 and
complement C5.1; Ljung, System Identification, 1999, sec. 13.2): phi(t) is the Sylvester
matrix of (A, B) times the lagged filtered input u(t-1)/A .. u(t-d)/A. So the check looks at
the input alone, through the d x d information matrix of its lag vectors
U(t) = [u(t), u(t-1), .., u(t-d+1)] over the window. The output's lags are no evidence:
sensor noise on y makes them look excited in every direction without saying anything about
the dynamics (that noise is what biases least squares). The lag vectors are centred, so an
operating-point offset neither counts as excitation nor hides it, and the matrix is scaled
to trace d, so the measure does not depend on the input's units or amplitude (a white input
gives the identity).

The measure, per window of m lag vectors: ``information = m * lambda_min`` of that scaled
matrix, the number of samples of a white input of the same power that carry as much
information as the window does in its weakest direction. A held input gives 0 (exactly, in
every direction but none), a ramp 0, one sinusoid 0 in d - 2 directions, and a PRBS tens of
samples. The threshold is one sample (``MIN_INFORMATION``): a direction informed by less
than one sample's worth of excitation cannot be estimated from the window at all, whatever
the noise; the parameter covariance there is the noise variance over that sub-sample
energy. It is a floor on identifiability, not a quality target, and it depends on nothing
but the window length (longer windows may accumulate a weak direction to one sample).

Limits: the input is taken as the signal that drives the plant. A held input with real
dither or noise on u is excited by it; an input that is a pure feedback of y (closed loop
without a reference signal) is not recognised as unexcited."""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

#: a window is excited when its weakest direction holds at least this many samples' worth
#: of white-input information (see the module docstring)
MIN_INFORMATION = 1.0


def information(u: np.ndarray, order: int) -> float:
    """Samples' worth of white-input information in the weakest direction of the lag
    vectors [u(t) .. u(t-order+1)] of ``u`` (shape (n,), n >= order): m * lambda_min of
    their centred information matrix scaled to trace ``order`` (m = n - order + 1 vectors).
    0 for a constant input."""
    return float(information_of_lags(sliding_window_view(np.asarray(u, float), order)[None])[0])


def information_of_lags(lags: np.ndarray) -> np.ndarray:
    """``information`` of k windows at once: lags (k, m, order) lag vectors -> (k,)."""
    lags = lags - lags.mean(axis=1, keepdims=True)
    R = np.matmul(lags.transpose(0, 2, 1), lags)
    scale = np.trace(R, axis1=1, axis2=2) / lags.shape[2]
    out = np.zeros(len(lags))
    ok = scale > 0
    if ok.any():
        lam = np.linalg.eigvalsh(R[ok] / scale[ok, None, None])[:, 0]
        out[ok] = lags.shape[1] * np.maximum(lam, 0.0)
    return out


class ExcitationMonitor:
    """Streaming excitation check over consecutive windows of ``window`` samples counted
    from the first sample fed; ``order`` = na + nb of the ARX model.

    ``feed(u)`` takes blocks of any size (the same result as one call over all samples);
    ``information`` holds one number per complete window (module function ``information``),
    ``flags`` is True for a window below ``min_information``, ``spans()`` gives the unexcited
    sample ranges. Memory: one window of input plus one float per window."""

    def __init__(self, order: int, window: int, min_information: float = MIN_INFORMATION):
        if order < 1 or window < 2 * order:
            raise ValueError(f"need order >= 1 and a window of at least 2 * order samples, "
                             f"got order {order}, window {window}")
        self.order = order
        self.window = window
        self.min_information = min_information
        self.buffer = np.empty(window + order - 1)  # the order - 1 samples before the window, then the window
        self.filled = 0
        self.samples = 0
        self.information: list[float] = []
        self.runs: list[tuple[int, int]] = []  # flagged windows' [start, end), merged

    def feed(self, u: np.ndarray) -> "ExcitationMonitor":
        u = np.asarray(u, float).ravel()
        self.samples += len(u)
        i = 0
        if not self.information:  # the first window has no samples before it
            take = min(len(u), self.window - self.filled)
            self.buffer[self.filled:self.filled + take] = u[:take]
            self.filled += take
            i = take
            if self.filled == self.window:
                self.close_windows(self.buffer[:self.window][None])
        while i < len(u):
            take = min(len(u) - i, len(self.buffer) - self.filled)
            if self.filled == self.order - 1 and take == len(self.buffer) - self.filled:
                # whole windows straight from u, all at once (the history overlaps each)
                k = (len(u) - i) // self.window
                head = np.concatenate([self.buffer[:self.order - 1], u[i:i + k * self.window]])
                self.close_windows(sliding_window_view(head, len(self.buffer))[::self.window])
                i += k * self.window
                continue
            self.buffer[self.filled:self.filled + take] = u[i:i + take]
            self.filled += take
            i += take
            if self.filled == len(self.buffer):
                self.close_windows(self.buffer[None])
        return self

    def close_windows(self, windows: np.ndarray) -> None:
        """Append the information of complete windows (k, samples) and keep the last
        order - 1 samples as the next window's history."""
        lags = sliding_window_view(windows, self.order, axis=1)
        first, n = len(self.information), self.window
        self.information.extend(information_of_lags(lags).tolist())
        for j in range(first, len(self.information)):
            if self.information[j] < self.min_information:
                if self.runs and self.runs[-1][1] == j * n:
                    self.runs[-1] = (self.runs[-1][0], (j + 1) * n)
                else:
                    self.runs.append((j * n, (j + 1) * n))
        keep = self.order - 1
        self.buffer[:keep] = windows[-1, windows.shape[1] - keep:]
        self.filled = keep

    @property
    def flags(self) -> list[bool]:
        """True for each complete window that is not excited."""
        return [x < self.min_information for x in self.information]

    def spans(self) -> list[tuple[int, int]]:
        """Unexcited [start, end) sample ranges (runs of flagged windows, merged), over all
        samples fed; the last partial window takes the flag of the window before it."""
        out = list(self.runs)
        if out and out[-1][1] == len(self.information) * self.window:
            out[-1] = (out[-1][0], self.samples)
        return out

    def settled(self) -> tuple[int, list[tuple[int, int]]]:
        """(frontier, spans): up to the end of the last complete window the spans are final,
        whatever is fed next (``spans`` may only extend the last one beyond the frontier)."""
        return len(self.information) * self.window, self.runs


def unexcited_spans(u: np.ndarray, order: int, window: int) -> list[tuple[int, int]]:
    """``ExcitationMonitor(order, window).feed(u).spans()`` over the whole array u (n,)."""
    return ExcitationMonitor(order, window).feed(u).spans()
