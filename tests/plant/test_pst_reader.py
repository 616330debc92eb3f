"""PST data-file reader: MATLAB subset, table mapping, sw_con scenarios, error messages."""
import math
from pathlib import Path

import numpy as np
import pytest

from plant.case import TABLE_ORDER, load_case
from plant.errors import CaseError
from plant.pst_reader import parse_pst_text, read_pst_case, read_pst_scenario
from plant.scenario import make_event
from tests.conftest import SHARED, read_table

DATA16M = SHARED / "cases" / "data16m.m"

# a tiny valid PST case: swing generator bus 1, load bus 2 (PST column layouts, minimum widths)
TINY = """\
% tiny test system
bus = [1 1.0 0 0 0 0   0   0 0 1;
       2 1.0 0 0 0 1.0 0.2 0 0 3];
line = [1 2 0.01 0.1 0.0];
mac_con = [1 1 100 0.1 0 1.0 0.3 0.25 5 0.05 0.9 0.5 0.25 1 0.05 5];
"""
SW_TAIL = """\
sw_con = [0    0 0 0 0 0   0.01;
          0.1  {near} {far} 0 0 {kind} 0.005;
          0.15 0 0 0 0 0   0.005;
          0.2  0 0 0 0 0   0;
          2.0  0 0 0 0 0   0];
"""


def write(tmp_path: Path, text: str, name: str = "tiny.m") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def need_data16m() -> Path:
    if not DATA16M.exists():
        pytest.skip(f"{DATA16M} not available: PST 3.0's data16m.m (archive data/archive_data/"
                    f"archive_PSTv3p0_data/data16m.m of sandialabs/snl-pstess), read from the project's shared "
                    f"folder ../shared/cases when it is beside the checkout (see README, Run the tests)")
    return DATA16M


def matrix(src: str) -> np.ndarray:
    return parse_pst_text(f"bus = {src};")["bus"]


# ---------------------------------------------------------------------------------------------- data16m


def test_data16m_tables_equal_project_case():
    path = need_data16m()
    ref = load_case("data16m")
    for case in (read_pst_case(path), load_case(path)):
        for t in TABLE_ORDER:
            assert np.array_equal(case.tables[t], ref.tables[t]), t
        assert (case.name, case.origin, case.base_mva, case.freq_hz) == ("data16m", "data16m.m", 100.0, 60.0)
        assert case.options == {"pst_compat": True} == ref.options
        assert case.source == f"PST data file {path}"


def test_data16m_sw_con_scenario():
    sc = read_pst_scenario(need_data16m())
    assert sc.name == "data16m-sw_con"
    assert sc.duration == 5.0
    assert sc.pst_steps == [(0.0, 0.01), (0.1, 0.005), (0.15, 0.005), (0.2, 0.005), (0.5, 0.01), (1.0, 0.02)]
    assert sc.events == [make_event({"t": 0.1, "kind": "fault", "bus": 29}),
                         make_event({"t": 0.15, "kind": "open_line_end", "line": [29, 28], "bus": 29}),
                         make_event({"t": 0.2, "kind": "trip_line", "line": [29, 28]})]


def test_data16m_file_reproduces_pst_run(tmp_path):
    """data16m.m with its sw_con moved to PST's bus-1 fault run: case + scenario from the .m file
    reproduce PST's own simulation (tests/data/pst_fault_bus1_trip.csv) sample for sample."""
    from plant.simulator import Simulator
    from plant.system import PowerSystem

    src = need_data16m().read_text()
    fault, end = "0.1  29    28    0    0    0    0.005;", "5.0  0    0    0    0    0    0];"
    assert fault in src and end in src
    p = write(tmp_path, src.replace(fault, "0.1 1 2 0 0 0 0.005;").replace(end, "10.0 0 0 0 0 0 0];"),
              "data16m_bus1.m")
    sc = read_pst_scenario(p)
    rec = Simulator(PowerSystem(load_case(p)), sc, pst_steps=True).run(sc.duration)
    ref = read_table("pst_fault_bus1_trip.csv")
    np.testing.assert_allclose(rec.t, ref["t"], atol=1e-9)
    om = rec.omega()
    assert max(np.max(np.abs(om[:, g] - ref[f"omega_G{g + 1}"])) for g in range(16)) < 1e-8


# ---------------------------------------------------------------------------------------------- MATLAB subset


@pytest.mark.parametrize("src, expected", [
    ("[1/4 -2*3 (1+1)]", [[0.25, -6, 2]]),
    ("[1 -2]", [[1, -2]]),
    ("[1 - 2]", [[-1]]),
    ("[1- 2]", [[-1]]),
    ("[1 -2*3]", [[1, -6]]),
    ("[1 - -2]", [[3]]),
    ("[1 +2]", [[1, 2]]),
    ("[2 * 3, 2 ^ 3]", [[6, 8]]),
    ("[(1 -2)]", [[-1]]),                      # inside parentheses blanks do not separate
    ("[-pi/2, 2^-1 -2^2 2\\6]", [[-math.pi / 2, 0.5, -4, 3]]),
    ("[1e-3 1.2E+02 .5 5. -0.5 1.5e2]", [[1e-3, 120, 0.5, 5, -0.5, 150]]),
    ("[1,2,3;4 5 6]", [[1, 2, 3], [4, 5, 6]]),
    ("[1 2\n 3 4]", [[1, 2], [3, 4]]),
    ("[1 2;\n\n 3 4;\n]", [[1, 2], [3, 4]]),
    ("[1 2 ...  comment after a continuation\n 3]", [[1, 2, 3]]),
    ("[1 2 % 3 4\n 5 6]", [[1, 2], [5, 6]]),
    ("[5.0...\n 6 1; 7 -5.0...\n 8]", [[5, 6, 1], [7, -5, 8]]),
    ("[5...\n6]", [[5, 6]]),
    ("[ 1, 2, ]", [[1, 2]]),
    ("[1\t2  ,3]", [[1, 2, 3]]),
])
def test_matrix_literals(src, expected):
    np.testing.assert_array_equal(matrix(src), np.array(expected, dtype=float))


def test_empty_matrix():
    assert parse_pst_text("bus = [];\nline = [ ];")["line"].shape == (0, 0)


def test_file_level_syntax():
    text = ("%{\nbus = [9 9];\n%}\n"
            "disp('100% sure; line = [7 7]')   % a string with % and ; is not a comment\n"
            "x = 5; clear y, bus = [1 2];\n"
            'title = "say ""hi"" %";\n'
            "bus = [3 4 ... first row continues\n  5];\r\n"
            "bus(2, 4) = 1/2;\n"
            "ibus_con = [1 0]; stab_con = [1 2 3]; junk = [1 abc];\n"
            "tg_con = [1 2]'\n")    # a transposed literal
    np.testing.assert_array_equal(parse_pst_text(text)["tg_con"], [[1], [2]])
    got = parse_pst_text(text.replace("tg_con = [1 2]'\n", ""))
    assert set(got) == {"bus"}                        # line only appears inside a string
    np.testing.assert_array_equal(got["bus"], [[3, 4, 5, 0], [0, 0, 0, 0.5]])  # last wins, then grown


def test_defaults_and_exciter_split(tmp_path):
    text = TINY + "exc_con = [0 1 0.01 200 0 0 0 5 -5;\n           ];\n"
    text += "pss_con = [1 1 20 10 0.2 0.1 0 0 0.1];\ntcsc_con = [];\n"
    c = read_pst_case(write(tmp_path, text))
    np.testing.assert_array_equal(c.tables["bus"][:, 10:], [[999, -999, 0, 0], [999, -999, 0, 0]])
    np.testing.assert_array_equal(c.tables["line"], [[1, 2, 0.01, 0.1, 0, 0, 0, 1, 0, 0, 0]])   # in service, no tap changer
    assert c.tables["machine"].shape == (1, 23) and not c.tables["machine"][0, 16:].any()
    np.testing.assert_array_equal(c.tables["exciter_static"], [[1, 0.01, 200, 0, 0, 0, 5, -5]])
    assert c.tables["exciter_dc"].shape == (0, 17)
    assert c.tables["pss"][0, 8:].tolist() == [0.1, -0.1]          # 9 columns: Vmin = -Vmax
    for t in ("load", "governor", "tcsc"):
        assert c.tables[t].shape[0] == 0
    load_case(write(tmp_path, text, "tiny_ok.m"))                 # and it validates


def test_dc_exciter_and_extra_columns(tmp_path):
    dc = "1 1 0 40 0.02 0 0 10 -10 1 0.785 3.9 0.07 5.2 0.91 0.03 1 0 0 0"
    text = (TINY.replace("0.05 5];", "0.05 5 0 0 1 0 7 1 1];")   # 23 columns, p/q shares 1 1
            + f"exc_con = [{dc}];\ntg_con = [1 1 1 25 5 0.1 0.5 0 1.25 5 99];\n")
    c = load_case(write(tmp_path, text))
    np.testing.assert_array_equal(c.tables["exciter_dc"][0], [float(v) for v in dc.split()[:17]])
    assert c.tables["machine"][0, 16:].tolist() == [0, 0, 1, 0, 7, 1, 1]
    np.testing.assert_array_equal(c.tables["governor"], [[1, 1, 1, 25, 5, 0.1, 0.5, 0, 1.25, 5]])


# ---------------------------------------------------------------------------------------------- errors


@pytest.mark.parametrize("old, new, match", [
    ("mac_con = [", "mac_cnn = [", r"tiny\.m: required table 'mac_con' is missing"),
    ("bus = [", "bus = []; x = [", r"required table 'bus' is empty"),
    ("0.01 0.1 0.0]", "0.01 abc 0.0]", r"tiny\.m: table 'line' row 1 column 4 \(line 4\): non-numeric entry 'abc'"),
    ("0 0 1.0 0.2", "0 0 (1.0+ 0.2", r"table 'bus' row 2 column 6 .*unbalanced parenthesis"),
    ("0.2 0 0 3]", "0.2 0 0 3 7]", r"table 'bus' row 2 \(line 3\): has 11 entries but row 1 has 10"),
    ("0.01 0.1 0.0]", "0.01 0.1 2*]", r"table 'line' row 1 column 5 .*non-numeric entry '2\*' \(incomplete"),
    ("0.01 0.1 0.0]", "0.01 0.1 / 2 'x']", r"table 'line' row 1 column 5 .*non-numeric entry ''x''"),  # 0.1 / 2 is one
    ("0.01 0.1 0.0]", "0.01 0.1 1/0]", r"table 'line' row 1 column 5 .*division by zero"),
    ("0.25 1 0.05 5]", "0.25]", r"table 'mac_con' has 13 columns; PST needs at least 16"),
    ("0.01 0.1 0.0]", "0.01]", r"table 'line' has 3 columns; PST needs at least 5"),
    ("0.01 0.1 0.0];", "0.01 0.1 0.0;", r"table 'line' \(line 4\): unterminated matrix literal: the bracket "
                                        r"opened on line 4 is not closed before line 5"),
    ("0.05 5];", "0.05 5;", r"table 'mac_con'.*unterminated.*before the end of the file"),
    ("line = [1 2 0.01 0.1 0.0];", "line = lines_data;", r"table 'line' \(line 4\): 'lines_data' cannot be "
                                                        r"read: unknown name 'lines_data'"),
    ("line = [", "if 1\nline = [", r"table 'line'.*inside an if/for/while block"),
    ("% tiny", "rlmod_con = [1 2 100 1 -1 10 0.05];", r"table rlmod_con \(reactive load modulation\) is not supported"),
    ("% tiny", "tcsc_dc{1, 1} = ctrl;", r"table tcsc_dc .*is not supported"),
    ("% tiny", "bus = [1 2]; bus(:, 1:2) = [1 2 3];", r"statement 'bus\(:, 1:2\) = \[1 2 3\]' cannot be "
                                                     r"read \(1x3 values for a 1x2 block\)"),
    ("% tiny", "bus = [1 2]; bus(0, 1) = 1;", r"cannot be read \(index 0 must be a positive integer\)"),
    ("% tiny", "bus = [1 2]; bus(1, 1) = line(1, 1);", r"cannot be read \(unknown name 'line'"),
])
def test_malformed_files(tmp_path, old, new, match):
    assert old in TINY
    with pytest.raises(CaseError, match=match):
        read_pst_case(write(tmp_path, TINY.replace(old, new, 1)))


@pytest.mark.parametrize("extra, match", [
    ("exc_con = [0 1 0.01 200 0 0 0 5 -5;\n 3 1 0 1 1 1 1 1 1];",
     r"table 'exc_con' has 9 columns; PST needs at least 20 for ST3 exciters \(type 3\)"),
    ("exc_con = [4 1 0.01 200 0 0 0 5 -5];", r"table 'exc_con' row 1 column 1 .*type 4 .*smppi.* not supported"),
    ("exc_con = [7 1 0.01 200 0 0 0 5 -5];", r"table 'exc_con' row 1 column 1 .*exciter type 7 is unknown"),
    ("exc_con = [1 1 0.01 200 0 0 0 5 -5];", r"table 'exc_con' has 9 columns; PST needs at least 17 for DC"),
    ("exc_con = [0 1 0.01 200 0 0 0 5];", r"table 'exc_con' has 8 columns; PST needs at least 9"),
    ("tg_con = [2 1 1 25 5 0.1 0.5 0 1.25 5];", r"table 'tg_con' row 1 column 1 .*type 2 \(hydro"),
    ("pss_con = [1 1 20 10 0.2 0.1 0 0];", r"table 'pss_con' has 8 columns; PST needs at least 9"),
])
def test_unsupported_models(tmp_path, extra, match):
    with pytest.raises(CaseError, match=match):
        read_pst_case(write(tmp_path, TINY + extra + "\n"))


def test_unsupported_tables_may_be_empty(tmp_path):
    text = TINY + "svc_con = [1 2 3];\nsvc_con = [];\nlmod_con = [];\ntcsc_dc = {};\nexc_con1 = [1 2 3];\n"
    assert read_pst_case(write(tmp_path, text)).n("machine") == 1


def test_unreadable_file(tmp_path):
    with pytest.raises(CaseError, match=r"nothere\.m: cannot read"):
        read_pst_case(tmp_path / "nothere.m")


@pytest.mark.parametrize("old, new, match", [
    ("line = [1 2", "line = [1 7", r"tiny\.m: table 'line' row 1 column 2 \('to'\): unknown bus 7"),
    ("0.25 5 0.05", "0.25 -5 0.05", r"tiny\.m: table 'machine' row 1 column 9 \('Tdop'\): negative time constant"),
])
def test_validation_errors_name_table_row_column(tmp_path, old, new, match):
    """Semantic checks come from plant.case.validate; rows and columns are PST's (same order)."""
    with pytest.raises(CaseError, match=match):
        load_case(write(tmp_path, TINY.replace(old, new, 1)))


# ---------------------------------------------------------------------------------------------- sw_con


def sw_case(tmp_path, near=2, far=1, kind=0, extra=""):
    return write(tmp_path, TINY + extra + SW_TAIL.format(near=near, far=far, kind=kind))


def test_no_sw_con_gives_no_scenario(tmp_path):
    assert read_pst_scenario(write(tmp_path, TINY)) is None
    assert read_pst_scenario(write(tmp_path, TINY + "sw_con = [];")) is None


@pytest.mark.parametrize("kind, events", [
    (0, [{"t": 0.1, "kind": "fault", "bus": 2},
         {"t": 0.15, "kind": "open_line_end", "line": [2, 1], "bus": 2},
         {"t": 0.2, "kind": "trip_line", "line": [2, 1]}]),
    (7, [{"t": 0.1, "kind": "fault", "bus": 2}, {"t": 0.15, "kind": "clear_fault", "bus": 2}]),
    (4, [{"t": 0.1, "kind": "trip_line", "line": [2, 1]}]),
    (5, [{"t": 0.1, "kind": "load_step", "bus": 2, "dP": -1.0, "dQ": -0.2}]),
    (6, []),
])
def test_sw_con_fault_types(tmp_path, kind, events):
    sc = read_pst_scenario(sw_case(tmp_path, kind=kind))
    assert sc.name == "tiny-sw_con" and sc.duration == 2.0
    assert sc.pst_steps == [(0.0, 0.01), (0.1, 0.005), (0.15, 0.005), (0.2, 0.01)]   # h = 0 -> 0.01
    assert sc.events == [make_event(e) for e in events]


def test_sw_con_parallel_line_switches_first_circuit(tmp_path):
    p = sw_case(tmp_path).read_text().replace("0.1 0.0];", "0.1 0.0;\n 2 1 0.01 0.1 0.0];")
    sc = read_pst_scenario(write(tmp_path, p))
    assert [e.get("circuit") for e in sc.events] == [None, 1, 1]
    load_case(write(tmp_path, p))


@pytest.mark.parametrize("kw, match", [
    ({"kind": 1}, r"table 'sw_con' row 2 column 4 .*fault type 1 \(line-to-ground fault\) needs sequence "
                  r"impedances in columns 4-5 giving x_f > 0, got 0, 0"),
    ({"kind": 9}, r"row 2 column 6 .*unknown fault type 9"),
    ({"near": 5}, r"table 'sw_con' row 2 column 2: bus 5 is not in table 'bus'"),
    ({"far": 2}, r"table 'sw_con' row 2 column 3: no line 2-2"),
    ({"kind": 5, "extra": "load_con = [2 0 0 0.5 0];\n"}, r"loss of load .*load_con row 1.*not supported"),
])
def test_sw_con_errors(tmp_path, kw, match):
    with pytest.raises(CaseError, match=match):
        read_pst_scenario(sw_case(tmp_path, **kw))


@pytest.mark.parametrize("old, new, match", [
    ("0.15 0 0", "0.05 0 0", r"table 'sw_con' row 3 column 1 .*not below the previous"),
    ("sw_con = [0 ", "sw_con = [0.5 ", r"row 1 column 1: start time 0.5 s: only 0"),
    ("0.15 0 0 0 0 0   0.005;\n          0.2  0 0 0 0 0   0;\n          2.0  0 0 0 0 0   0];",
     "0.15 0 0 0 0 0 0];", r"'sw_con' has 3 rows; PST needs at least 4"),
])
def test_sw_con_schedule_errors(tmp_path, old, new, match):
    text = sw_case(tmp_path).read_text()
    assert old in text
    text = text.replace(old, new)
    with pytest.raises(CaseError, match=match):
        read_pst_scenario(write(tmp_path, text))


def test_sw_con_four_rows_end_at_far_end_clearing(tmp_path):
    text = sw_case(tmp_path).read_text().replace("0.2  0 0 0 0 0   0;\n          2.0  0 0 0 0 0   0];",
                                                 "0.2 0 0 0 0 0 0];")
    sc = read_pst_scenario(write(tmp_path, text))
    assert sc.duration == 0.2 and sc.pst_steps == [(0.0, 0.01), (0.1, 0.005), (0.15, 0.005)]


# ---------------------------------------------------------------------------------------------- statements


def test_matlab_statements_beyond_literals():
    text = """\
line = [1 2 3 4 5; 2 3 4 5 6; 4 5 6 7 8];
bus = [1 2 3 400 500 600 700 8 9 10; 2 3 4 5 6 7 8 9 10 11];
bus(:,4:7) = bus(:,4:7)/100;   % MVA to pu conversion (datanp48)
lmon_con = [1:length(line(:,1))]';   % d2a_dce
pss_con = bus(1,:);          % row taken from a table
pss_con(2, :) = [9 8 7 6 5 4 3 2 1 0];
tg_con = bus(end, [1 3]) * 2 - 1;
tg_con(2, end + 1) = 2^-1 + size(line, 1);
exc_con = [1 2 3 4 5 6 7]';  % data50m's transposed list
load_con = zeros(2, 3) + ones(2, 3) .* [1 2 3; 4 5 6];
load_con(:, 2) = load_con(:, 1) + 10 ...
              - 1;
"""
    got = parse_pst_text(text)
    np.testing.assert_allclose(got["bus"][:, 3:7], [[4, 5, 6, 7], [0.05, 0.06, 0.07, 0.08]])
    np.testing.assert_array_equal(got["bus"][:, [0, 1, 2, 7, 8, 9]], [[1, 2, 3, 8, 9, 10], [2, 3, 4, 9, 10, 11]])
    np.testing.assert_array_equal(got["lmon_con"], [[1], [2], [3]])
    np.testing.assert_array_equal(got["pss_con"][1], [9, 8, 7, 6, 5, 4, 3, 2, 1, 0])
    np.testing.assert_allclose(got["pss_con"][0], got["bus"][0])
    np.testing.assert_allclose(got["tg_con"], [[3, 7, 0], [0, 0, 3.5]])
    assert got["exc_con"].shape == (7, 1)
    np.testing.assert_array_equal(got["load_con"], [[1, 10, 3], [4, 13, 6]])


def test_shared_generator_bus_and_monitored_lines(tmp_path):
    """Two machines on bus 1 taking 60 % / 40 % of its P and 70 % / 30 % of its Q (mac_con cols 22-23)."""
    from plant.system import PowerSystem

    m2 = "2 1 100 0.1 0 1.0 0.3 0.25 5 0.05 0.9 0.5 0.25 1 0.05 4"
    text = TINY.replace("0.05 5];", f"0.05 5 0 0 0 0 0 0.6 0.7;\n {m2} 0 0 0 0 0 0.4 0.3];")
    text += "lmon_con = [1];\n"
    case = load_case(write(tmp_path, text))
    assert case.option("monitor") == ["1-2"]
    ps = PowerSystem(case)
    assert ps.rest_residual()[0] < 1e-9
    # independent fact: the two machines' electrical outputs add up to the load-flow generation of bus 1
    from plant.network import Topology
    from plant.models.machine import rotor_phasors
    net = ps.network.reduced(Topology())
    psi = rotor_phasors(ps.mac, ps.view(ps.x0, "mac"))[3]
    Ig = net.gen_currents(psi, net.solve(psi, np.zeros(0), ps.Vn0, tol=1e-12))
    S = ps.pf.V[0] * np.conj(Ig)
    np.testing.assert_allclose(S, [0.6 * ps.pf.Pg[0] + 0.7j * ps.pf.Qg[0], 0.4 * ps.pf.Pg[0] + 0.3j * ps.pf.Qg[0]],
                               atol=1e-9)


@pytest.mark.parametrize("kind, z0, z2, x", [(1, 0.001, 0.1, 0.001 * 0.1 / 0.101), (2, 0.02, 0.05, 0.07),
                                             (3, 0.03, 0.05, 0.03)])
def test_unbalanced_faults_as_pst_applies_them(tmp_path, kind, z0, z2, x):
    text = sw_case(tmp_path, kind=kind).read_text().replace(f"0.1  2 1 0 0 {kind}", f"0.1  2 1 {z0} {z2} {kind}")
    sc = read_pst_scenario(write(tmp_path, text))
    assert sc.events[0].get("x") == pytest.approx(x, rel=1e-12)
    assert [e.kind for e in sc.events] == ["fault", "open_line_end", "trip_line"]
    assert [e.t for e in sc.events] == [0.1, 0.15, 0.2]
