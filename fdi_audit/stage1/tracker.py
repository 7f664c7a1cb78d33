"""``ZoneTracker``: stage 1 of one gap-free piece, streaming. Estimator -> window tests ->
transition zones, and each converged stretch cut into disjoint tiles of N samples whose
window estimates are the patterns (decorrelated, so cluster statistics learn the real spread).

The per-sample work is the C loop ``_stage1.advance`` (``stage1_loop.h``, built when the
package is installed), on the numeric state below in flat arrays it advances in place. It
returns at the rare events (the zone converges, a transition begins, a zone is stuck for
another 4 N samples) and this module decides what they mean: covariance resets, which
waiting tiles a detection keeps, the estimated change point, and the IV estimators' auxiliary
model (``instruments``). A frozen numpy copy of the whole tracker, kept only to check this
one, is ``tests/oracle/tracker.py``.

Importing this module raises ImportError when the extension is missing, or when its C
sources sit beside it (an editable install, a source tree) and it was built from others."""

from __future__ import annotations

from collections import deque

import numpy as np

from fdi_audit.config import RESIDUAL_TESTS, Config, DetectionConfig
from fdi_audit.errors import refuse_stale_build
import fdi_audit.stage1._stage1 as K
from fdi_audit.stage1.instruments import AuxiliaryModel
from fdi_audit.stage1.quantiles import chi2_isf, f_isf
from fdi_audit.stage1.stretches import ZONE_BOUND_WINDOWS, Pattern, Stretch
from fdi_audit.stage1.trace import Trace

refuse_stale_build(K, "_stage1.c", "stage1_loop.h")

#: the estimator names and the recursion the C loop runs for each
KINDS = {"rls": K.KIND_RLS, "els": K.KIND_ELS, "iv": K.KIND_IV, "sriv": K.KIND_IV, "auto": K.KIND_IV,
         "kalman": K.KIND_KALMAN}
EVENTS = (K.CONVERGED, K.ENTERED, K.STUCK)


def f_thresholds(detection: DetectionConfig, dim: int) -> list[float]:
    """The parameter test's F threshold per scale: the false-alarm probability split evenly."""
    n, scales = detection.window, detection.parameter_scales
    return [f_isf(detection.parameter_alpha / len(scales), dim, s * n - dim) for s in scales]


class ZoneTracker:
    """Stage 1 for every estimator (rls, els, iv, sriv, auto, kalman). ``feed(u, y)`` takes
    blocks (shape (m,) each); ``finish()`` returns the stretches, contiguous over
    [0, samples). With ``trace_every`` > 0 the loop records the plots' ``trace`` every that
    many samples in the same pass (memory grows with log length / trace_every); otherwise
    memory is fixed (windows, 4 N raw samples, a tile buffer) plus the output stretches."""

    def __init__(self, config: Config, trace_every: int = 0, tile_capacity: int = 4096,
                 trace_capacity: int = 4096):
        self.config = config
        m, d, e = config.model, config.detection, config.estimator
        dim, na, kind = m.dim, m.na, KINDS[e.name]
        self.kind = kind
        self.first = max(na, m.nk + m.nb - 1)
        self.f_thresholds = f_thresholds(d, dim)
        self.trace = Trace(trace_every) if trace_every > 0 else None
        nc = (na if e.nc is None else e.nc) if kind == K.KIND_ELS else 0
        self.model = (AuxiliaryModel(na, m.nb, m.nk, d.window, e.name != "iv", e.name == "auto")
                      if kind == K.KIND_IV else None)
        icfg = np.zeros(17, np.int64)
        icfg[K.TRACE_EVERY] = trace_every
        icfg[K.NA], icfg[K.NB], icfg[K.NK], icfg[K.FIRST] = na, m.nb, m.nk, self.first
        icfg[K.KIND], icfg[K.NC] = kind, nc
        icfg[K.PREFILTER] = self.model is not None and self.model.prefilter
        icfg[K.WINDOW], icfg[K.LAGS], icfg[K.NSCALES] = d.window, d.lags, len(d.parameter_scales)
        icfg[K.ENERGY_ABS] = d.energy_threshold is not None
        icfg[K.TRACE_ABS] = d.trace_threshold is not None
        icfg[K.NTESTS] = len(d.tests)
        icfg[K.TILE_CAP] = tile_capacity
        icfg[K.SPREAD] = d.spread == "tiles"
        # the window fit's parts the tests need: 1 theta and inverse, 2 also the noise variance
        icfg[K.FIT_NEED] = max(2 if t == "parameter" or (t == "energy" and d.energy_threshold is None) else
                               1 if t == "trace" and d.trace_threshold is None else 0 for t in d.tests)
        fcfg = np.zeros(8)
        fcfg[K.FORGET] = 1.0 if kind == K.KIND_KALMAN else e.forgetting  # a random walk has none
        fcfg[K.PROCESS_NOISE] = e.process_noise if kind == K.KIND_KALMAN else 0.0
        fcfg[K.WHITE_Z], fcfg[K.MEAN_Z] = d.whiteness_z, d.mean_z
        fcfg[K.ENERGY_THR] = d.energy_threshold or 0.0
        fcfg[K.TRACE_THR] = d.trace_threshold or 0.0
        fcfg[K.ENERGY_FACTOR] = chi2_isf(d.energy_alpha, d.window)
        fcfg[K.QMED] = chi2_isf(0.5, dim) / dim  # the median of the spread q when kappa = 1
        self.istate = np.zeros(15, np.int64)
        self.istate[K.PREV_END] = -1
        # the N window fit's noise variance, kappa, the last tile's fit and the spreads
        self.fstate = np.zeros(K.FS_PREV + dim + dim * dim + K.QCAP)
        self.fstate[K.FS_KAPPA] = 1.0
        self.theta, self.P, self.aux = np.zeros(dim), np.zeros((dim, dim)), np.zeros(dim)
        self.theta_ext, self.P_ext, self.resid = np.zeros(dim + nc), np.zeros((dim + nc, dim + nc)), np.zeros(nc)
        self.reset_covariance()
        self.u_hist, self.y_hist = np.zeros(m.nk + m.nb), np.zeros(max(na, 1))
        self.x_hist, self.xf_hist, self.yf_hist = np.zeros(na), np.zeros(na), np.zeros(na)
        self.uf_hist = np.zeros(max(na, m.nb))
        self.raw = np.zeros((4 * d.window, 2))  # (y(k), u(k)) of the last 4 N samples, a ring
        self.sizes = np.array([s * d.window for s in d.parameter_scales], np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)[:-1]]).astype(np.int64)
        total, S = int(self.sizes.sum()), len(self.sizes)
        # window rows, a ring per scale: regressor phi, instrument z, y and the a-priori residual
        self.wphi, self.wz, self.wy, self.weps = np.zeros((total, dim)), np.zeros((total, dim)), np.zeros(total), np.zeros(total)
        self.wcount = np.zeros(S, np.int64)
        # per scale: R = sum phi phi', r = sum phi y, yy = sum y^2, Rzp = sum z phi', rz, Rzz
        self.R, self.Rzp, self.Rzz = (np.zeros((S, dim, dim)) for _ in range(3))
        self.r, self.rz, self.yy = np.zeros((S, dim)), np.zeros((S, dim)), np.zeros(S)
        # the N window's fit: theta, covariance, (Z'Phi)^-1
        self.fit_theta, self.fit_cov, self.fit_inv = np.zeros(dim), np.zeros((dim, dim)), np.zeros((dim, dim))
        self.tile_end = np.zeros(tile_capacity, np.int64)
        self.tile_theta, self.tile_cov = np.zeros((tile_capacity, dim)), np.zeros((tile_capacity, dim, dim))
        cap = trace_capacity if trace_every > 0 else 0
        self.trace_k, self.trace_val = np.zeros(cap, np.int64), np.zeros((cap, dim + 3))
        # the loop's own per-window state: inverses of Rzp and Rzz kept by rank-one updates
        # while the window is full (valid where aok, zok are 1) and the running sum of eps^2;
        # recomputed whenever a window fills
        self.Ainv, self.Zinv = np.zeros((S, dim, dim)), np.zeros((S, dim, dim))
        self.aok, self.zok, self.esum = np.zeros(S, np.int64), np.zeros(S, np.int64), np.zeros(S)
        self.arrays = (icfg, fcfg, np.array([RESIDUAL_TESTS.index(t) for t in d.tests], np.int64),
                       np.array(self.f_thresholds), self.istate, self.fstate, self.theta, self.P,
                       self.u_hist, self.y_hist, self.aux, self.x_hist, self.xf_hist, self.yf_hist,
                       self.uf_hist, self.raw, self.offsets, self.sizes, self.wcount, self.wphi, self.wz,
                       self.wy, self.weps, self.R, self.r, self.yy, self.Rzp, self.rz, self.Rzz,
                       self.fit_theta, self.fit_cov, self.fit_inv, self.tile_end, self.tile_theta,
                       self.tile_cov, self.theta_ext, self.P_ext, self.resid, self.trace_k, self.trace_val,
                       self.Ainv, self.Zinv, self.aok, self.zok, self.esum)
        self.stretches: list[Stretch] = [Stretch("transition", 0, 0)]
        self.uncommitted: deque[tuple[int, Pattern]] = deque()  # (commit sample, pattern)
        # sum of the current stretch's committed thetas, left to right (its mean is the
        # reference of ``commit_consistent``): a ``settling.Settler`` may hand the patterns
        # themselves to stage 2 before the stretch ends
        self.theta_sum, self.committed = np.zeros(dim), 0

    @property
    def k(self) -> int:
        """The next sample's index (samples fed so far)."""
        return int(self.istate[K.K])

    @property
    def kappa(self) -> float:
        """How much wider the window estimates spread than their formula covariance says
        (``[detection] spread = "tiles"``; at least 1; 1 with "formula" or until known): the
        parameter test's thresholds are scaled by it."""
        return float(self.fstate[K.FS_KAPPA])

    def agreement_threshold(self) -> float:
        """The squared Mahalanobis distance within which two estimates agree: the parameter
        test's N-window F threshold times d, times kappa (the tiles' commit, the auxiliary
        model's refresh)."""
        return self.f_thresholds[0] * self.config.model.dim * self.kappa

    def feed(self, u: np.ndarray, y: np.ndarray) -> "ZoneTracker":
        u = np.ascontiguousarray(u, dtype=float)
        y = np.ascontiguousarray(y, dtype=float)
        i, n = 0, len(y)
        while i < n or self.istate[K.TRACE_PENDING]:
            i, code = K.advance(u, y, i, self.arrays)
            self.flush_tiles()
            if self.trace is not None:
                self.flush_trace()
            if code in EVENTS:
                k = int(self.istate[K.EVENT_K])
                self.commit(k)
                self.step_zones(k, code)
            else:
                self.commit(self.k)
        return self

    def step_zones(self, k: int, code: int) -> None:
        """The zone logic at an event of sample k (a return code of the loop)."""
        current = self.stretches[-1]
        fit_ok = self.istate[K.FIT_OK] == 1
        if code == K.ENTERED:
            self.reset_covariance()
            if self.model is not None:
                self.model.new_zone()
            self.istate[K.RESET_AT] = k
            self.commit_consistent(current, k, fit_ok)
            end = current.patterns[-1].end if current.patterns else current.start
            if current.patterns:
                current.end = end
                test = self.config.detection.tests[int(self.istate[K.FAILED])]
                self.begin(Stretch("transition", end, end, k, test))
            else:  # nothing committed: the stretch was a continuation of the transition
                self.stretches.pop()
        elif self.refresh(k, fit_ok, code == K.STUCK) == "same" and code == K.CONVERGED:
            self.close(current, k + 1)
            self.begin(Stretch("converged", k + 1, k + 1))
        self.istate[K.TILE_ORIGIN] = self.stretches[-1].start
        self.commit(k + 1)

    def begin(self, stretch: Stretch) -> None:
        self.stretches.append(stretch)
        self.theta_sum, self.committed = np.zeros(self.config.model.dim), 0

    def keep(self, stretch: Stretch, pattern: Pattern) -> None:
        """Commit ``pattern`` to the current ``stretch``."""
        stretch.patterns.append(pattern)
        self.theta_sum, self.committed = self.theta_sum + pattern.theta, self.committed + 1

    def reset_covariance(self) -> None:
        """Covariance resetting: P := p0 I (ELS: its extended P), theta kept, so the
        estimator 'wakes up'."""
        p0 = self.config.estimator.p0
        self.P[:] = p0 * np.eye(len(self.theta))
        self.P_ext[:] = p0 * np.eye(len(self.theta_ext))

    def refresh(self, k: int, fit_ok: bool, stuck: bool) -> str:
        """Offer the IV estimators' auxiliary model the converged (or ``stuck``) estimate and
        the raw record since the last reset. If the working regression changed, the zone goes on
        until the windows hold a full N samples of it; least squares never changes."""
        if self.model is None:
            return "same"
        threshold = self.agreement_threshold()
        raw = self.raw_record()[-(k + 1 - int(self.istate[K.RESET_AT])):]
        change, histories = self.model.refresh(self.theta, self.fit_cov if fit_ok else None, threshold,
                                               raw[:, 1], raw[:, 0], stuck)
        if histories is not None:
            self.theta[:] = self.model.theta
            self.x_hist[:], self.xf_hist[:], self.yf_hist[:] = histories["x"], histories["xf"], histories["yf"]
            self.uf_hist[:] = histories["uf"]
        if self.model.theta is not None:
            self.aux[:] = self.model.theta
            self.istate[K.HAS_AUX] = 1
        if change == "changed":
            self.reset_covariance()
            self.clear_windows()
            self.istate[K.STATE] = 0
        return change

    def clear_windows(self) -> None:
        """Forget every window sample (the working regression changed). The loop's inverses
        and energy sums need no reset: it recomputes them when a window fills again."""
        for array in (self.wcount, self.wphi, self.wz, self.wy, self.weps, self.R, self.r, self.yy,
                      self.Rzp, self.rz, self.Rzz):
            array[...] = 0
        self.istate[K.PREV_END] = -1  # the next window fit has no disjoint predecessor

    def raw_record(self) -> np.ndarray:
        """The raw (y, u) samples kept, oldest first: (min(count, 4 N), 2)."""
        count, size = int(self.istate[K.RAW_COUNT]), len(self.raw)
        i = count % size
        return np.concatenate([self.raw[i:], self.raw[:i]]) if count >= size else self.raw[:count]

    def window_rows(self, scale: int) -> tuple[np.ndarray, np.ndarray]:
        """(phi (n, d), y (n,)) of window ``scale`` in time order, oldest first."""
        off, size, count = int(self.offsets[scale]), int(self.sizes[scale]), int(self.wcount[scale])
        phi, y = self.wphi[off:off + size], self.wy[off:off + size]
        if count < size:
            return phi[:count], y[:count]
        i = count % size
        return np.concatenate([phi[i:], phi[:i]]), np.concatenate([y[i:], y[:i]])

    def commit_consistent(self, stretch: Stretch, k: int, fit_ok: bool) -> None:
        """On a detection at sample k: commit the waiting tiles that end before the estimated
        change point (and a window before the detection) and still agree with the stretch's
        committed patterns (F test at the parameter test's level); drop the rest, they may
        straddle the change."""
        threshold = self.agreement_threshold()
        if stretch.patterns and fit_ok:
            reference = self.theta_sum / self.committed
            # the window that fired may straddle the change, which biases the estimate late
            change = min(self.change_point(k, reference, self.fit_theta), k + 1 - self.config.detection.window)
            for _, p in self.uncommitted:
                diff = p.theta - reference
                if p.end > change or diff @ np.linalg.solve(p.cov, diff) > threshold:
                    break
                self.keep(stretch, p)
        self.uncommitted.clear()

    def change_point(self, k: int, before: np.ndarray, after: np.ndarray) -> int:
        """Most likely sample at which the model ``before`` (d,) gave way to ``after`` (d,),
        within the longest window: argmax over tau of sum_{t >= tau} (e_before^2 - e_after^2)."""
        phi, y = self.window_rows(len(self.sizes) - 1)
        gain = (y - phi @ before) ** 2 - (y - phi @ after) ** 2
        tail = np.cumsum(gain[::-1])[::-1]
        return k + 1 - len(y) + int(np.argmax(tail))

    def commit(self, now: int) -> None:
        while self.uncommitted and self.uncommitted[0][0] <= now:
            self.keep(self.stretches[-1], self.uncommitted.popleft()[1])

    def flush_tiles(self) -> None:
        n, lag = self.config.detection.window, self.config.detection.lag
        count = int(self.istate[K.NTILES])
        # one copy of the buffer, the patterns' arrays rows of it (less memory than a copy each)
        thetas, covs = self.tile_theta[:count].copy(), self.tile_cov[:count].copy()
        for j, end in enumerate(self.tile_end[:count].tolist()):
            self.uncommitted.append((end + lag, Pattern(end - n, end, thetas[j], covs[j])))
        self.istate[K.NTILES] = 0

    def flush_trace(self) -> None:
        count = int(self.istate[K.NTRACE])
        if count:
            self.trace.extend(self.trace_k[:count], self.trace_val[:count])
            self.istate[K.NTRACE] = 0

    def finish(self) -> list[Stretch]:
        """Commit what is left and close the last stretch at the last sample."""
        self.commit(np.iinfo(np.int64).max)
        last = self.stretches[-1]
        if last.kind == "converged" and not last.patterns:
            self.stretches.pop()
        self.close(self.stretches[-1], self.k)
        return self.stretches

    def close(self, stretch: Stretch, end: int) -> None:
        """End ``stretch`` at sample ``end``; a transition longer than the bound gets its reason."""
        stretch.end = end
        if stretch.kind == "transition" and end - stretch.start > ZONE_BOUND_WINDOWS * self.config.detection.window:
            stretch.reason = "model-mismatch"
