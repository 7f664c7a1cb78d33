"""Hostile configuration: TOML files with wrong types, out-of-range values, inf/nan, a
directory; the same through the command-line flags. Through analyze and calibrate."""

from __future__ import annotations

import os

from .harness import Case, device_kept, device_link, device_node

AREA = "cli-config"

# name -> (TOML text, expect)
TOMLS = {
    "window-float": ("[detection]\nwindow = 150.5\n", "refuse"),
    "window-inf": ("[detection]\nwindow = inf\n", "refuse"),
    "window-nan": ("[detection]\nwindow = nan\n", "refuse"),
    "window-1e11": ("[detection]\nwindow = 100000000000\n", "refuse"),
    "window-2^63": ("[detection]\nwindow = 9223372036854775807\n", "refuse"),
    "window-zero": ("[detection]\nwindow = 0\n", "refuse"),
    "window-negative": ("[detection]\nwindow = -5\n", "refuse"),
    "window-string": ("[detection]\nwindow = \"150\"\n", "refuse"),
    "window-bool": ("[detection]\nwindow = true\n", "refuse"),
    "window-longer-than-log": ("[detection]\nwindow = 5000\n", "refuse"),
    "lags-huge": ("[detection]\nlags = 1000000000\n", "refuse"),
    "tests-unknown": ("[detection]\ntests = [\"bogus\"]\n", "refuse"),
    "tests-string": ("[detection]\ntests = \"parameter\"\n", "refuse"),
    "tests-empty": ("[detection]\ntests = []\n", "either"),
    "energy-threshold-negative": ("[detection]\nenergy_threshold = -1.0\n", "refuse"),
    "parameter-alpha-1.5": ("[detection]\nparameter_alpha = 1.5\n", "refuse"),
    "parameter-scales-garbage": ("[detection]\nparameter_scales = [0, -1]\n", "refuse"),
    "accept-negative": ("[clustering]\naccept = -1.0\n", "refuse"),
    "accept-nan": ("[clustering]\naccept = nan\n", "refuse"),
    "new-below-accept": ("[clustering]\naccept = 10.0\nnew = 5.0\n", "refuse"),
    "new-inf": ("[clustering]\nnew = inf\n", "either"),
    "accept-alpha-zero": ("[clustering]\naccept_alpha = 0.0\n", "refuse"),
    "max-condition-negative": ("[clustering]\nmax_condition = -1.0\n", "refuse"),
    "p0-negative": ("[estimator]\np0 = -1.0\n", "refuse"),
    "p0-inf": ("[estimator]\np0 = inf\n", "refuse"),
    "forgetting-zero": ("[estimator]\nforgetting = 0.0\n", "refuse"),
    "forgetting-1.5": ("[estimator]\nforgetting = 1.5\n", "refuse"),
    "estimator-unknown": ("[estimator]\nname = \"magic\"\n", "refuse"),
    "estimator-name-int": ("[estimator]\nname = 3\n", "refuse"),
    "na-zero": ("[model]\nna = 0\n", "either"),
    "na-1000": ("[model]\nna = 1000\n", "refuse"),
    "nk-negative": ("[model]\nnk = -1\n", "refuse"),
    "nb-float": ("[model]\nnb = 2.0\n", "refuse"),
    "model-not-a-table": ("model = 3\n", "refuse"),
    "unknown-section": ("[bogus]\nx = 1\n", "refuse"),
    "unknown-key": ("[detection]\nwindoww = 150\n", "refuse"),
    "not-toml": ("this is = not [ toml\n", "refuse"),
    "binary": ("\x00\x01\x02\xff", "refuse"),
    "empty": ("", "accept"),
    "deep-nesting": ("x = " + "[" * 50000 + "]" * 50000 + "\n", "refuse"),
}

# name -> (analyze args, expect)
FLAGS = {
    "window-zero": (["--window", "0"], "refuse"),
    "window-negative": (["--window", "-3"], "refuse"),
    "window-huge-int": (["--window", "99999999999999999999"], "refuse"),
    "window-2^40": (["--window", str(2**40)], "refuse"),
    "lags-zero": (["--lags", "0"], "refuse"),
    "na-zero": (["--na", "0"], "either"),
    "na-negative": (["--na", "-1"], "refuse"),
    "na-huge": (["--na", "100000"], "refuse"),
    "nk-huge": (["--nk", "99999999999999999999"], "refuse"),
    "p0-nan": (["--p0", "nan"], "refuse"),
    "p0-zero": (["--p0", "0"], "refuse"),
    "forgetting-nan": (["--forgetting", "nan"], "refuse"),
    "forgetting-negative": (["--forgetting", "-0.5"], "refuse"),
    "accept-negative-alone": (["--accept", "-1"], "refuse"),
    "accept-inf": (["--accept", "inf"], "refuse"),
    "new-nan": (["--new", "nan"], "refuse"),
    "new-below-accept": (["--accept", "10", "--new", "5"], "refuse"),
    "energy-threshold-nan": (["--energy-threshold", "nan"], "refuse"),
    "trace-threshold-negative": (["--trace-threshold", "-1"], "refuse"),
    "tests-bogus": (["--tests", "bogus"], "refuse"),
    "tests-only-commas": (["--tests", ",,,"], "either"),
    "estimator-bogus": (["--estimator", "bogus"], "refuse"),
    "preset-bogus": (["--preset", "bogus"], "refuse"),
    "time-unit-bogus": (["--time-unit", "parsec"], "refuse"),
    "sample-time-zero": (["--sample-time", "0"], "refuse"),
    "sample-time-negative": (["--sample-time", "-0.02"], "refuse"),
    "sample-time-nan": (["--sample-time", "nan"], "refuse"),
    "sample-time-inf": (["--sample-time", "inf"], "refuse"),
    "sample-time-1e-300": (["--sample-time", "1e-300"], "either"),
    "sample-time-other-system": (["--sample-time", "0.05"], "refuse"),
    "time-column-missing": (["--time", "nope"], "refuse"),
    "input-column-missing": (["--input", "nope"], "refuse"),
    "input-equals-output": (["--input", "y", "--output", "y"], "either"),
    "input-is-time": (["--input", "t"], "either"),
    "pair-bogus": (["--pair", "zz,qq", "--plot", "{CASE}/p.png"], "refuse"),
    "plot-into-directory": (["--plot", "{CASE}"], "refuse"),
    "plot-missing-directory": (["--plot", "{CASE}/nope/p.png"], "refuse"),
    "plot-bad-extension": (["--plot", "{CASE}/p.xyz"], "refuse"),
    "annotate-missing-directory": (["--annotate", "{CASE}/nope/a.mcap"], "refuse"),
    "system-empty": (["--system", ""], "either"),
    "system-10k": (["--system", "s" * 10_000], "either"),
}


CALIBRATED = {"window-float", "window-1e11", "window-longer-than-log", "accept-negative", "p0-inf",
              "estimator-unknown", "na-1000", "not-toml", "binary", "empty"}


def make_toml(text: str):
    return lambda p: p.write_bytes(text.encode("latin-1") if "\xff" in text else text.encode())


def config_dir(case_dir, ctx):
    (case_dir / "fdi.toml").mkdir()


def config_fifo(case_dir, ctx):
    os.mkfifo(case_dir / "fdi.toml")


config_dev_zero = device_link("fdi.toml", "zero")


def cases(ctx, inp) -> list[Case]:
    good = "{IN}/good.csv"
    out = []
    smoke_toml = {"window-1e11", "accept-negative"}
    for name, (text, expect) in TOMLS.items():
        fname = f"config/{name}.toml"
        inputs = {fname: make_toml(text)}
        for cmd in ("analyze", "calibrate") if name in CALIBRATED else ("analyze",):
            argv = [cmd, good, "--config", "{IN}/" + fname] + (["-q"] if cmd == "analyze" else [])
            if cmd == "calibrate" and name == "window-longer-than-log":
                expect = "either"  # calibrate derives its own window; the configured one is shown
            out.append(Case(f"config/{name}/{cmd}", AREA, argv, expect, inputs, readonly=cmd == "calibrate",
                            smoke=cmd == "analyze" and name in smoke_toml, timeout=45))
    for name, setup in (("directory", config_dir), ("fifo", config_fifo), ("dev-zero", config_dev_zero),
                        ("missing", None)):
        for cmd in ("analyze", "calibrate"):
            out.append(Case(f"config/{name}/{cmd}", AREA, [cmd, good, "--config", "{CASE}/fdi.toml"], "refuse",
                            setup=setup, readonly=cmd == "calibrate", timeout=20,
                            smoke=cmd == "analyze" and name == "directory"))
    for name, (args, expect) in FLAGS.items():
        out.append(Case(f"flags/{name}/analyze", AREA, ["analyze", good, "-q", *args], expect, timeout=45))
    out.append(Case("flags/calibrate-write-into-directory/calibrate", AREA,
                    ["calibrate", good, "--write", "{CASE}"], "refuse", readonly=True))
    out.append(Case("flags/calibrate-write-dev-full/calibrate", AREA,
                    ["calibrate", good, "--write", "{CASE}/full.toml"], "refuse", readonly=True,
                    setup=device_node("full.toml"), check=device_kept("full.toml")))
    out.append(Case("flags/annotate-dev-full/analyze", AREA, ["analyze", good, "-q", "--annotate", "{CASE}/full.mcap"],
                    "refuse", setup=device_node("full.mcap"), check=device_kept("full.mcap"), timeout=60))
    return out
