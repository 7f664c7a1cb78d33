"""Four audits of disjoint fleets at once into one registry, with `label` and `merge` run
while they write: no run lost, every pattern counted once, cluster ids never given twice.
Real processes on a real SQLite file and a real PostgreSQL server."""

import json
import subprocess
import sys
import time

import pytest

from fdi_audit.registry import Registry
from fdi_audit.registry.repository import export_data
from test_fleet import write_fleet

FLEETS = [[(f"run{k}.csv", schedule, 10 * f + k, 4 * f + k) for k, schedule in
           enumerate(("nominal:30,high-friction:30", "high-friction:30,nominal:30", "nominal:40"))]
          for f in range(4)]


def cli(*args, check=True):
    res = subprocess.run([sys.executable, "-m", "fdi_audit", *map(str, args)], capture_output=True, text=True,
                         timeout=300)
    assert not check or res.returncode == 0, res.stderr
    return res


def concurrent_audits_with_label_and_merge(folders, url):
    cli("db", "upgrade", "--registry", url)
    audits = [subprocess.Popen([sys.executable, "-m", "fdi_audit", "audit", str(d), "--registry", url],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for d in folders]
    merged = labelled = None
    while merged is None and any(a.poll() is None for a in audits):
        clusters = json.loads(cli("clusters", "--registry", url, "--json", check=False).stdout or "{}")
        ids = sorted(c["id"] for c in clusters.get("clusters", []))
        if len(ids) >= 2:
            labelled = cli("label", ids[0], "nominal", "--registry", url).returncode == 0
            merged = (ids[0], ids[1]) if cli("merge", ids[0], ids[1], "--registry", url).returncode == 0 else None
        time.sleep(0.2)
    for a in audits:
        _, err = a.communicate(timeout=300)
        assert a.returncode == 0, err
    return merged, labelled


@pytest.mark.slow
def test_four_concurrent_audits_lose_nothing(tmp_path, any_registry):
    folders = [write_fleet(tmp_path / f"fleet{f}", fleet) for f, fleet in enumerate(FLEETS)]
    url = str(any_registry)
    merged, labelled = concurrent_audits_with_label_and_merge(folders, url)
    assert merged and labelled, "the label and merge ran during the audits"
    with Registry(url, read_only=True) as reg, reg.session() as s:
        system = export_data(s)["systems"][0]
    assert len(system["runs"]) == sum(map(len, FLEETS))
    converged = sum(seg["patterns"] for r in system["runs"] for seg in r["segments"] if seg["kind"] == "converged")
    assert sum(c["count"] for c in system["clusters"]) == converged
    ids = [c["id"] for c in system["clusters"]]
    assert merged[1] not in ids and len(set(ids)) == len(ids)
    assert next(c for c in system["clusters"] if c["id"] == merged[0])["label"] == "nominal"
    counter = json.loads(cli("clusters", "--registry", url, "--json").stdout)
    assert all(c["id"] != merged[1] for c in counter["clusters"])
