"""Issue 19: does the diagnosis hint name the faulted physical parameter? (run by hand)

    python bench/meaning.py --plant servo msd --snr 40 30 --seeds 30 --first-seed 100000 --jobs 2
    python bench/meaning.py ... --datasheet truth     # the hint told the true nominal parameters

Seeds: REPORT seeds are 100 000 and up; seeds below 100 000 are for development.

Each run (seed, plant, SNR) is a log of the accuracy benchmark's shape (bench/accuracy.py:
the exact-ZOH linear simulator, a PRBS, nominal, f1, f2, nominal, f3, f1, 30 s each on the
servo (0.02 s), 90 s on the msd (0.05 s)), but with a random plant and random faults as in
bench/realistic.py: the nominal physical parameters drawn over the ranges of
``sim.random_plants`` (servo: Kt = Kb = Km, La = 0 so the plant is second order as the ARX
model is; msd: m, c, k), and three faults, each one physical parameter of the linear plant
(servo Ra Kt Kb J F K2 K3, msd m c k) times a factor in 0.3-0.7 or 1.5-5, visible to a
linear model (``random_plants.MIN_DISTANCE``). The log is analysed from scratch (stage 1 +
stage 2, the default configuration); clusters are matched to conditions by the samples
(``sim.scoring.match_clusters``). For each fault condition whose cluster is not the
nominal's, the hint (``fdi_audit.meaning.suggest``) is asked with the plant's structure and
a "datasheet" of stated nominal values: ``--datasheet default`` (the default) the family's
built-in parameters, exactly what ``fdi-audit show --plant NAME`` uses, i.e. what a user
has; ``--datasheet truth`` the drawn plant's true nominal parameters (an oracle no user has,
kept to show how much of the result the datasheet's error costs).

Counted per (plant, SNR), over the fault clusters:
- named: the hint explains the cluster and its best entry is the true parameter alone, or
  a group of parameters not separately identifiable from the ARX model containing it;
- alone: ... and the true parameter is identifiable by itself (a group of one);
- covered: the true factor lies inside the interval the hint gives for the true parameter
  (of all fault clusters; "of named": over the named ones);
- no claim: the hint says no candidate explains the cluster."""

from __future__ import annotations

import argparse
import os
import sys
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: tiny matrices, many processes
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import run_tasks  # noqa: E402

from fdi_audit.config import load_config  # noqa: E402
from fdi_audit.meaning import Mean, Structure, known_plant, suggest  # noqa: E402
from fdi_audit.sim import simulate  # noqa: E402
from fdi_audit.sim.faults import Condition  # noqa: E402
from fdi_audit.sim.msd import MassSpringDamperParams  # noqa: E402
from fdi_audit.sim.random_plants import DRAW, FACTORS, MIN_DISTANCE, acceptable, distance  # noqa: E402
from fdi_audit.sim.scoring import match_clusters  # noqa: E402
from fdi_audit.sim.servo import ServoParams  # noqa: E402
from fdi_audit.stage1 import run_stage1  # noqa: E402
from fdi_audit.stage2 import DecisionDirectedClusterer, classify  # noqa: E402

SECONDS = {"servo": 30.0, "msd": 90.0}
SAMPLE_TIME = {"servo": 0.02, "msd": 0.05}
FAULTABLE = {"servo": ("Ra", "Kt", "Kb", "J", "F", "K2", "K3"), "msd": ("m", "c", "k")}


class Linear:
    """A linear plant as ``random_plants`` expects one (``linearised()``)."""

    def __init__(self, p):
        self.p = p

    def linearised(self):
        return self.p


def linear_plant(plant: str, rng: np.random.Generator):
    """A random second-order linear plant of the family, acceptable to ``random_plants``."""
    for _ in range(1000):
        r = DRAW[plant](rng)
        p = (ServoParams(Ra=r.Ra, La=0.0, Kt=r.Km, Kb=r.Km, J=r.J, F=r.F, K2=r.K2, K3=r.K3) if plant == "servo"
             else MassSpringDamperParams(m=r.m, c=r.c, k=r.k))
        if acceptable(Linear(p), SAMPLE_TIME[plant]):
            return p
    raise RuntimeError("no acceptable plant")


def faults(plant: str, base, rng: np.random.Generator) -> list[tuple[str, float, object]]:
    """Three visible faults (param, factor, params), each visible from nominal and the others."""
    chosen, out = [base], []
    ts = SAMPLE_TIME[plant]
    while len(out) < 3:
        key = FAULTABLE[plant][rng.integers(len(FAULTABLE[plant]))]
        low, high = FACTORS[rng.integers(2)]
        factor = float(f"{rng.uniform(low, high):.3g}")
        p = base.with_overrides({key: getattr(base, key) * factor})
        if acceptable(Linear(p), ts) and all(distance(Linear(q), Linear(p), ts) >= MIN_DISTANCE for q in chosen):
            chosen.append(p)
            out.append((key, factor, p))
    return out


def datasheet_plant(plant: str, datasheet: str, truth):
    """The KnownPlant the hint is given: the built-in defaults (as the CLI) or ``truth``."""
    return known_plant(plant) if datasheet == "default" else known_plant(plant, truth)


def one_run(task) -> list[dict]:
    seed, plant, snr, datasheet = task
    rng = np.random.default_rng([19, seed])
    base = linear_plant(plant, rng)
    drawn = faults(plant, base, rng)
    s = SECONDS[plant]
    names = [f"{k}*{f:g}" for k, f, _ in drawn]
    conds = [Condition("nominal", (), s)] + [Condition(n, ((k, getattr(p, k)),), s) for n, (k, _, p) in zip(names, drawn)]
    order = [conds[0], conds[1], conds[2], conds[0], conds[3], conds[1]]
    ts = SAMPLE_TIME[plant]
    r = simulate(order, seed=seed, snr_db=snr, sample_time=ts, base=base)
    cfg = load_config()
    clusterer = DecisionDirectedClusterer(cfg.clustering, cfg.model.dim)
    segments = classify([run_stage1(r.u, r.y, cfg)], clusterer)[0]
    matched = match_clusters(segments, r.condition, r.names)
    by_id = {c.id: c for c in clusterer.clusters}
    structure = Structure(cfg.model.na, cfg.model.nb, cfg.model.nk, ts)
    out = []
    nominal = matched.get("nominal")
    known = datasheet_plant(plant, datasheet, base)
    for name, (key, factor, _) in zip(names, drawn):
        cid = matched.get(name)
        row = {"seed": seed, "plant": plant, "snr": snr, "datasheet": datasheet, "param": key, "factor": factor,
               "status": "ok"}
        if nominal is None or cid is None or cid == nominal:
            row["status"] = "no cluster"
            out.append(row)
            continue
        n, f = by_id[nominal], by_id[cid]
        h = suggest(known, Mean.of(n.id, n.mean, n.covariance, n.count), Mean.of(f.id, f.mean, f.covariance, f.count),
                    structure)
        top = h.ranking[0]
        group = top.group or top.params
        row["explained"] = h.explained
        row["top"] = "+".join(top.params) if len(top.params) != 1 else "/".join(group)
        row["named"] = bool(h.explained and len(top.params) == 1 and key in group)
        row["alone"] = bool(row["named"] and len(group) == 1)
        members = top.members or [top]
        mine = [c for c in members if c.params == (key,)]
        row["covered"] = None
        if row["named"] and mine:
            lo, hi = mine[0].intervals[0]
            row["covered"] = bool(lo <= factor <= hi)
            row["interval"] = (lo, hi)
            row["estimate"] = mine[0].factors[0]
        out.append(row)
    return out


def summary(rows: list[dict]) -> None:
    cells = defaultdict(list)
    for r in rows:
        cells[(r["datasheet"], r["plant"], r["snr"])].append(r)
    print("| datasheet | plant | SNR [dB] | fault clusters | named [%] | alone [%] | covered [%] | covered of named [%] "
          "| no claim [%] | faults without own cluster |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (datasheet, plant, snr), rs in sorted(cells.items()):
        ok = [r for r in rs if r["status"] == "ok"]
        named = [r for r in ok if r["named"]]
        covered = sum(bool(r["covered"]) for r in ok)
        pct = (lambda a, b: f"{100 * a / b:.1f} ({a}/{b})" if b else "-")
        print(f"| {datasheet} | {plant} | {snr:g} | {len(ok)} | {pct(len(named), len(ok))} "
              f"| {pct(sum(r['alone'] for r in ok), len(ok))} | {pct(covered, len(ok))} | {pct(covered, len(named))} "
              f"| {pct(sum(not r['explained'] for r in ok), len(ok))} | {len(rs) - len(ok)} |")


def misses(rows: list[dict]) -> None:
    print("\nMisses (not named, or factor not covered):\n")
    for r in rows:
        if r["status"] == "ok" and (not r["named"] or r["covered"] is False):
            iv = r.get("interval")
            print(f"- {r['datasheet']} datasheet, seed {r['seed']} {r['plant']} {r['snr']:g} dB: "
                  f"true {r['param']} x{r['factor']:g}; hint "
                  f"{r['top']} explained={r['explained']}"
                  + (f", estimate x{r['estimate']:.3g} ({iv[0]:.3g}-{iv[1]:.3g})" if iv else ""))


def realistic(seed: int, plant: str, snr: float, datasheet: str) -> None:
    """One plant of bench/realistic.py (unmodelled dynamics: armature inductance or actuator
    lag, saturation, Coulomb friction, an encoder, a real clock), analysed as a user would;
    per fault cluster the changes against the nominal cluster and the hint's ranking, the
    hint given the built-in defaults (``datasheet`` "default") or the plant's true
    second-order linear parameters (La = 0 / no actuator lag; "truth") as its datasheet."""
    import realistic as rb
    from fdi_audit.meaning.assemble import meaning_of
    from fdi_audit.meaning.text import changes_line, hint_lines

    setting = rb.setting_of(seed, None, None, None)
    r = rb.simulate_run(seed, snr, plant, setting)
    cfg = load_config()
    result, condition = analysed(r, cfg)
    log = result.logs[0]
    base, schedule = rb.random_setup(plant, seed, rb.SECONDS[plant])
    lin = base.linearised()
    truth_sheet = (ServoParams(Ra=lin.Ra, La=0.0, Kt=lin.Kt, Kb=lin.Kb, J=lin.J, F=lin.F, K2=lin.K2, K3=lin.K3)
                 if plant == "servo" else MassSpringDamperParams(m=lin.m, c=lin.c, k=lin.k))
    truth = {rb.ROLES[i]: c.name for i, c in enumerate(dict((c.name, c) for c in schedule).values())}
    matched = match_clusters(log.segments, condition, r.names)
    cm = cfg.model
    structure = Structure(cm.na, cm.nb, cm.nk, log.log.sample_time)
    clusters = [{"id": c.id, "label": "nominal" if c.id == matched.get("nominal") else None, "count": c.count,
                 "mean": c.mean, "covariance": c.covariance} for c in result.clusters]
    print(f"\n### realistic {plant}, seed {seed}, {snr:g} dB, command {setting.command}: "
          f"{', '.join(f'{k} = {v}' for k, v in truth.items())}\n")
    known = datasheet_plant(plant, datasheet, truth_sheet)
    print(f"datasheet ({datasheet}): {known.params}\n")
    print("```")
    for role in rb.ROLES[1:]:
        cid = matched.get(role)
        c = next((c for c in clusters if c["id"] == cid), None)
        if c is None or cid == matched.get("nominal"):
            print(f"{role} ({truth.get(role)}): no cluster of its own")
            continue
        m = meaning_of(c, clusters, structure, None, known)
        print(f"{role} ({truth.get(role)}): cluster {cid}")
        print("\n".join(changes_line(m) + hint_lines(m["hint"], top=6)))
    print("```")


def analysed(r, cfg):
    """The realistic run as a user has it (bench/realistic.py's ``read_as_logged``, keeping
    the whole result for its clusters): (AnalysisResult, true condition per sample)."""
    import tempfile

    import fdi_audit
    from fdi_audit.logs import write_csv

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "log.csv"
        write_csv(path, r.t, r.u, r.y)
        result = fdi_audit.analyze(path, cfg, keep_samples=True)
    log = result.logs[0].log
    at = np.searchsorted(r.t, log.t0 + log.t + 1e-9 * log.sample_time, side="right") - 1
    return result, r.condition[np.clip(at, 0, len(r.t) - 1)]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plant", nargs="+", default=["servo", "msd"], choices=["servo", "msd"])
    ap.add_argument("--snr", type=float, nargs="+", default=[40, 30])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=100_000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--datasheet", nargs="+", default=["default"], choices=["default", "truth"],
                    help="the nominal values the hint is given: the plant family's built-in defaults (what the "
                         "CLI uses; default) or the drawn plant's true ones (an oracle)")
    ap.add_argument("--realistic", type=int, nargs="*", metavar="SEED",
                    help="instead: the realistic plants of these seeds (bench/realistic.py)")
    args = ap.parse_args(argv)
    if args.realistic is not None:
        for seed in args.realistic:
            for plant in args.plant:
                for snr in args.snr:
                    for datasheet in args.datasheet:
                        realistic(seed, plant, snr, datasheet)
        return
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    tasks = [(s, p, snr, d) for d in args.datasheet for p in args.plant for snr in args.snr for s in seeds]
    rows = [r for rs in run_tasks(tasks, args.jobs, one_run) for r in rs]
    print(f"seeds {seeds.start}..{seeds.stop - 1}\n")
    summary(rows)
    misses(rows)


if __name__ == "__main__":
    main()
