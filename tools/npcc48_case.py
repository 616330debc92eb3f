"""Write plant/cases/npcc48.toml from PST's datanp48.m (the project's PST reader, then its table format).

    .venv/bin/python tools/npcc48_case.py [PATH/datanp48.m [OUT.toml]]   (default: ../shared/cases/pst_archive/)

Every table is written as the reader maps it (PST column order, named columns, units), with the
file's provenance in the header; options as the reader sets them (pst_compat, the monitored lines
of lmon_con). The case is the system as given: no PSS, no governors, no FACTS.
"""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from plant.case import SCHEMAS  # noqa: E402
from plant.pst_reader import read_pst_case  # noqa: E402

DEFAULT = ROOT.parent / "shared" / "cases" / "pst_archive" / "datanp48.m"

HEADER = """\
# npcc48: the NPCC 48-machine, 140-bus system exactly as PST 3.0's datanp48.m gives it.
#
# Source of the numbers: PST v3.0 (J. H. Chow, G. Rogers, K. W. Cheung, RPI), file
# data/archive_data/archive_PSTv3p0_data/datanp48.m in sandialabs/snl-pstess at commit
# a207f93464974b25b5b53d80e8350639dd04b592 (MIT licence; md5 {md5}); "npcc 48 machine system
# data, Joe Chow, 4/92", the NPCC (north-eastern US and Canada) model of which PST's data16m (New
# England and New York) is a reduction. 27 machines with a transient model and 24 IEEE DC1 exciters,
# 21 classical machines, no PSS, no governors. Rewritten by tools/npcc48_case.py in gridmpc's table
# format (plant/case.py): PST column order, named columns, units given; bus/line/load data per unit
# on 100 MVA, machine and exciter data on the machine base, angles in degrees, times in seconds.
# Two machines on one bus share its generation (p_share, q_share: PST mac_con columns 22-23).
# The file's own disturbance (sw_con) is scenarios/npcc48-slg-111.toml. The project's control
# set-up (which inputs the MPCs drive) is in plant/cases/npcc48.md.
"""


# the project's own: lines recorded by default (the file has no lmon_con): the two ties of New England
# (units 1-9) to the rest, 35-73 first (the 0.606 Hz mode, units 1-9 against 10 and 27-30, swings
# across it; J_tie is measured on it), and the line of the file's own fault
EXTRA_OPTIONS = {"monitor": ["35-73", "29-37", "111-105"]}


def fmt(v: float) -> str:
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))
    return repr(float(v))


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    src = Path(args[0]) if args else DEFAULT
    case = read_pst_case(src)
    md5 = hashlib.md5(src.read_bytes()).hexdigest()
    out = [HEADER.format(md5=md5), "[case]", 'name = "npcc48"',
           'description = "PST 3.0 datanp48: NPCC 48 machines, 140 buses; DC1 exciters on 24 units, no PSS, '
           'no governors"',
           f'source = "PST 3.0 datanp48.m (sandialabs/snl-pstess a207f934, md5 {md5})"',
           f"base_mva = {fmt(case.base_mva)}", f"freq_hz = {fmt(case.freq_hz)}", "", "[options]"]
    options = {**case.options, **EXTRA_OPTIONS}
    for k, v in options.items():
        out.append(f"{k} = " + (("true" if v else "false") if isinstance(v, bool) else
                                "[" + ", ".join(f'"{x}"' for x in v) + "]" if isinstance(v, list) else fmt(v)))
    for name, tab in case.tables.items():
        if tab.size == 0:
            continue
        cols = [c for c, *_ in SCHEMAS[name]]
        units = [u for _, u, *_ in SCHEMAS[name]]
        out += ["", f"[{name}]", "columns = [" + ", ".join(f'"{c}"' for c in cols) + "]",
                "units   = [" + ", ".join(f'"{u}"' for u in units) + "]", "rows = ["]
        out += ["  [" + ", ".join(fmt(v) for v in row) + "]," for row in tab]
        out.append("]")
    path = Path(args[1]) if len(args) > 1 else ROOT / "plant" / "cases" / "npcc48.toml"
    path.write_text("\n".join(out) + "\n")
    print(f"wrote {path} ({sum(t.shape[0] for t in case.tables.values())} rows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
