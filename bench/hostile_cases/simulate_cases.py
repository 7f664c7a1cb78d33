"""Hostile `simulate` arguments: schedules, durations, sample times (including one that
asks for 1.5e10 samples), noise, plants, overrides and output paths."""

from __future__ import annotations

from .harness import Case, device_kept, device_node

AREA = "other"

# name -> (args, expect); every case writes into its own directory
ARGS = {
    "schedule-empty": (["--schedule", ""], "refuse"),
    "schedule-garbage": (["--schedule", "garbage"], "refuse"),
    "schedule-no-duration": (["--schedule", "nominal"], "refuse"),
    "schedule-zero-duration": (["--schedule", "nominal:0"], "refuse"),
    "schedule-negative": (["--schedule", "nominal:-5"], "refuse"),
    "schedule-1e12-s": (["--schedule", "nominal:1e12"], "refuse"),
    "schedule-inf": (["--schedule", "nominal:inf"], "refuse"),
    "schedule-nan": (["--schedule", "nominal:nan"], "refuse"),
    "schedule-unknown-condition": (["--schedule", "bogus:10"], "refuse"),
    "schedule-trailing-commas": (["--schedule", "nominal:10,,"], "either"),
    "schedule-bad-override": (["--schedule", "F=abc:10"], "refuse"),
    "schedule-hold-bad": (["--schedule", "nominal@hold:x"], "refuse"),
    "schedule-sine-zero-period": (["--schedule", "nominal@sine=0:10"], "refuse"),
    "sample-time-zero": (["--sample-time", "0"], "refuse"),
    "sample-time-negative": (["--sample-time", "-1"], "refuse"),
    "sample-time-nan": (["--sample-time", "nan"], "refuse"),
    "sample-time-1e-9": (["--schedule", "nominal:15", "--sample-time", "1e-9"], "refuse"),
    "snr-nan": (["--snr", "nan"], "refuse"),
    "snr-minus-1000": (["--snr", "-1000"], "either"),
    "noise-std-negative": (["--noise-std", "-1"], "refuse"),
    "equation-noise-nan": (["--equation-noise", "nan"], "refuse"),
    "operating-point-inf": (["--operating-point", "inf"], "refuse"),
    "plant-unknown": (["--plant", "bogus"], "refuse"),
    "set-garbage-value": (["--set", "La=abc"], "refuse"),
    "set-unknown-parameter": (["--set", "bogus=1"], "refuse"),
    "set-negative-inertia": (["--set", "J=-1"], "either"),
    "seed-2^70": (["--seed", str(2**70)], "either"),
    "seed-negative": (["--seed", "-1"], "either"),
}
OUTPUTS = {
    "output-missing-dir": ("{CASE}/nope/x.csv", "refuse"),
    "output-directory": ("{CASE}", "refuse"),
    "output-unknown-extension": ("{CASE}/x.txt", "refuse"),
}


def cases(ctx, inp) -> list[Case]:
    out = []
    short = ["--schedule", "nominal:10"]
    for name, (args, expect) in ARGS.items():
        base = [] if "--schedule" in args else short
        out.append(Case(f"simulate/{name}/simulate", AREA, ["simulate", *base, *args, "-o", "{CASE}/sim.csv"],
                        expect, readonly=True, smoke=name == "sample-time-1e-9"))
    for name, (path, expect) in OUTPUTS.items():
        out.append(Case(f"simulate/{name}/simulate", AREA, ["simulate", *short, "-o", path], expect, readonly=True))
    out.append(Case("simulate/output-dev-full/simulate", AREA, ["simulate", *short, "-o", "{CASE}/full.csv"], "refuse",
                    readonly=True, setup=device_node("full.csv"), check=device_kept("full.csv")))
    return out
