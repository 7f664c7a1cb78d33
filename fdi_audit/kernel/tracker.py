"""``CompiledZoneTracker``: stage 1 with the per-sample work in C (``_stage1``, built from
``_stage1.c`` and ``stage1_loop.h`` when the package is installed).

The tracker is a ``ZoneTracker`` whose numeric state (estimator, windows, raw samples,
detector state) lives in flat arrays the kernel advances in place. The kernel returns at
the rare events (the zone converges or a transition begins) and Python then runs the
reference ``ZoneTracker.step_zones`` unchanged on the same state, synchronised into the
reference objects; tiles are buffered by the kernel and turned into ``Pattern`` objects in
bulk. Memory is fixed (windows, 4 N raw samples, a tile buffer) plus the output stretches.

Importing this module raises ImportError when the extension is missing, or when its C
sources sit beside it (an editable install, a source tree) and it was built from others."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from fdi_audit.config import RESIDUAL_TESTS, Config
from fdi_audit.detection.window import WindowFit
from fdi_audit.estimation import ELS, RLS, KalmanTracker, RecursiveIV
from fdi_audit.kernel import _stage1 as K
from fdi_audit.pipeline import Pattern, ZoneTracker

#: the files hatch_build.py hashes, in this order, into ``_stage1.SOURCE_SHA256``
SOURCES = ("_stage1.c", "stage1_loop.h")


def check_built() -> None:
    """Refuse an extension built from other sources than those beside it (edited since)."""
    paths = [Path(K.__file__).with_name(name) for name in SOURCES]
    if all(p.is_file() for p in paths):
        if hashlib.sha256(b"".join(p.read_bytes() for p in paths)).hexdigest() != K.SOURCE_SHA256:
            raise ImportError(f"{K.__file__} was built from other sources than the ones beside it: "
                              "rebuild it (pip install -e . in a source tree)")


check_built()


class CompiledZoneTracker(ZoneTracker):
    """Drop-in ``ZoneTracker`` for every estimator (rls, els, iv, sriv, auto, kalman), its
    ``trace`` recorded by the loop in the same pass when ``trace_every`` > 0."""

    def __init__(self, config: Config, trace_every: int = 0, tile_capacity: int = 4096,
                 trace_capacity: int = 4096):
        super().__init__(config, trace_every)
        est = self.estimator
        kinds = {RLS: K.KIND_RLS, RecursiveIV: K.KIND_IV, ELS: K.KIND_ELS, KalmanTracker: K.KIND_KALMAN}
        kind = next((v for c, v in kinds.items() if isinstance(est, c)), None)
        if kind is None:
            raise TypeError(f"the compiled stage 1 does not cover {type(est).__name__}")
        m, d = config.model, config.detection
        dim = m.dim
        self.is_iv, self.is_els, self.is_kalman = kind == K.KIND_IV, kind == K.KIND_ELS, kind == K.KIND_KALMAN
        nc = est.nc if self.is_els else 0
        self.icfg = np.zeros(16, np.int64)
        self.icfg[K.TRACE_EVERY] = trace_every
        self.icfg[K.NA], self.icfg[K.NB], self.icfg[K.NK] = m.na, m.nb, m.nk
        self.icfg[K.FIRST] = self.first
        self.icfg[K.KIND], self.icfg[K.NC] = kind, nc
        self.icfg[K.PREFILTER] = 1 if self.is_iv and est.prefilter else 0
        self.icfg[K.WINDOW] = d.window
        self.icfg[K.LAGS] = d.lags
        self.icfg[K.NSCALES] = len(self.windows)
        self.icfg[K.ENERGY_ABS] = d.energy_threshold is not None
        self.icfg[K.TRACE_ABS] = d.trace_threshold is not None
        self.icfg[K.NTESTS] = len(d.tests)
        self.icfg[K.TILE_CAP] = tile_capacity
        self.icfg[K.FIT_NEED] = max([2 if t == "parameter" or (t == "energy" and d.energy_threshold is None) else
                                     1 if t == "trace" and d.trace_threshold is None else 0 for t in d.tests])
        self.fcfg = np.zeros(7)
        self.fcfg[K.FORGET] = 1.0 if self.is_kalman else config.estimator.forgetting  # filterpy has none
        self.fcfg[K.PROCESS_NOISE] = config.estimator.process_noise if self.is_kalman else 0.0
        self.fcfg[K.WHITE_Z], self.fcfg[K.MEAN_Z] = d.whiteness_z, d.mean_z
        self.fcfg[K.ENERGY_THR] = d.energy_threshold or 0.0
        self.fcfg[K.TRACE_THR] = d.trace_threshold or 0.0
        self.fcfg[K.ENERGY_FACTOR] = self.detector.energy_factor
        self.tests = np.array([RESIDUAL_TESTS.index(t) for t in d.tests], np.int64)
        self.fthr = np.array(self.detector.f_thresholds, float)
        self.istate = np.zeros(12, np.int64)
        self.fstate = np.zeros(1)
        self.theta = np.zeros(dim)
        self.P = np.zeros((dim, dim))
        self.aux = np.zeros(dim)
        self.theta_ext, self.P_ext, self.resid = np.zeros(dim + nc), np.zeros((dim + nc) ** 2), np.zeros(nc)
        na = m.na
        self.x_hist, self.xf_hist, self.yf_hist = np.zeros(na), np.zeros(na), np.zeros(na)
        self.uf_hist = np.zeros(max(na, m.nb))
        # window buffers: the reference objects' arrays become views of packed arrays
        sizes = [w.size for w in self.windows]
        self.sizes = np.array(sizes, np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        total, S = int(sum(sizes)), len(sizes)
        self.wphi, self.wz = np.zeros((total, dim)), np.zeros((total, dim))
        self.wy, self.weps = np.zeros(total), np.zeros(total)
        for w, o, s in zip(self.windows, self.offsets, sizes):
            w.phi, w.z, w.y, w.eps = (self.wphi[o:o + s], self.wz[o:o + s],
                                      self.wy[o:o + s], self.weps[o:o + s])
        self.wcount = np.zeros(S, np.int64)
        self.R, self.Rzp, self.Rzz = (np.zeros((S, dim, dim)) for _ in range(3))
        self.r, self.rz = np.zeros((S, dim)), np.zeros((S, dim))
        self.yy = np.zeros(S)
        self.rawbuf = self.raw.phi  # (4 N, 2): (y, u); its sums are never read
        self.fit_theta, self.fit_cov, self.fit_inv = np.zeros(dim), np.zeros((dim, dim)), np.zeros((dim, dim))
        self.tile_end = np.zeros(tile_capacity, np.int64)
        self.tile_theta = np.zeros((tile_capacity, dim))
        self.tile_cov = np.zeros((tile_capacity, dim, dim))
        cap = trace_capacity if trace_every > 0 else 0
        self.trace_k, self.trace_val = np.zeros(cap, np.int64), np.zeros((cap, dim + 3))
        # the loop's own per-window state (stage1_loop.h, window_update): inverses of Rzp and
        # Rzz kept by rank-one updates while the window is full (valid where aok, zok are 1) and
        # the running sum of eps^2; recomputed whenever a window fills, so Python never sets them
        self.Ainv, self.Zinv = np.zeros((S, dim, dim)), np.zeros((S, dim, dim))
        self.aok, self.zok, self.esum = np.zeros(S, np.int64), np.zeros(S, np.int64), np.zeros(S)

    # ---- state: reference objects <-> packed arrays
    def pack(self) -> None:
        est, det, st = self.estimator, self.detector, self.istate
        st[K.K] = self.k
        st[K.STATE] = det.state == "converged"
        st[K.TILE_ORIGIN] = self.stretches[-1].start
        st[K.RAW_COUNT] = self.raw.count
        st[K.RESET_AT] = self.reset_at
        st[K.NTILES] = 0
        self.theta[:] = est.theta
        self.P[:] = est.P
        if self.is_els:
            self.theta_ext[:], self.P_ext[:], self.resid[:] = est.theta_ext, est.P_ext.ravel(), est.residuals
        if self.is_iv:
            st[K.HAS_AUX] = est.auxiliary is not None
            if est.auxiliary is not None:
                self.aux[:] = est.auxiliary
                self.x_hist[:], self.xf_hist[:] = est.x_hist, est.xf_hist
                self.yf_hist[:], self.uf_hist[:] = est.yf_hist, est.uf_hist
        for s, w in enumerate(self.windows):
            self.wcount[s] = w.count
            self.R[s], self.r[s], self.yy[s] = w.R, w.r, w.yy
            self.Rzp[s], self.rz[s], self.Rzz[s] = w.Rzp, w.rz, w.Rzz

    def unpack(self) -> None:
        est, det, st = self.estimator, self.detector, self.istate
        self.k = int(st[K.K])
        self.raw.count = int(st[K.RAW_COUNT])
        det.state = "converged" if st[K.STATE] else "transition"
        if self.is_els:
            de = len(self.theta_ext)
            est.theta_ext, est.P_ext = self.theta_ext.copy(), self.P_ext.reshape(de, de).copy()
            est.residuals = self.resid.copy()
        elif self.is_kalman:
            est.kf.x, est.kf.P = self.theta[:, None].copy(), self.P.copy()
        else:
            est.theta = self.theta.copy()
            est.P = self.P.copy()
        if self.is_iv and est.auxiliary is not None:
            est.x_hist, est.xf_hist = self.x_hist.copy(), self.xf_hist.copy()
            est.yf_hist, est.uf_hist = self.yf_hist.copy(), self.uf_hist.copy()
        for s, w in enumerate(self.windows):
            w.count = int(self.wcount[s])
            w.R, w.r, w.yy = self.R[s].copy(), self.r[s].copy(), float(self.yy[s])
            w.Rzp, w.rz, w.Rzz = self.Rzp[s].copy(), self.rz[s].copy(), self.Rzz[s].copy()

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

    def state_arrays(self) -> tuple:
        """The packed state in the argument order of ``_stage1.advance`` after (u, y, start)."""
        return (self.icfg, self.fcfg, self.tests, self.fthr, self.istate, self.fstate,
                self.theta, self.P, self.u_hist, self.y_hist, self.aux, self.x_hist, self.xf_hist,
                self.yf_hist, self.uf_hist, self.rawbuf, self.offsets, self.sizes, self.wcount,
                self.wphi, self.wz, self.wy, self.weps, self.R, self.r, self.yy, self.Rzp, self.rz,
                self.Rzz, self.fit_theta, self.fit_cov, self.fit_inv, self.tile_end, self.tile_theta,
                self.tile_cov, self.theta_ext, self.P_ext, self.resid, self.trace_k, self.trace_val,
                self.Ainv, self.Zinv, self.aok, self.zok, self.esum)

    def advance(self, u: np.ndarray, y: np.ndarray, start: int) -> tuple[int, int]:
        """Run the loop from ``start`` to the next event: (next index, return code)."""
        return K.advance(u, y, start, self.state_arrays())

    def feed(self, u: np.ndarray, y: np.ndarray) -> "CompiledZoneTracker":
        u = np.ascontiguousarray(u, dtype=float)
        y = np.ascontiguousarray(y, dtype=float)
        i, n = 0, len(y)
        det = self.detector
        while i < n:
            self.pack()
            i, code = self.advance(u, y, i)
            self.unpack()
            self.flush_tiles()
            if self.trace is not None:
                self.flush_trace()
            if code in (K.CONVERGED, K.ENTERED, K.STUCK):
                k = int(self.istate[K.EVENT_K])
                self.commit(k)
                det.entered, det.converged = code == K.ENTERED, code == K.CONVERGED
                if code == K.ENTERED:
                    det.failed = self.config.detection.tests[int(self.istate[K.FAILED])]
                det.fit = (WindowFit(self.fit_theta.copy(), float(self.fstate[0]), self.fit_cov.copy(),
                                     self.fit_inv.copy()) if self.istate[K.FIT_OK] == 1 else None)
                self.k = k
                self.step_zones()
                if self.trace is not None and k % self.trace.every == 0:  # after the zone logic, as the reference
                    self.trace.record(k, self.estimator.theta, self.windows[0], det)
                self.k = k + 1
            else:
                self.commit(self.k)
        return self
