"""Choose the ARX structure (na, nb, nk) from a stationary, excited stretch: two-fold
cross-validation of the simulated output, with a simple-model preference (MATLAB's
arxstruc + selstruc "mdl", on the output error). Pure computation on arrays (no I/O).

The stretch (the head of a log, assumed to be one operating condition) is split in two
halves. Every candidate of the grid (``NA`` x ``NB`` x ``NK``: na 1..4, nb 1..4, nk 0..4,
80 structures) is fitted on one half by least squares refined by simplified refined
instrumental variables (``refine.refine_iv``: consistent under white sensor noise, which
biases least squares towards higher orders, and under white equation error), and
validated on the other half by its simulation error: the output B/A u simulated from the
initial state that fits best (``simulation_error``), against the measured y, leaving out
the first tenth of the half (``LEAD_IN``). The loss of a candidate is the mean square of
that error, averaged over both ways round (fit on the first half, validate on the
second, and the reverse).

Why the simulation error and not the one-step prediction error: under sensor noise the
one-step predictor of a higher-order ARX model is a better predictor of y (its extra poles
and zeros model the coloured equation error), so a prediction-error criterion grows the
structure with the SNR; the simulated output has no such gain, its error is the sensor
noise plus what the structure misses.

The choice (``pick``): the candidate with the smallest score = loss (1 + d log(n) / n),
d = na + nb, n = the validation samples summed over both halves (selstruc's MDL rule,
Rissanen's description length): a parameter more must lower the loss by more than
log(n) / n (0.65 % at n = 1080, the default head of 1200 samples) to be taken. Equal scores go to the smaller d, then the
smaller nk; losses at rounding level (``ROUNDING``, a noise-free record) tie, so the
smallest exact structure wins. A candidate whose fitted A is unstable on either half is not chosen
(``Candidate.loss`` inf). Candidates of more parameters than the input excites are not
fitted: the grid is cut to na + nb <= the persistent-excitation order of the input on each
half (``excitation.information``, at least ``MIN_INFORMATION`` samples' worth per
``EXCITATION_SPAN`` samples).

Limits: an integrating plant (a pole at 1, e.g. an open-loop position drive) has no
stable fit, and its simulation error drifts: choose its structure by hand. A stretch that
is not one condition (a fault inside it) shows as a loss no structure explains; the
stretch is not checked for that here."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fdi_audit.errors import LogDataError
from fdi_audit.stage1.excitation import MIN_INFORMATION, information
from fdi_audit.stage1.refine import lfilter, refine_iv
from fdi_audit.stage1.regressor import is_stable, regressor_matrix

#: the grid searched: output lags, input lags, dead time [samples]
NA = (1, 2, 3, 4)
NB = (1, 2, 3, 4)
NK = (0, 1, 2, 3, 4)
#: the fewest samples in each half of the stretch
MIN_HALF = 100
#: the stretch analyze and calibrate choose from: the first HEAD_WINDOWS detection windows
#: of a log (1200 samples = 24 s at the default N = 150 and 0.02 s; the paper's rule makes
#: a window about six time constants, so about 50 time constants)
HEAD_WINDOWS = 8
#: the excitation asked of each half: MIN_INFORMATION samples' worth per this many samples
#: (what analyze asks of every window of the default N = 150)
EXCITATION_SPAN = 150
#: the first 1 / LEAD_IN of each validation half is left out of its loss: there the
#: initial state, fitted on that half, lets a model of more states fit the noise
LEAD_IN = 10
#: losses below this fraction of y's variance are rounding (a noise-free record) and score
#: as that, so the smallest exact structure is taken
ROUNDING = 1e-12


class StructureError(LogDataError):
    """The stretch cannot tell the structure: too short or not excited."""


@dataclass(frozen=True)
class Candidate:
    """One structure of the grid: ``loss`` = mean square simulation error on the held-out
    halves [units of y squared] (inf: an unstable fit), ``score`` = loss (1 + d log n / n)."""

    na: int
    nb: int
    nk: int
    loss: float
    score: float

    @property
    def dim(self) -> int:
        return self.na + self.nb


@dataclass(frozen=True)
class StructureChoice:
    """The chosen (``na``, ``nb``, ``nk``), how: ``criterion`` (a name), the stretch
    [``start``, ``end``) in samples of the signals given, ``max_dim`` (the most parameters the input excites there) and the ``table`` of every
    candidate fitted, best score first."""

    na: int
    nb: int
    nk: int
    start: int
    end: int
    max_dim: int
    table: tuple[Candidate, ...]
    criterion: str = "two-fold cross-validated simulation error, MDL penalty"

    def as_dict(self, sample_time: float) -> dict:
        """JSON-ready: the structure, the stretch in samples and in seconds (at
        ``sample_time`` [s]), the table (inf losses as None)."""
        fin = lambda v: v if math.isfinite(v) else None  # noqa: E731
        return {"na": self.na, "nb": self.nb, "nk": self.nk, "criterion": self.criterion,
                "stretch": {"start": self.start, "end": self.end, "t_start": self.start * sample_time,
                            "t_end": self.end * sample_time},
                "max_dim": self.max_dim,
                "table": [{"na": c.na, "nb": c.nb, "nk": c.nk, "loss": fin(c.loss), "score": fin(c.score)}
                          for c in self.table]}


def head_samples(window: int) -> int:
    """Samples of the stretch a structure is chosen from, for a detection window N."""
    return HEAD_WINDOWS * window


def simulation_error(theta: np.ndarray, na: int, nb: int, nk: int, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """y - x (n,) for the output x of A(q) x = B(q) u (theta = [a1..a_na, b1..b_nb], paper
    signs) on u, y (shape (n,)), with the initial state that fits y best: x is the
    zero-state response plus the free response, a combination of the impulse responses of
    1/A(q) at t = 0 .. max(na, nk + nb - 1) - 1 (the state before the record: past outputs
    and inputs) fitted by least squares (MATLAB's compare with estimated initial
    conditions). Starting from the measured lags instead would feed their noise through
    1/A(q), a transient that dominates the error of slow plants."""
    first = max(na, nk + nb - 1)
    den = np.concatenate([[1.0], -theta[:na]])
    err = y - lfilter(np.concatenate([np.zeros(nk), theta[na:]]), den, u)
    impulses = np.zeros((first, len(y)))
    impulses[np.arange(first), np.arange(first)] = 1.0
    free = np.column_stack([lfilter([1.0], den, row) for row in impulses])
    return err - free @ np.linalg.lstsq(free, err, rcond=None)[0]


def fitted(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int) -> np.ndarray | None:
    """theta (d,) of ARX(na, nb, nk) on u, y (n,): least squares refined by SRIV; None if
    the fit is singular or its A is unstable."""
    Phi, Y, _ = regressor_matrix(u, y, na, nb, nk)
    theta, _, rank, _ = np.linalg.lstsq(Phi, Y, rcond=None)
    if rank < na + nb:
        return None
    theta, _ = refine_iv(u, y, theta, na, nb, nk, prefilter=True)
    return theta if np.all(np.isfinite(theta)) and is_stable(theta[:na]) else None


def excited_dim(u: np.ndarray, most: int) -> int:
    """The largest order k <= ``most`` at which the input u (n,) is persistently exciting:
    its weakest direction of k lags holds at least MIN_INFORMATION samples' worth per
    EXCITATION_SPAN samples (0 if not even order 1)."""
    need = MIN_INFORMATION * len(u) / EXCITATION_SPAN
    for k in range(most, 0, -1):
        if information(u, k) >= need:
            return k
    return 0


def pick(table: list[Candidate]) -> Candidate | None:
    """The smallest score, equal scores to the smaller d, then the smaller nk; None if no
    candidate has a finite loss."""
    finite = [c for c in table if math.isfinite(c.score)]
    return min(finite, key=lambda c: (c.score, c.dim, c.nk)) if finite else None


def choose_structure(u: np.ndarray, y: np.ndarray, *, na=NA, nb=NB, nk=NK,
                     where: str = "the stretch") -> StructureChoice:
    """Choose (na, nb, nk) from the grid ``na`` x ``nb`` x ``nk`` on u, y (shape (n,), one
    operating condition; see the module docstring). ``where`` names the stretch in error
    messages. Raises StructureError when a half has fewer than MIN_HALF samples, the input
    does not excite two parameters on both halves, or no candidate has a stable fit."""
    u, y = np.asarray(u, float), np.asarray(y, float)
    n = len(y)
    if n < 2 * MIN_HALF:
        raise StructureError(f"{where} has {n} samples, too few to choose the model structure from "
                             f"(at least {2 * MIN_HALF}); pass --na, --nb, --nk instead of --model auto")
    half = n // 2
    halves = [(slice(0, half), slice(half, n)), (slice(half, n), slice(0, half))]
    most = max(a + b for a in na for b in nb)
    max_dim = min(excited_dim(u[s], most) for s, _ in halves)
    grid = [(a, b, k) for a in na for b in nb for k in nk if a + b <= max_dim]
    if not grid:
        raise StructureError(f"the input does not excite {where} enough to choose the model structure from "
                             f"(persistently exciting of order {max_dim} on its halves, 2 needed); "
                             f"pass --na, --nb, --nk instead of --model auto")
    losses = dict.fromkeys(grid, 0.0)
    validated = 0
    with np.errstate(all="ignore"):  # a wild candidate's overflow ends as an inf loss
        for fit, check in halves:
            lead = (check.stop - check.start) // LEAD_IN
            validated += check.stop - check.start - lead
            for a, b, k in grid:
                theta = fitted(u[fit], y[fit], a, b, k)
                if theta is None:
                    losses[a, b, k] = math.inf
                    continue
                err = simulation_error(theta, a, b, k, u[check], y[check])[lead:]
                loss = float(err @ err) / len(err) / 2
                losses[a, b, k] += loss if math.isfinite(loss) else math.inf
    penalty = math.log(validated) / validated
    floor = ROUNDING * float(np.var(y))  # a noise-free record: the exact structures tie
    table = sorted((Candidate(a, b, k, v, max(v, floor) * (1 + (a + b) * penalty)) for (a, b, k), v in losses.items()),
                   key=lambda c: (c.score, c.dim, c.nk))
    best = pick(table)
    if best is None:
        raise StructureError(f"no ARX structure of the grid fits {where} with a stable model (an integrating "
                             f"plant?); pass --na, --nb, --nk instead of --model auto")
    return StructureChoice(best.na, best.nb, best.nk, 0, n, max_dim, tuple(table))
