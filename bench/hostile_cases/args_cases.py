"""Hostile arguments: huge and odd ids, 100 kB and invalid-UTF-8 labels, missing files,
directories, FIFOs (with and without a writer), links to (private) /dev/zero, /dev/null
and /dev/urandom nodes, bad output paths and output onto devices, --debug after the
command, --help text."""

from __future__ import annotations

import os
import shutil
import threading
import time

from .harness import Case, device_kept, device_link, device_node

HUGE = "99999999999999999999999"


def _fifo(name):
    def setup(case_dir, ctx):
        os.mkfifo(case_dir / name)
    return setup


def _fifo_with_writer(name):
    """A FIFO and a thread that writes a good CSV into it once a reader opens it."""
    def setup(case_dir, ctx):
        path = case_dir / name
        os.mkfifo(path)
        data = (ctx.inputs / "good.csv").read_bytes()
        stop = threading.Event()

        def writer():
            while not stop.is_set():
                try:
                    fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
                except OSError:  # ENXIO: no reader yet
                    time.sleep(0.01)
                    continue
                try:
                    os.set_blocking(fd, True)
                    os.write(fd, data)
                except OSError:
                    pass
                finally:
                    os.close(fd)
        th = threading.Thread(target=writer, daemon=True)
        th.start()

        def cleanup():
            stop.set()
            th.join(2)
        return cleanup
    return setup


def _loop(name):
    def setup(case_dir, ctx):
        os.symlink(name + ".b", case_dir / name)
        os.symlink(name, case_dir / (name + ".b"))
    return setup


def _dir(name):
    def setup(case_dir, ctx):
        (case_dir / name).mkdir()
    return setup


def _copy_good_as(name: bytes):
    def setup(case_dir, ctx):
        shutil.copyfile(ctx.inputs / "good.csv", os.path.join(os.fsencode(case_dir), name))
    return setup


def check_debug_accepted(proc, where) -> str | None:
    if "No such option" in proc.stderr:
        return "--debug after the command is 'No such option' (defect 21)"
    return None


def check_help_brackets(proc, where) -> str | None:
    if "Sample time [s]" not in proc.stdout:
        return "--help drops '[s]' from 'Sample time [s]' (defect 22)"
    return None


def label_length(n):
    def check(proc, where):
        import sqlite3
        if proc.exit != 0:
            return None
        con = sqlite3.connect(where["reg"])
        (label,) = con.execute("SELECT label FROM clusters WHERE id = 1").fetchone()
        con.close()
        return None if label is None or len(label) <= 500 else f"stored a label of {len(label)} characters"
    return check


def cases(ctx, inp) -> list[Case]:
    out = []
    cli = "cli-config"
    # ids
    for cmd, argv in (("show", ["show", HUGE]), ("label", ["label", HUGE, "x"]), ("forget", ["forget", HUGE]),
                      ("merge", ["merge", "1", HUGE]), ("merge-first", ["merge", HUGE, "1"]),
                      ("plot", ["plot", HUGE, "-o", "{CASE}/p.png"]),
                      ("report", ["report", HUGE, "--html", "{CASE}/r.html"])):
        out.append(Case(f"args/huge-id/{cmd}", cli, argv, "refuse", readonly=cmd in ("show", "plot", "report"),
                        smoke=cmd == "label"))
    for cmd, argv in (("show", ["show", "--", "-1"]), ("label", ["label", "--", "-1", "x"]),
                      ("forget", ["forget", "0"]), ("merge", ["merge", "1", "1"]), ("merge-missing", ["merge", "1", "999"]),
                      ("show-missing", ["show", "999"]), ("forget-missing", ["forget", "999"]),
                      ("plot-missing", ["plot", "999", "-o", "{CASE}/p.png"]),
                      ("plot-not-id-not-file", ["plot", "abc", "-o", "{CASE}/p.png"]),
                      ("report-missing", ["report", "999", "--html", "{CASE}/r.html"])):
        out.append(Case(f"args/odd-id/{cmd}", cli, argv, "refuse",
                        readonly=cmd.startswith(("show", "plot", "report"))))
    # labels
    out.append(Case("args/label-100kB/label", cli, ["label", "1", "x" * 100_000], "refuse", smoke=True,
                    check=label_length(500)))
    out.append(Case("args/label-501-chars/label", cli, ["label", "1", "x" * 501], "refuse", check=label_length(500)))
    out.append(Case("args/label-500-chars/label", cli, ["label", "1", "x" * 500], "accept"))
    out.append(Case("args/label-invalid-utf8/label", cli, ["label", "1", os.fsencode("caf\udce9 \udcff")], "either",
                    smoke=True))
    out.append(Case("args/label-newline/label", cli, ["label", "1", "two\nlines"], "either"))
    out.append(Case("args/label-ansi-escape/label", cli, ["label", "1", "\x1b[2J\x1b[31mred"], "either"))
    out.append(Case("args/label-whitespace/label", cli, ["label", "1", "   "], "refuse"))
    out.append(Case("args/label-unicode/label", cli, ["label", "1", "Reibung \u2191 \u05e9\u05dc\u05d5\u05dd \U0001f527"],
                    "accept"))
    out.append(Case("args/label-and-clear/label", cli, ["label", "1", "x", "--clear"], "refuse"))
    # log paths
    log_cmds = {"analyze": ["analyze", "{CASE}/LOG", "-q"], "inspect": ["inspect", "{CASE}/LOG"],
                "calibrate": ["calibrate", "{CASE}/LOG"], "plot": ["plot", "{CASE}/LOG", "-o", "{CASE}/p.png"],
                "import": ["import", "{CASE}/LOG"]}
    kinds = {
        "missing": (None, list(log_cmds), 20),
        "directory": (_dir, list(log_cmds), 20),
        "fifo-no-writer": (_fifo, list(log_cmds), 15),
        "fifo-with-writer": (_fifo_with_writer, ["analyze", "inspect", "calibrate"], 40),
        "dev-zero-symlink": (lambda n: device_link(n, "zero"), list(log_cmds), 15),
        "dev-null-symlink": (lambda n: device_link(n, "null"), ["analyze", "inspect", "import"], 15),
        "dev-urandom-symlink": (lambda n: device_link(n, "urandom"), ["analyze", "inspect"], 15),
        "symlink-loop": (_loop, ["analyze", "inspect", "import"], 15),
    }
    for kind, (maker, cmds, timeout) in kinds.items():
        for cmd in cmds:
            name = "log.json" if cmd == "import" else "log.csv"
            argv = [a.replace("LOG", name) for a in log_cmds[cmd]]
            expect = "either" if kind == "fifo-with-writer" else "refuse"
            area = "registry" if cmd == "import" else "csv-input"
            out.append(Case(f"args/log-{kind}/{cmd}", area, argv, expect, setup=maker(name) if maker else None,
                            readonly=cmd in ("inspect", "calibrate", "plot"), timeout=timeout,
                            smoke=(kind, cmd) in {("fifo-no-writer", "analyze"), ("dev-zero-symlink", "inspect")}))
    out.append(Case("args/log-invalid-utf8-name/analyze", "csv-input", ["analyze", b"bad-\xff.csv", "-q"], "either",
                    setup=_copy_good_as(b"bad-\xff.csv")))  # relative: the case runs in its directory
    out.append(Case("args/log-name-with-newline/analyze", "csv-input", ["analyze", "a\nb.csv", "-q"], "either",
                    setup=_copy_good_as(b"a\nb.csv")))
    out.append(Case("args/log-path-too-long/analyze", "csv-input", ["analyze", "{CASE}/" + "x" * 5000 + ".csv"],
                    "refuse"))
    out.append(Case("args/same-log-twice/analyze", "csv-input", ["analyze", "{IN}/good.csv", "{IN}/good.csv", "-q"],
                    "accept"))
    out.append(Case("args/good-then-missing/analyze", "csv-input",
                    ["analyze", "{IN}/third.csv", "{CASE}/missing.csv", "-q"], "refuse"))
    out.append(Case("args/good-then-binary/analyze", "csv-input",
                    ["analyze", "{IN}/third.csv", "{IN}/csv/binary-garbage.csv", "-q"], "refuse"))
    # output paths
    for cmd, argv in (("export-dir", ["export", "{CASE}"]),
                      ("export-missing-dir", ["export", "{CASE}/nope/e.json"]),
                      ("plot-into-dir", ["plot", "1", "-o", "{CASE}"]),
                      ("plot-bad-extension", ["plot", "1", "-o", "{CASE}/p.xyz"]),
                      ("plot-bad-figure", ["plot", "1", "-o", "{CASE}/p.png", "--figure", "bogus"]),
                      ("plot-bad-pair", ["plot", "1", "-o", "{CASE}/p.png", "--pair", "a1,zz"]),
                      ("report-missing-dir", ["report", "1", "--html", "{CASE}/nope/r.html"])):
        area = "registry" if cmd.startswith("export") else "cli-config"
        out.append(Case(f"args/output-{cmd}/{cmd.split('-')[0]}", area, argv, "refuse", readonly=True,
                        timeout=150 if cmd.startswith(("plot", "report")) else 30))
    # outputs onto a character device (a private copy of /dev/full or /dev/null): an error,
    # or a write through it, never a rename that replaces the device node
    for cmd, argv, name, kind, expect in (
            ("export", ["export", "{CASE}/full.json"], "full.json", "full", "refuse"),
            ("export", ["export", "{CASE}/null.json"], "null.json", "null", "either"),
            ("plot", ["plot", "1", "-o", "{CASE}/full.png"], "full.png", "full", "refuse"),
            ("report", ["report", "1", "--html", "{CASE}/full.html"], "full.html", "full", "refuse"),
            ("report", ["report", "1", "--html", "{CASE}/null.html"], "null.html", "null", "either")):
        area = "registry" if cmd == "export" else "cli-config"
        out.append(Case(f"args/output-dev-{kind}/{cmd}", area, argv, expect, setup=device_node(name, kind),
                        check=device_kept(name), readonly=True, timeout=150 if cmd != "export" else 30,
                        smoke=(cmd, kind) == ("export", "full")))
    out.append(Case("args/debug-after-command/analyze", "cli-config", ["analyze", "{CASE}/missing.csv", "--debug"],
                    "refuse", check=check_debug_accepted, smoke=True, debug=True))
    out.append(Case("args/help-square-brackets/analyze", "cli-config", ["analyze", "--help"], "accept",
                    check=check_help_brackets, registry="empty"))
    return out
