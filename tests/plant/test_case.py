"""Case files: the shipped data16m, and clear errors for every kind of malformed case."""
import numpy as np
import pytest

from plant.case import columns, load_case
from plant.errors import CaseError

BASE = """
[case]
name = "tiny"
[bus]
columns = ["bus", "V", "theta", "Pg", "Qg", "Pl", "Ql", "type"]
rows = [[1, 1.0, 0, 0, 0, 0, 0, 1], [2, 1.0, 0, 0, 0, 0.5, 0.1, 3]]
[line]
columns = ["from", "to", "R", "X", "B"]
rows = [[1, 2, 0.01, 0.1, 0.0]]
[machine]
columns = ["mac", "bus", "mbase", "xl", "ra", "xd", "xdp", "xdpp", "Tdop", "Tdopp", "xq", "xqp", "xqpp", "Tqop", "Tqopp", "H"]
rows = [[1, 1, 100, 0.1, 0, 1.8, 0.3, 0.25, 8, 0.03, 1.7, 0.55, 0.25, 0.4, 0.05, 5]]
"""


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_data16m_tables(data16m):
    c = data16m
    assert c.n("bus") == 68 and c.n("line") == 86 and c.n("machine") == 16
    assert c.n("exciter_dc") == 8 and c.n("exciter_static") == 1 and c.n("pss") == 1
    assert c.n("load") == 33 and c.n("governor") == 0 and c.n("tcsc") == 0
    # spot values from PST's data16m.m: G13 on 200 MVA with H = 248 s; the G9 PSS gain 100
    g13 = c.table("machine")[12]
    assert g13[2] == 200 and g13[columns("machine").index("H")] == 248
    assert c.col("pss", "K")[0] == 100 and c.col("exciter_static", "KA")[0] == 200
    assert np.all(c.col("load", "fIP") == 0.5)
    assert c.option("pst_compat") is True


def test_tiny_case_loads(tmp_path):
    c = load_case(write(tmp_path, BASE))
    assert c.n("bus") == 2 and c.col("bus", "Qg_max")[0] == 999.0  # default filled


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace('[line]\ncolumns = ["from", "to", "R", "X", "B"]\nrows = [[1, 2, 0.01, 0.1, 0.0]]\n', ""),
     r"required table 'line' is missing"),
    (lambda s: s.replace("[1, 2, 0.01, 0.1, 0.0]", "[1, 2, 0.01, 0.1]"),
     r"table 'line' row 1: has 4 values, expected 5"),
    (lambda s: s.replace("[1, 2, 0.01, 0.1, 0.0]", '[1, 2, "x", 0.1, 0.0]'),
     r"table 'line' row 1 column 3 \('R'\): non-numeric entry 'x'"),
    (lambda s: s.replace("[1, 2, 0.01, 0.1, 0.0]", "[1, 7, 0.01, 0.1, 0.0]"),
     r"table 'line' row 1 column 2 \('to'\): unknown bus 7"),
    (lambda s: s.replace("8, 0.03, 1.7", "-8, 0.03, 1.7"),
     r"table 'machine' row 1 column 9 \('Tdop'\): negative time constant -8 s"),
    (lambda s: s.replace('"B"]\nrows', '"B", "Q"]\nrows'),
     r"table 'line' column 6: unknown column name 'Q'"),
    (lambda s: s + "\n[exciter_dc]\ncolumns=[\"type\",\"gen\"]\nrows=[[1,1]]\n",
     r"table 'exciter_dc': required column 'KA' is missing"),
    (lambda s: s.replace("[1, 1.0, 0, 0, 0, 0, 0, 1], [2", "[1, 1.0, 0, 0, 0, 0, 0, 1], [1"),
     r"table 'bus' row 2 column 1 \('bus'\): duplicate number 1"),
    (lambda s: s + "\n[pss]\ncolumns=[\"type\",\"gen\",\"K\",\"Tw\",\"T1\",\"T2\",\"Vmax\",\"Vmin\"]\nrows=[[1,1,10,10,0.2,0.1,0.1,-0.1]]\n",
     r"table 'pss' row 1 column 2 \('gen'\): generator 1 has a PSS but no exciter"),
    (lambda s: s.replace("[case]", "[case\n"), r"not valid TOML"),
    (lambda s: s + "\n[foo]\ncolumns=[]\nrows=[]\n", r"unknown table 'foo'"),
    (lambda s: s.replace("[1, 2, 0.01, 0.1, 0.0]", "[1, 2, nan, 0.1, 0.0]"),
     r"table 'line' row 1 column 3 \('R'\): value nan is not a finite number"),
    (lambda s: s.replace('"B"]\nrows = [[1, 2, 0.01, 0.1, 0.0]]', '"B", "status"]\nrows = [[1, 2, 0.01, 0.1, 0.0, 2]]'),
     r"table 'line' row 1 column 8 \('status'\): status 2 must be 1 \(in service\) or 0 \(out\)"),
    (lambda s: s + "\n[options]\nmax_step = 0.2\n", r"\[options\] max_step must be a number of seconds in \(0, 0.05\]"),
    (lambda s: s + "\n[options]\nmax_step = \"fast\"\n", r"max_step must be a number of seconds"),
    (lambda s: s + "\n[options]\nmax_stp = 0.01\n", r"\[options\] unknown option 'max_stp'"),
    (lambda s: s + "\n[options]\npst_compat = 1\n", r"pst_compat must be true or false"),
])
def test_malformed_case(tmp_path, edit, match):
    with pytest.raises(CaseError, match=match):
        load_case(write(tmp_path, edit(BASE)))


def test_unknown_case_name():
    with pytest.raises(CaseError, match="not found"):
        load_case("no-such-case")


def test_insert_tcsc_splits_line(tmp_path):
    text = BASE + '\n[[insert_tcsc]]\nline = [1, 2]\nbuses = [69, 70]\ncompensation = 0.4\nT = 0.05\nBmax = 1.0\nBmin = -1.0\n'
    c = load_case(write(tmp_path, text))
    ln = c.table("line")
    assert ln.shape[0] == 3
    # series reactance of the path 1-69-70-2: 0.05 - 0.04 + 0.05 = 60 % of the original 0.1
    assert np.isclose(ln[:, 3].sum(), 0.06)
    assert set(c.bus_numbers) == {1, 2, 69, 70}
    assert c.n("tcsc") == 1 and c.line_alias[(1, 2)] == (1, 69)
