"""Bad input on the command line: one ``error: ...`` line on stderr, exit code 2, and nothing
written in --out (the checks come before any work). Also: every option of every user command has a
help text and its default shows in --help; internal commands say so; inject --help lists the kinds."""
import argparse
import subprocess
import sys

import pytest

from gridmpc.cli import INTERNAL, build_parser, main

COMMANDS = {   # the smallest valid invocation of each command, --out last
    "simulate": ["simulate", "--case", "paper70", "--no-plot"],
    "modes": ["modes", "--case", "paper70"],
    "powerflow": ["powerflow", "--case", "paper70"],
    "run": ["run", "--scheme", "none"],
    "compare": ["compare"],
    "launch": ["launch", "-q"],
}


def assert_one_error(capsys, argv, *words):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("error: "), err
    for w in words:
        assert w in err[0], err[0]
    return err[0]


def refuse_duration(tmp_path, capsys, cmd, duration):
    out = tmp_path / "o"
    line = assert_one_error(capsys, COMMANDS[cmd] + ["--duration", duration, "--out", str(out)],
                            "duration must be a positive number of seconds")
    assert not out.exists()
    return line


@pytest.mark.parametrize("cmd", ["simulate", "run", "compare", "launch"])
@pytest.mark.parametrize("duration", ["0", "-5", "nan"])
def test_bad_duration_is_refused(tmp_path, capsys, cmd, duration):
    refuse_duration(tmp_path, capsys, cmd, duration)


def test_the_duration_message_is_the_same_everywhere(tmp_path, capsys):
    lines = {cmd: refuse_duration(tmp_path, capsys, cmd, "-5") for cmd in ("simulate", "run", "compare", "launch")}
    assert len(set(lines.values())) == 1, lines


@pytest.mark.parametrize("cmd", list(COMMANDS))
@pytest.mark.parametrize("under", [False, True])
def test_out_naming_a_file_is_refused_before_any_work(tmp_path, capsys, cmd, under):
    f = tmp_path / "a-file"
    f.write_text("keep me")
    out = f / "sub" if under else f
    assert_one_error(capsys, COMMANDS[cmd] + ["--out", str(out)], "--out", "a file, not a folder")
    assert f.read_text() == "keep me"


@pytest.mark.parametrize("argv, words", [
    (["--case", "nope"], ["case 'nope' not found"]),
    (["--scenario", "BAD_EVENT"], ["scenario", "unknown bus 999 in case paper70"]),
    (["--areas", "nope"], ["nope"]),
    (["--r-input", "-1"], ["r_input must be a number in [0"]),
    (["--latency-ms", "-3"], ["latency_ms"]),
])
def test_launch_refuses_a_bad_configuration_before_starting_anything(tmp_path, capsys, argv, words):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[[events]]\nt = 0.1\nkind = "fault"\nbus = 999\n')
    argv = [str(bad) if a == "BAD_EVENT" else a for a in argv]
    out = tmp_path / "o"
    assert_one_error(capsys, ["launch", "-q", "--duration", "1", *argv, "--out", str(out)], *words)
    assert not out.exists()


@pytest.mark.parametrize("cmd", ["run", "compare"])
def test_closed_loop_mpc_settings_are_checked_before_any_work(tmp_path, capsys, cmd):
    out = tmp_path / "o"
    assert_one_error(capsys, COMMANDS[cmd] + ["--offset-decay", "1.5", "--out", str(out)], "offset_decay")
    assert not out.exists()


def test_usage_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--scheme", "magic", "--out", "x"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and err[0].startswith("error: gridmpc run: argument --scheme")


def test_mpc_and_schema_errors_are_input_errors(capsys, monkeypatch):
    from area_controller.errors import MPCError, QPSolveError, ShapeError
    from bus_schemas import SchemaError
    from plant.errors import GridMPCError

    assert issubclass(MPCError, GridMPCError) and issubclass(ShapeError, GridMPCError)
    assert issubclass(QPSolveError, GridMPCError)
    import gridmpc.commands as commands

    def boom(args):
        raise SchemaError("Status.note: too long", code="size")
    monkeypatch.setattr(commands, "cmd_inject", boom)
    assert main(["inject", "bus_fault", "bus=1"]) == 2
    assert capsys.readouterr().err == "error: Status.note: too long\n"


def _subcommands():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return p, sub


def test_every_option_of_every_user_command_has_help_and_shows_its_default():
    _, sub = _subcommands()
    for name, sp in sub.choices.items():
        if name in INTERNAL:
            continue
        text = sp.format_help()
        for a in sp._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            assert a.help, f"gridmpc {name} {a.option_strings or a.dest}: no help text"
            if a.option_strings and a.nargs != 0 and a.default is not None:
                h = sp.formatter_class(prog="x")._get_help_string(a) % {"default": a.default}
                assert "default" in h.lower(), f"gridmpc {name} {a.option_strings}: default {a.default!r} not shown"
        assert "%(default)" not in text


def test_internal_commands_are_marked():
    p, sub = _subcommands()
    helps = {c.dest: c.help for c in sub._choices_actions}
    assert set(INTERNAL) <= set(helps)
    for name in INTERNAL:
        assert helps[name].startswith("internal:"), helps[name]
    for name in ("simulate", "modes", "run", "compare", "launch", "inject"):
        assert not helps[name].startswith("internal")


def test_inject_help_lists_every_kind_with_its_parameters():
    from gridmpc.faults import KINDS

    _, sub = _subcommands()
    text = sub.choices["inject"].format_help()
    for kind, k in KINDS.items():
        line = next((ln for ln in text.splitlines() if ln.strip().startswith(kind + " ")), None)
        assert line is not None, kind
        for p in list(k.required) + list(k.optional):
            assert f"{p}=" in line, (kind, p)


def test_the_module_entry_point_prints_one_line(tmp_path):
    """The same through ``python -m gridmpc.cli`` (what a user runs): no traceback."""
    p = subprocess.run([sys.executable, "-m", "gridmpc.cli", "run", "--scheme", "none", "--duration", "-5",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and p.stderr.startswith("error: duration"), p.stderr
