"""The CSV source (pyarrow's reader): every cell it accepts is bit for bit Python's
``float(cell)`` (any format, any column order, text columns, LF or CRLF, block boundaries
anywhere, more than 19 digits, huge exponents); anything else is refused in one line naming
the data row and the line; ``inspect`` sniffs as the reader does."""

from __future__ import annotations

import json
import sys
from decimal import Decimal, localcontext

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fdi_audit.cli import app
from fdi_audit.errors import FdiAuditError, LogReadError
from fdi_audit.logs import inspect_log
from fdi_audit.logs.csv_source import CsvSource, is_number

FORMATS = ["{!r}", "{:.17g}", "{:.3e}", "{:.25f}", "{:.0f}", "{:.9g}", "{:.40e}", "{:+.17g}",
           "{:+.6E}", "{:.0f}.", "{:.1e}"]
DELIMITERS = [",", ";", "\t", "|"]


def _leading_dot(text: str) -> str:
    """'0.25' -> '.25', '-0.25' -> '-.25' (Python's float reads both)."""
    body = text.lstrip("+-")
    return text.replace("0.", ".", 1) if body[:2] == "0." and body[2:3].isdigit() else text


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
formatted = st.builds(lambda v, fmt, dot: _leading_dot(fmt.format(v)) if dot else fmt.format(v),
                      finite, st.sampled_from(FORMATS), st.booleans())
digits = st.text("0123456789", max_size=30)
exponent = st.one_of(st.just(""), st.builds(
    lambda e, sign, n: f"{e}{sign}{n}", st.sampled_from("eE"), st.sampled_from(["", "+", "-"]),
    st.one_of(st.integers(0, 450).map(str), st.sampled_from(["0000000000000000000000308", "400",
                                                             "99999999999999999999999"]))))
decimal_text = st.builds(lambda sign, i, dot, f, e: f"{sign}{i}{'.' if dot else ''}{f}{e}",
                         st.sampled_from(["", "+", "-"]), digits, st.booleans(), digits,
                         exponent).filter(is_number)
number = st.one_of(formatted, decimal_text, st.sampled_from(
    ["1e-400", "-1e-400", "1e+308", "4.9e-324", "2.4703282292062328e-324", "5e-324", "-0",
     "0e999999999999999999", "2.2250738585072011e-308", "9007199254740993", "5.", ".5",
     "-.5e-3", "+5.E+2", "000123.4500"]))


def _write(tmp_path, text: str):
    p = tmp_path / "run.csv"
    p.write_bytes(text.encode("ascii"))
    return p


def _read(p, block_bytes: int | None = None):
    """t, u, y of ``p`` as the source yields them (t in the file's own values: its first is 0)."""
    parts = list(CsvSource(p, block_bytes=block_bytes).blocks())
    return [np.concatenate([b[i] for b in parts]) for i in range(3)]


def _same_bits(a, b) -> bool:
    return np.array_equal(np.asarray(a, np.float64).view(np.uint64),
                          np.asarray(b, np.float64).view(np.uint64))


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), n_rows=st.integers(1, 25), extra=st.integers(0, 3),
       delimiter=st.sampled_from(DELIMITERS), crlf=st.booleans())
def test_accepted_cells_are_pythons_floats_bit_for_bit(tmp_path, data, n_rows, extra, delimiter,
                                                       crlf):
    names = data.draw(st.permutations(["t", "u", "y"] + [f"note{k}" for k in range(extra)]))
    pad = st.tuples(st.sampled_from(["", " ", "  "]), st.sampled_from(["", " "]))
    table = [[(lambda p, v: p[0] + v + p[1])(data.draw(pad), data.draw(number)) if name in "uy"
              else f"{k}" if name == "t"
              else data.draw(st.sampled_from(["x", "", "a b", "1e5", "nan", "-", "--"]))
              for name in names] for k in range(n_rows)]
    newline = "\r\n" if crlf else "\n"
    text = delimiter.join(names) + newline + "".join(delimiter.join(r) + newline for r in table)
    p = _write(tmp_path, text)
    expected = [[float(r[names.index(c)]) for r in table] for c in "uy"]
    if not np.isfinite(expected).all():  # overflowed to inf: refused
        with pytest.raises(FdiAuditError, match="inf"):
            _read(p)
        return
    for block in (None, 1024):  # a block must hold a row
        _, u, y = _read(p, block)
        assert _same_bits(u, expected[0]) and _same_bits(y, expected[1])


def _halfway_texts(rng, count: int) -> list[str]:
    """Decimal texts at, 1e-40 (relative) below and above the midpoint of two adjacent
    doubles, all digits and rounded to 25-40: their first 19 digits cannot decide the double."""
    out = []
    with localcontext() as ctx:
        ctx.prec = 1200  # the midpoints' exact expansions have up to ~770 digits here
        for v in np.exp(rng.uniform(-700, 700, count)) * rng.choice([-1, 1], count):
            mid = (Decimal(float(v)) + Decimal(float(np.nextafter(v, np.inf)))) / 2
            tiny = abs(mid).scaleb(-40)
            out += [f"{mid:e}", f"{mid - tiny:e}", f"{mid + tiny:e}",
                    f"{mid:.{int(rng.integers(25, 41))}e}"]
    return out


def test_long_cells_halfway_between_doubles_are_rounded_correctly(tmp_path):
    texts = _halfway_texts(np.random.default_rng(3), 100)
    body = "".join(f"{k},{a},x,{b}\n" for k, (a, b) in enumerate(zip(texts, texts[::-1])))
    _, u, y = _read(_write(tmp_path, "t,u,note,y\n" + body))
    assert _same_bits(u, [float(s) for s in texts]) and _same_bits(y, [float(s) for s in texts[::-1]])


def test_signed_zeros_subnormals_and_ties_are_pythons_floats(tmp_path):
    cells = ["-0", "-0.0e-5", "+0", "5e-324", "-4.9406564584124654e-324", "2.5e-324",
             "1e-400", f"{sys.float_info.min:.30e}", "2.2250738585072009e-308",
             # 2**53 + 1 lies halfway between two doubles: even unless a later digit is not 0
             "9007199254740993", "9007199254740993.000000000000000000000000",
             "9007199254740993.0000000000001", "9007199254740993.00000000000000000000000001",
             "-9007199254740993.0000000000000000000000000000000000000001", "90071992547409930e-1"]
    p = _write(tmp_path, "t,u,y\n" + "".join(f"{k},{c},{c}\n" for k, c in enumerate(cells)))
    _, u, y = _read(p)
    assert _same_bits(u, [float(c) for c in cells]) and _same_bits(y, u)


@pytest.mark.parametrize("row,words", [
    ("1,,3", ["column 'u' is empty"]), ("1, ,3", ["column 'u' is empty"]),
    ("1,2", ["2 fields", "header has 3"]), ("1,2,3,4", ["4 fields", "thousands separator"]),
    ("1,x,3", ["column 'u'", "non-numeric", "'x'"]), ("x,2,3", ["time column 't'", "'x'"]),
    ("1,nan,3", ["column 'u' is NaN"]), ("1,-Infinity,3", ["column 'u' is -inf"]),
    ("1,1e309,3", ["column 'u' is inf"]), ("1,1_0,3", ["'1_0'"]), ("1,0x10,3", ["'0x10'"]),
    ("1,1e,3", ["'1e'"]), ("1,--1,3", ["'--1'"]), ("1,1 2,3", ["'1 2'"]), ("1,2,3 #", ["'3 #'"]),
    ("1,2,0.5f", ["'0.5f'"]), ("0.5,2,3", ["goes back in time"]), ("1,2,3", ["repeats"]),
])
def test_bad_rows_are_refused_naming_the_data_row_and_the_line(tmp_path, row, words):
    """After a comment line, two good rows and a blank line: data row 3, line 6."""
    p = _write(tmp_path, "t,u,y\n# c\n0,1,2\n1,1,2\n\n" + row + "\n3,2,3\n")
    with pytest.raises(FdiAuditError) as info:
        _read(p, 64)
    msg = str(info.value)
    assert all(w in msg for w in words + ["data row 3 (line 6)"]) and "\n" not in msg, msg


def test_blocks_are_arrays_of_their_own_at_any_block_size(tmp_path):
    body = "".join(f"{k * 0.5},{k},{-k}\n" for k in range(3000))
    p = _write(tmp_path, "t,u,y\n" + body)
    parts = list(CsvSource(p, block_bytes=997).blocks())
    arrays = [a for part in parts for a in part]
    assert len(parts) >= 40 and not any(np.shares_memory(a, b) for a, b in zip(arrays, arrays[3:]))
    for block in (40, 41, 997, None):
        assert _same_bits(_read(p, block)[1], np.arange(3000.0))


def test_inspect_and_analyze_refuse_a_file_of_nul_bytes_alike(tmp_path):
    """Issue 14's hostile suite: 10 000 NUL bytes named x.csv were listed by inspect as a
    one-column CSV while analyze refused them; both refuse them now, in one line."""
    p = tmp_path / "x.csv"
    p.write_bytes(b"\0" * 10_000)
    with pytest.raises(LogReadError, match="NUL") as read:
        CsvSource(p)
    with pytest.raises(LogReadError) as inspected:
        inspect_log(p)
    assert str(inspected.value) == str(read.value)
    for args in (["inspect", str(p)], ["analyze", str(p), "--registry", str(tmp_path / "r.db")]):
        res = CliRunner().invoke(app, args)
        assert res.exit_code != 0 and res.stdout == "", res.output
        assert res.stderr.strip().splitlines() == [f"fdi-audit: error: {read.value}"]


def test_inspect_sniffs_as_the_reader_does(tmp_path):
    """inspect's delimiter rule was its own (, tab ; only): a '|' file was one column."""
    p = tmp_path / "bar.csv"
    p.write_text("# note\nt|u|y\n" + "".join(f"{k * 0.02!r}|{k % 3}|x\n" for k in range(50)))
    doc = inspect_log(p)
    assert (doc["delimiter"], doc["columns"], doc["rows"]) == ("|", ["t", "u", "y"], 50)
    assert doc["numeric_columns"] == ["t", "u"] and doc["rate_hz"] == pytest.approx(50)
    res = CliRunner().invoke(app, ["inspect", str(p), "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["columns"] == ["t", "u", "y"]
