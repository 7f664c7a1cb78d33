"""Model structure from data (``stage1.structure``) on plants of known structure (run by hand).

    python bench/structure.py --snr 40 30 --seeds 50 --first-seed 100000
    python bench/structure.py --realistic --seeds 25 --first-seed 100000 [--command prbs]

Part 1 (linear): five plants, each simulated over the head analyze chooses from
(``stage1.structure.head_samples`` of the default window: 1200 samples at 0.02 s) with
the simulator's PRBS (variance 0.2, clock 5) and white sensor noise at the SNR:
  first      1 / (0.2 s + 1), zero-order hold                        ARX(1, 1, 1)
  servo      the paper's position servo                              ARX(2, 2, 1)
  third      poles 0.9, 0.7 +- 0.4j, B = g (q^-1 + 0.6 q^-2)          ARX(3, 2, 1)
  delay      the paper's servo with 2 samples more dead time         ARX(2, 2, 3)
  third-zoh  60 / ((s + 2)(s + 5)(s + 6)), zero-order hold           ARX(3, 3, 1)
A run recovers the structure when (na, nb, nk) is exactly the true one. third-zoh shows a
limit: its b1 and b3 (the sampling zeros, 1/6 of the gain each) act on a PRBS held for 5
samples almost as b2 does, so a smaller B fits as well and is taken.
Part 2 (``--realistic``): ``simulate --realistic --random-plant`` logs (servo and msd,
the mixed operational command or ``--command``, 1 % clock jitter, 0.3 % dropped samples), written as CSV
and read as analyze reads them (``analysis.structure.read_head``): what is chosen, how
often, and whether the same plant under another seed (command and noise) gets the same."""

from __future__ import annotations

import argparse
import collections
import time

import numpy as np
from scipy.signal import cont2discrete, lfilter

from fdi_audit.config import Config
from fdi_audit.sim import ServoParams, true_arx
from fdi_audit.sim.prbs import prbs
from fdi_audit.stage1.structure import StructureError, choose_structure, head_samples as head

TS = 0.02


def zoh_arx(num, den, ts: float = TS) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) polynomials in q^-1 (A[0] = 1) of the zero-order-hold discretisation of num/den."""
    b, a, _ = cont2discrete((num, den), ts, method="zoh")
    b = np.trim_zeros(np.ravel(b), "f")
    b = np.concatenate([np.zeros(len(a) - len(b)), b])  # pad to the leading q^0 term
    return np.asarray(a, float), b / a[0]


def plants() -> dict[str, tuple[tuple[int, int, int], np.ndarray, np.ndarray]]:
    """name -> (true (na, nb, nk), A, B) with B's leading zeros the dead time."""
    arx = true_arx(ServoParams(), TS)
    a_servo = np.concatenate([[1.0], -np.array(arx["theta"][:2])])
    b_servo = np.concatenate([[0.0], arx["theta"][2:]])
    a1, b1 = zoh_arx([1.0], [0.2, 1.0])
    a3 = np.real(np.poly([0.9, 0.7 + 0.4j, 0.7 - 0.4j]))
    b3 = np.array([0.0, 1.0, 0.6]) * a3.sum() / 1.6  # unit static gain
    a3z, b3z = zoh_arx([60.0], np.poly([-2.0, -5.0, -6.0]))
    return {"first": ((1, 1, 1), a1, b1), "servo": ((2, 2, 1), a_servo, b_servo), "third": ((3, 2, 1), a3, b3),
            "delay": ((2, 2, 3), a_servo, np.concatenate([[0.0, 0.0], b_servo])),
            "third-zoh": ((3, 3, 1), a3z, b3z)}


def linear_log(a: np.ndarray, b: np.ndarray, seed: int, snr: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """u (PRBS) and y = B/A u + white sensor noise at ``snr`` dB, n samples, the plant at
    rest at the start (as in ``simulate``)."""
    rng = np.random.default_rng(seed)
    u = prbs(n, rng)
    clean = lfilter(b, a, u)
    y = clean + rng.normal(0.0, np.std(clean) / 10 ** (snr / 20), n)
    return u, y


def head_samples() -> int:
    return head(Config().detection.window)


def part_linear(snrs, seeds) -> None:
    n = head_samples()
    for snr in snrs:
        for name, (true, a, b) in plants().items():
            picks = collections.Counter()
            cpu = time.process_time()
            for seed in seeds:
                u, y = linear_log(a, b, seed, snr, n)
                c = choose_structure(u, y)
                picks[c.na, c.nb, c.nk] += 1
            cpu = (time.process_time() - cpu) / len(seeds)
            hit = picks[true]
            others = ", ".join(f"ARX{k}: {v}" for k, v in picks.most_common() if k != true) or "none"
            print(f"{snr:g} dB {name:9s} true ARX{true}: {hit}/{len(seeds)} recovered "
                  f"({100 * hit / len(seeds):.0f} %); others {others}; {cpu * 1000:.0f} ms CPU each")


def part_realistic(seeds, snr: float, command: str = "mixed") -> None:
    """Each plant (drawn from the seed) twice: with its own seed's command and noise, and
    with seed + 1's (``--seed`` of ``simulate`` draws both; here the plant is kept)."""
    import tempfile
    from pathlib import Path

    from fdi_audit.analysis import Selectors
    from fdi_audit.analysis.structure import read_head
    from fdi_audit.logs import write_log
    from fdi_audit.sim.realistic import random_setup, real_plant, simulate_realistic

    n = head_samples()
    with tempfile.TemporaryDirectory() as tmp:
        for plant in ("servo", "msd"):
            picks, same, both, cpu = collections.Counter(), 0, 0, 0.0
            for seed in seeds:
                base, schedule = random_setup(plant, seed, 40.0, None)
                ts = real_plant(plant, base).sample_time
                got = []
                for run in (seed, seed + 1):
                    r = simulate_realistic(schedule, seed=run, sample_time=ts, snr_db=snr, jitter=0.01, drop=0.003,
                                           command=command, base=base)
                    path = Path(tmp) / f"{plant}-{run}.csv"
                    write_log(path, r.t, r.u, r.y)
                    start = time.process_time()
                    u, y = read_head(str(path), Selectors(), n)
                    try:
                        c = choose_structure(u, y)
                        got.append((c.na, c.nb, c.nk))
                    except StructureError:
                        got.append("unexcited")
                    cpu += time.process_time() - start
                picks[got[0]] += 1
                both += "unexcited" not in got
                same += "unexcited" not in got and got[0] == got[1]
            print(f"realistic {plant} {command} {snr:g} dB, {len(seeds)} plants: "
                  + ", ".join(f"{'ARX' if k != 'unexcited' else ''}{k}: {v}" for k, v in picks.most_common())
                  + f"; the same under another seed's command and noise: {same} of the {both} chosen twice; "
                  f"{cpu / 2 / len(seeds) * 1000:.0f} ms CPU each (read + choose)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--snr", type=float, nargs="+", default=[40.0, 30.0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=100000)
    ap.add_argument("--realistic", action="store_true", help="part 2 instead of part 1")
    ap.add_argument("--command", default="mixed", help="part 2: the realistic command (mixed, prbs, steps, ...)")
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    if args.realistic:
        for snr in args.snr:
            part_realistic(seeds, snr, args.command)
    else:
        part_linear(args.snr, seeds)


if __name__ == "__main__":
    main()
