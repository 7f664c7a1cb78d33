"""Malformed CSV logs, each run through every command that reads a log (analyze, inspect,
calibrate; plot and report on a log file for a subset)."""

from __future__ import annotations

import gzip
import json

import numpy as np

from .harness import Case, check_json_if_ok

AREA = "csv-input"


def text_of(t, u, y, header="t,u,y", sep=",", newline="\n", fmt=repr) -> bytes:
    lines = [header] + [sep.join(fmt(float(v)) for v in row) for row in zip(t, u, y)]
    return (newline.join(lines) + newline).encode()


def rows(t, u, y) -> list[str]:
    return [f"{a!r},{b!r},{c!r}" for a, b, c in zip(t.tolist(), u.tolist(), y.tolist())]


def joined(lines: list[str], header="t,u,y") -> bytes:
    return ("\n".join([header] + lines) + "\n").encode()


def with_row(k: int, text: str):
    def make(t, u, y, rng):
        r = rows(t, u, y)
        r[k] = text
        return joined(r)
    return make


def with_value(col: int, k: int, value: str):
    def make(t, u, y, rng):
        r = rows(t, u, y)
        parts = r[k].split(",")
        parts[col] = value
        r[k] = ",".join(parts)
        return joined(r)
    return make


def scaled(su=1.0, sy=1.0):
    return lambda t, u, y, rng: text_of(t, u * su, y * sy)


def timed(fn):
    return lambda t, u, y, rng: text_of(fn(t.copy()), u, y)


def _nonmono(t):
    t[500], t[501] = t[501], t[500]
    return t


def _dup(t):
    t[700] = t[699]
    return t


def _restart(t):
    t[1000:] -= t[1000]
    return t


def _gap(t):
    t[1000:] += 30.0
    return t


def _jitter(t):
    return t + np.random.default_rng(3).uniform(-0.004, 0.004, len(t))


def _bom(t, u, y, rng):
    return b"\xef\xbb\xbf" + text_of(t, u, y)


def _latin1(t, u, y, rng):
    lines = ["t,u,y,temp\xe9rature"] + [f"{a!r},{b!r},{c!r},1.0" for a, b, c in zip(t, u, y)]
    return ("\n".join(lines) + "\n").encode("latin-1")


def _utf16(t, u, y, rng):
    return text_of(t, u, y).decode().encode("utf-16")


def _nul_rows(t, u, y, rng):
    data = bytearray(text_of(t, u, y))
    for i in rng.integers(200, len(data), 5):
        data[int(i)] = 0
    return bytes(data)


def _long_line(t, u, y, rng):
    r = rows(t, u, y)
    r[10] = r[10] + "0" * (8 * 2**20)  # an 8 MB field: the y of row 10 with 8 M more digits
    return joined(r)


def _long_header(t, u, y, rng):
    return joined([f"{row},1" for row in rows(t, u, y)], header="t,u,y," + "x" * (4 * 2**20))


def _million_columns(t, u, y, rng):
    header = "t,u,y," + ",".join(f"c{i}" for i in range(1_000_000))
    return joined(rows(t, u, y)[:50], header=header)


def _many_columns_full(t, u, y, rng):
    extra = ",0" * 20_000
    return joined([row + extra for row in rows(t, u, y)[:300]],
                  header="t,u,y," + ",".join(f"c{i}" for i in range(20_000)))


def _constant(col):
    def make(t, u, y, rng):
        cols = [t, u, y]
        cols[col] = np.full_like(t, 0.5)
        return text_of(*cols)
    return make


def _quoted(t, u, y, rng):
    return joined([",".join(f'"{v}"' for v in row.split(",")) for row in rows(t, u, y)], header='"t","u","y"')


def _gzip(t, u, y, rng):
    return gzip.compress(text_of(t, u, y))


def _mcap_named_csv(t, u, y, rng):
    from .inputs import write_ros2
    return write_ros2(None, t[:300], u[:300], y[:300])


def _big(t, u, y, rng):
    n = 1_000_000
    k = np.arange(n)
    tt = k * 0.02
    uu = np.tile(u, n // len(u) + 1)[:n]
    yy = np.tile(y, n // len(y) + 1)[:n]
    return text_of(tt, uu, yy, fmt=lambda v: f"{v:.10g}")


def _cut_mid_row(t, u, y, rng):
    data = text_of(t, u, y)
    return data[:-7]


def _trailing_comma(t, u, y, rng):
    return joined([r + "," for r in rows(t, u, y)], header="t,u,y,")


def _blank_lines(t, u, y, rng):
    r = rows(t, u, y)
    r[300:300] = ["", "   ", ""]
    return joined(r)


def _comments(t, u, y, rng):
    return joined(rows(t, u, y), header="# exported by a tool\n# units: s, V, rad\nt,u,y")


def _ctrl_chars(t, u, y, rng):
    r = rows(t, u, y)
    r[20] = r[20].replace(",", ",\x1b[31m", 1)
    return joined(r)


# (name, maker(t, u, y, rng) -> bytes, expected of analyze/calibrate/plot/report,
#  expected of inspect, extra analyze args, smoke, file suffix)
VARIANTS = [
    ("empty", lambda t, u, y, rng: b"", "refuse", "refuse", [], True, ".csv"),
    ("header-only", lambda t, u, y, rng: b"t,u,y\n", "refuse", "either", [], False, ".csv"),
    ("header-no-newline", lambda t, u, y, rng: b"t,u,y", "refuse", "either", [], False, ".csv"),
    ("binary-garbage", lambda t, u, y, rng: rng.integers(0, 256, 65536, dtype=np.uint8).tobytes(),
     "refuse", "refuse", [], False, ".csv"),
    ("all-nul", lambda t, u, y, rng: b"\0" * 10000, "refuse", "refuse", [], False, ".csv"),
    ("nul-bytes-in-rows", _nul_rows, "refuse", "either", [], False, ".csv"),
    ("semicolon-delimiter", lambda t, u, y, rng: text_of(t, u, y, "t;u;y", ";"), "either", "either", [], False, ".csv"),
    ("tab-delimiter", lambda t, u, y, rng: text_of(t, u, y, "t\tu\ty", "\t"), "either", "either", [], False, ".csv"),
    ("space-delimiter", lambda t, u, y, rng: text_of(t, u, y, "t u y", " "), "either", "either", [], False, ".csv"),
    ("extra-field-unquoted-thousands", with_value(1, 400, "1,234.5"), "refuse", "either", [], True, ".csv"),
    ("extra-field-at-end", with_row(900, "18.0,0.5,0.25,7"), "refuse", "either", [], False, ".csv"),
    ("short-row", with_row(900, "18.0,0.5"), "refuse", "either", [], False, ".csv"),
    ("empty-field", with_value(1, 300, ""), "refuse", "either", [], False, ".csv"),
    ("text-field", with_value(2, 300, "abc"), "refuse", "either", [], False, ".csv"),
    ("nan-in-y", with_value(2, 1200, "nan"), "refuse", "either", [], True, ".csv"),
    ("NaN-literal-in-u", with_value(1, 10, "NaN"), "refuse", "either", [], False, ".csv"),
    ("inf-in-u", with_value(1, 1500, "inf"), "refuse", "either", [], False, ".csv"),
    ("minus-infinity-in-y", with_value(2, 5, "-Infinity"), "refuse", "either", [], False, ".csv"),
    ("nan-time", with_value(0, 800, "nan"), "refuse", "either", [], False, ".csv"),
    ("overflowing-literal", with_value(2, 600, "1" + "0" * 400), "refuse", "either", [], False, ".csv"),
    ("hex-float", with_value(1, 600, "0x1p-3"), "either", "either", [], False, ".csv"),
    ("non-monotonic-time", timed(_nonmono), "refuse", "either", [], False, ".csv"),
    ("duplicate-time", timed(_dup), "refuse", "either", [], False, ".csv"),
    ("restarting-time", timed(_restart), "either", "either", [], False, ".csv"),
    ("restarting-time+sample-time", timed(_restart), "accept", "either", ["--sample-time", "0.02"], False, ".csv"),
    ("decreasing-time", timed(lambda t: t[::-1].copy()), "refuse", "either", [], False, ".csv"),
    ("constant-time", timed(lambda t: np.zeros_like(t)), "refuse", "either", [], False, ".csv"),
    ("time-gap", timed(_gap), "accept", "accept", [], False, ".csv"),
    ("jittered-time", timed(_jitter), "either", "accept", [], False, ".csv"),
    ("epoch-time", timed(lambda t: t + 1.7e9), "accept", "accept", [], False, ".csv"),
    ("time-1e300-offset", timed(lambda t: t + 1e300), "refuse", "either", [], False, ".csv"),
    ("time-in-ms-as-seconds", timed(lambda t: t * 1000), "either", "accept", [], False, ".csv"),
    ("huge-u-1e155", scaled(su=1e155), "either", "accept", [], True, ".csv"),
    ("huge-y-1e306", scaled(sy=1e306), "either", "accept", [], False, ".csv"),
    ("huge-both-1e200", scaled(1e200, 1e200), "either", "accept", [], False, ".csv"),
    ("tiny-y-1e-300", scaled(sy=1e-300), "either", "accept", [], False, ".csv"),
    ("tiny-both-1e-200", scaled(1e-200, 1e-200), "either", "accept", [], False, ".csv"),
    ("one-row", lambda t, u, y, rng: text_of(t[:1], u[:1], y[:1]), "refuse", "either", [], False, ".csv"),
    ("two-rows", lambda t, u, y, rng: text_of(t[:2], u[:2], y[:2]), "refuse", "either", [], False, ".csv"),
    ("ten-rows", lambda t, u, y, rng: text_of(t[:10], u[:10], y[:10]), "refuse", "either", [], False, ".csv"),
    ("constant-u", _constant(1), "either", "accept", [], False, ".csv"),
    ("constant-y", _constant(2), "either", "accept", [], False, ".csv"),
    ("all-zero", lambda t, u, y, rng: text_of(t, 0 * u, 0 * y), "either", "accept", [], False, ".csv"),
    ("utf8-bom", _bom, "accept", "accept", [], False, ".csv"),
    ("crlf", lambda t, u, y, rng: text_of(t, u, y, newline="\r\n"), "accept", "accept", [], False, ".csv"),
    ("cr-only", lambda t, u, y, rng: text_of(t, u, y, newline="\r"), "either", "either", [], False, ".csv"),
    ("latin1-header", _latin1, "either", "either", [], False, ".csv"),
    ("utf16", _utf16, "either", "either", [], False, ".csv"),
    ("quoted-fields", _quoted, "either", "either", [], False, ".csv"),
    ("leading-spaces", lambda t, u, y, rng: text_of(t, u, y, "t, u, y", ", "), "either", "either", [], False, ".csv"),
    ("comment-lines", _comments, "either", "either", [], False, ".csv"),
    ("blank-lines", _blank_lines, "either", "either", [], False, ".csv"),
    ("trailing-comma", _trailing_comma, "either", "either", [], False, ".csv"),
    ("control-chars", _ctrl_chars, "refuse", "either", [], False, ".csv"),
    ("no-final-newline", lambda t, u, y, rng: text_of(t, u, y)[:-1], "accept", "accept", [], False, ".csv"),
    ("cut-mid-row", _cut_mid_row, "either", "either", [], False, ".csv"),
    ("duplicate-column-names", lambda t, u, y, rng: text_of(t, u, y, "t,u,u"), "refuse", "either", [], False, ".csv"),
    ("missing-u-column", lambda t, u, y, rng: text_of(t, u, y, "t,x,y"), "refuse", "either", [], False, ".csv"),
    ("no-header", lambda t, u, y, rng: text_of(t, u, y)[6:], "refuse", "either", [], False, ".csv"),
    ("8MB-field", _long_line, "either", "either", [], False, ".csv"),
    ("4MB-column-name", _long_header, "either", "either", [], False, ".csv"),
    ("million-column-header", _million_columns, "refuse", "either", [], True, ".csv"),
    ("20k-columns", _many_columns_full, "refuse", "either", [], False, ".csv"),
    ("gzip-named-csv", _gzip, "refuse", "refuse", [], False, ".csv"),
    ("mcap-named-csv", _mcap_named_csv, "either", "either", [], False, ".csv"),
    ("csv-named-mcap", lambda t, u, y, rng: text_of(t, u, y), "refuse", "either", [], False, ".mcap"),
    ("csv-named-txt", lambda t, u, y, rng: text_of(t, u, y), "either", "either", [], False, ".txt"),
    ("no-extension", lambda t, u, y, rng: text_of(t, u, y), "either", "either", [], False, ""),
    ("1M-rows", _big, "accept", "accept", [], False, ".csv"),
]

#: variants also run through `calibrate LOG` (it reads the whole log, not streamed)
CALIBRATED = {"empty", "header-only", "binary-garbage", "nul-bytes-in-rows", "extra-field-unquoted-thousands",
              "short-row", "nan-in-y", "inf-in-u", "non-monotonic-time", "restarting-time",
              "restarting-time+sample-time", "huge-u-1e155", "huge-y-1e306", "tiny-y-1e-300", "one-row",
              "ten-rows", "constant-u", "utf8-bom", "latin1-header", "million-column-header", "8MB-field",
              "1M-rows", "time-gap"}
#: variants also run through `plot LOG` and `report LOG` (slow: matplotlib)
PLOTTED = {"empty", "binary-garbage", "nul-bytes-in-rows", "extra-field-unquoted-thousands", "nan-in-y",
           "non-monotonic-time", "huge-u-1e155", "huge-y-1e306", "one-row", "constant-u",
           "million-column-header", "restarting-time", "tiny-y-1e-300"}


def check_scaled_analysis(proc, where) -> str | None:
    """A log of huge or tiny values that is accepted must be analysed as if scaled, or say
    why not: at least one converged segment, or a warning."""
    if proc.exit != 0:
        return None
    doc = json.loads(proc.stdout)
    kinds = [s["kind"] for lg in doc["logs"] for s in lg["segments"]]
    if "converged" not in kinds and "fdi-audit: warning:" not in proc.stderr:
        return f"accepted with segments {kinds} and no warning"
    return None


def check_csv_json(proc, where) -> str | None:
    return check_json_if_ok(proc, where)


def cases(ctx, inp) -> list[Case]:
    out = []
    rng_seed = ctx.seed
    for name, maker, expect, expect_inspect, extra, smoke, suffix in VARIANTS:
        fname = f"csv/{name}{suffix}"

        def make(path, maker=maker, name=name):
            t, u, y = inp.arrays()
            rng = np.random.default_rng([rng_seed, sum(map(ord, name))])
            path.write_bytes(maker(t, u, y, rng))
        inputs = {fname: make}
        log = "{IN}/" + fname
        check = check_scaled_analysis if name.startswith(("huge", "tiny")) else check_csv_json
        slow_timeout = 90 if name in ("1M-rows", "million-column-header", "8MB-field") else 45
        out.append(Case(f"csv/{name}/analyze", AREA, ["analyze", log, "--json", *extra], expect, inputs,
                        check=check, smoke=smoke, timeout=slow_timeout))
        out.append(Case(f"csv/{name}/inspect", AREA, ["inspect", log], expect_inspect, inputs, readonly=True,
                        timeout=slow_timeout, smoke=name == "20k-columns"))
        if name in CALIBRATED:  # calibrate may derive from a log too short to analyse (50 rows)
            cexpect = "either" if name == "million-column-header" else expect
            out.append(Case(f"csv/{name}/calibrate", AREA, ["calibrate", log, *extra], cexpect, inputs,
                            readonly=True, timeout=slow_timeout, smoke=name == "ten-rows"))
        if name in PLOTTED:
            out.append(Case(f"csv/{name}/plot", AREA, ["plot", log, "-o", "{CASE}/p.png"], expect, inputs,
                            readonly=True, timeout=150))
            out.append(Case(f"csv/{name}/report", AREA, ["report", log, "--html", "{CASE}/r.html"], expect,
                            inputs, readonly=True, timeout=150))
    return out
