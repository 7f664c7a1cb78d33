"""The CSV fast path's numba parser: every cell it accepts is bit for bit Python's
``float(cell)`` (any format, any column order, text columns, LF or CRLF, block boundaries
anywhere, more than 19 digits, huge exponents), and everything else raises Unusual."""

from __future__ import annotations

import sys
from decimal import Decimal, localcontext

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdi_audit.logs import csv_fast
from fdi_audit.logs.csv_reader import _is_number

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
                         exponent).filter(_is_number)
number = st.one_of(formatted, decimal_text, st.sampled_from(
    ["1e-400", "-1e-400", "1e+308", "4.9e-324", "2.4703282292062328e-324", "5e-324", "-0",
     "0e999999999999999999", "2.2250738585072011e-308", "9007199254740993", "5.", ".5",
     "-.5e-3", "+5.E+2", "000123.4500"]))


def _cell(number: str, pad: tuple[str, str], delimiter: str) -> str:
    blanks = " " if delimiter == "\t" else " \t"
    return "".join(blanks[ord(c) % len(blanks)] for c in pad[0]) + number + \
        "".join(blanks[ord(c) % len(blanks)] for c in pad[1])


def _write(tmp_path, text: str):
    p = tmp_path / "run.csv"
    p.write_bytes(text.encode("ascii"))
    return p


def _read(p, block_bytes: int = csv_fast.BLOCK_BYTES):
    layout = csv_fast.sniff(p, "t", "u", "y", None)
    parts = list(zip(*csv_fast.blocks(p, layout, block_bytes)))
    return [np.concatenate(x) for x in parts]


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
    pad = st.tuples(st.text("ab", max_size=2), st.text("ab", max_size=2))
    table = [[_cell(data.draw(number), data.draw(pad), delimiter) if name in "tuy"
              else data.draw(st.sampled_from(["x", "", "a b", "1e5", "nan", "-", "--"]))
              for name in names] for _ in range(n_rows)]
    newline = "\r\n" if crlf else "\n"
    text = delimiter.join(names) + newline + "".join(delimiter.join(r) + newline for r in table)
    p = _write(tmp_path, text)
    expected = [[float(r[names.index(c)]) for r in table] for c in "tuy"]
    if not np.isfinite(expected).all():  # overflowed to inf: the general parser's error
        with pytest.raises(csv_fast.Unusual):
            _read(p)
        return
    fast = _read(p)
    assert all(_same_bits(a, b) for a, b in zip(fast, expected))
    assert all(_same_bits(a, b) for a, b in zip(_read(p, 7), expected))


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


def test_undecided_long_cells_are_converted_by_python(tmp_path):
    """More such cells in one block than the kernel has room for (the block is parsed again)."""
    from fdi_audit.logs import csv_kernels

    texts = _halfway_texts(np.random.default_rng(3), 100)
    body = "".join(f"{k},{a},x,{b}\n" for k, (a, b) in enumerate(zip(texts, texts[::-1])))
    p = _write(tmp_path, "t,u,note,y\n" + body)
    t, u, y = _read(p)
    assert _same_bits(u, [float(s) for s in texts]) and _same_bits(y, [float(s) for s in texts[::-1]])
    buf = np.frombuffer(body.encode(), np.uint8)
    out, counts = np.empty((3, len(texts))), np.zeros(2, np.int64)
    n = csv_kernels.parse_rows(buf, ord(","), 4, np.array([0, 1, 3]), out,
                               np.empty((0, 4), np.int64), counts)
    assert counts.tolist() == [len(texts), len(buf)]
    assert n > 64  # most are undecided by their first 19 digits


TOO_BIG = "1.7976931348623158079372897140530341507994e308"  # just above max + ulp / 2


@pytest.mark.parametrize("row", [
    "1,,3", "1, ,3", "1,2", "1,2,3,4", "1,2,3,", ",1,2", "1,nan,3", "1,inf,3", "1,-Infinity,3",
    "1,1_0,3", "1,0x10,3", "1,1e,3", "1,1e+,3", "1,.,3", "1,+,3", "1,-,3", "1,--1,3",
    "1,+-1,3", "1,1.2.3,3", "1,1e5.5,3", "1,1 2,3", "1,\v1,3", "1,1\f,3", "1,1e309,3",
    "1,-1.8e308,3", f"1,{TOO_BIG},3", "1,2,3\r\r", "1,2,x", "x,2,3", "1,2,3 #", "1,2,3e-",
    "1,2,3d0", "1,2,0.5f",
])
def test_cells_and_rows_the_general_parser_must_judge_are_unusual(tmp_path, row):
    p = _write(tmp_path, "t,u,y\n0,1,2\n" + row + "\n1.5,2,3\n")
    with pytest.raises(csv_fast.Unusual):
        _read(p)


@pytest.mark.parametrize("text", ["t,u,y\n0,1,2\n\n1,2,3\n", "t,u,y\n0,1,2\n  \n1,2,3\n",
                                  "t,u,y\n0,1,2\n1,2,3\n\n", "t\tu\ty\n0\t 1\t2\n1\t\t2\n"])
def test_blank_lines_and_empty_cells_are_unusual(tmp_path, text):
    with pytest.raises(csv_fast.Unusual):
        _read(_write(tmp_path, text))


def test_tiny_blocks_give_the_default_blocks_arrays(tmp_path):
    rng = np.random.default_rng(1)
    v = (rng.standard_normal((3, 400)) * 10.0 ** rng.integers(-30, 30, (3, 400))).tolist()
    body = "".join(f"{a!r} ;x y;{b:.25e};{c:+.3f}\r\n" for a, b, c in zip(*v))
    p = _write(tmp_path, "t;note;u;y\r\n" + body)
    whole = _read(p)
    assert whole[0].shape == (400,) and len(list(csv_fast.blocks(p, csv_fast.sniff(
        p, "t", "u", "y", None), 7))) > 100
    assert all(_same_bits(a, b) for a, b in zip(_read(p, 7), whole))
    assert _same_bits(whole[1], [float(f"{b:.25e}") for b in v[1]])


def test_signed_zeros_and_subnormals_are_pythons_floats(tmp_path):
    cells = ["-0", "-0.0e-5", "+0", "5e-324", "-4.9406564584124654e-324", "2.5e-324",
             "1e-400", f"{sys.float_info.min:.30e}", "2.2250738585072009e-308"]
    p = _write(tmp_path, "t,u,y\n" + "".join(f"{k},{c},{c}\n" for k, c in enumerate(cells)))
    _, u, y = _read(p)
    assert _same_bits(u, [float(c) for c in cells]) and _same_bits(y, u)


def test_ties_are_decided_by_the_digits_beyond_the_19th(tmp_path):
    """2**53 + 1 lies halfway between two doubles: rounds to even unless any later digit,
    however far out, is non-zero."""
    cells = ["9007199254740993", "9007199254740993.000000000000000000000000",
             "9007199254740993.0000000000001", "9007199254740993.00000000000000000000000001",
             "9.007199254740993000000000001e15", "9007199254740992.9999999999999999999",
             "-9007199254740993.0000000000000000000000000000000000000001", "90071992547409930e-1"]
    p = _write(tmp_path, "t,u,y\n" + "".join(f"{k},{c},{c}\n" for k, c in enumerate(cells)))
    _, u, _ = _read(p)
    assert _same_bits(u, [float(c) for c in cells])
    assert len({abs(float(c)) for c in cells}) == 2  # both neighbours occur


@pytest.mark.parametrize("note", ['a"b', "a#b", "\u00e9", "a\rb", "\r"])
def test_bytes_the_general_parser_treats_specially_in_unread_cells_are_unusual(tmp_path, note):
    p = tmp_path / "run.csv"
    p.write_bytes(f"t,note,u,y\n0,x,1,2\n1,{note},1,2\n2,x,1,2\n".encode())
    with pytest.raises(csv_fast.Unusual):
        _read(p)


@pytest.mark.parametrize("end", ["", "\r\n", "\n"])
def test_a_last_row_without_lf_is_read_but_a_lone_cr_at_the_end_is_unusual(tmp_path, end):
    p = _write(tmp_path, "t,note,u,y\n0,x,1,2\n1,x,3,4" + end)
    assert _same_bits(_read(p)[2], [2.0, 4.0])
    p.write_bytes(b"t,note,u,y\n0,x,1,2\n1,x,3,4\r")
    with pytest.raises(csv_fast.Unusual):
        _read(p)


def test_each_block_hands_out_arrays_of_its_own(tmp_path):
    """The reader reuses its buffers; the arrays it yields must not change afterwards."""
    body = "".join(f"{k * 0.5},{k},{-k}\n" for k in range(3000))
    p = _write(tmp_path, "t,u,y\n" + body)
    parts = list(csv_fast.blocks(p, csv_fast.sniff(p, "t", "u", "y", None), 997))
    arrays = [a for part in parts for a in part]
    assert len(parts) > 50 and not any(np.shares_memory(a, b) for a, b in zip(arrays, arrays[3:]))
    assert _same_bits(np.concatenate([u for _, u, _ in parts]), np.arange(3000.0))


def test_digit_runs_of_every_length_anywhere_in_a_block(tmp_path):
    """The kernel reads digits eight bytes at a time but byte by byte near a block's end:
    runs of 1-24 digits before and after the point, at every offset from that end."""
    rng = np.random.default_rng(5)
    run = lambda n: "".join(rng.choice(list("0123456789"), n))  # noqa: E731
    cells = [f"{run(a)}.{run(b)}" for a in range(1, 25) for b in (0, 1, 7, 8, 9, 16, 17)]
    cells += [f"-{run(a)}e-{run(2)}" for a in range(1, 25)]
    body = "".join(f"{k},{c},{c}\n" for k, c in enumerate(cells))
    p = _write(tmp_path, "t,u,y\n" + body)
    expected = [float(c) for c in cells]
    for block in [*range(30, 60), csv_fast.BLOCK_BYTES]:
        _, u, y = _read(p, block)
        assert _same_bits(u, expected) and _same_bits(y, expected)


def test_kernel_parses_up_to_the_last_lf_and_refuses_an_output_too_small():
    from fdi_audit.logs import csv_kernels

    def parse(text: bytes, capacity: int):
        out, counts = np.zeros((2, capacity)), np.zeros(2, np.int64)
        n = csv_kernels.parse_rows(np.frombuffer(text, np.uint8), ord(","), 2, np.array([0, 1]),
                                   out, np.empty((4, 4), np.int64), counts)
        return n, counts.tolist(), out

    n, counts, out = parse(b"1,2\n3.5,-4e1\n5,6", 3)
    assert n == 0 and counts == [2, 13] and out[:, :2].tolist() == [[1, 3.5], [2, -40]]
    assert parse(b"1,2", 3)[:2] == (0, [0, 0])  # no whole row yet
    assert parse(b"1,2\n3,4\n", 1)[0] == csv_kernels.UNUSUAL
