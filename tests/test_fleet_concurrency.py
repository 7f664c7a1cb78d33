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


#: an audit that, once its first log is written, says so (``marker``) and waits for ``go``
PAUSING_AUDIT = """
import pathlib, sys, time
from fdi_audit import audit
folder, url, marker, go = sys.argv[1:]
def hold(p):
    if p.phase == "stage1" and p.committed >= 1 and not pathlib.Path(marker).exists():
        pathlib.Path(marker).write_text("x")
        while not pathlib.Path(go).exists():
            time.sleep(0.05)
sys.exit(1 if audit([folder], registry=url, batch=1, progress=hold).failed else 0)
"""


def concurrent_audits_with_label_and_merge(folders, url, tmp_path):
    """Four audits in their own processes; once each has written its first log (and while
    all four still have logs to write), `label` and `merge`; then the audits go on."""
    cli("db", "upgrade", "--registry", url)
    go = tmp_path / "go"
    markers = [tmp_path / f"written{i}" for i in range(len(folders))]
    audits = [subprocess.Popen([sys.executable, "-c", PAUSING_AUDIT, str(d), url, str(m), str(go)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
              for d, m in zip(folders, markers)]
    try:
        deadline = time.monotonic() + 240
        while not all(m.exists() for m in markers):
            assert all(a.poll() is None for a in audits) and time.monotonic() < deadline
            time.sleep(0.1)
        ids = sorted(c["id"] for c in json.loads(cli("clusters", "--registry", url, "--json").stdout)["clusters"])
        assert len(ids) >= 2, ids
        cli("label", ids[0], "nominal", "--registry", url)
        cli("merge", ids[0], ids[1], "--registry", url)
    finally:
        go.write_text("x")
    for a in audits:
        _, err = a.communicate(timeout=300)
        assert a.returncode == 0, err
    return ids[0], ids[1]


@pytest.mark.slow
def test_four_concurrent_audits_lose_nothing(tmp_path, any_registry):
    folders = [write_fleet(tmp_path / f"fleet{f}", fleet) for f, fleet in enumerate(FLEETS)]
    url = str(any_registry)
    merged = concurrent_audits_with_label_and_merge(folders, url, tmp_path)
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
