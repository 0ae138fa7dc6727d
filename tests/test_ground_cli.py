"""``python -m ground``: one sub-command table serves the dispatch and ``--help`` (issue 19).

The expected sub-commands come from the module docstring's usage lines (the operator's
documentation), not from the table; each row is driven through :func:`ground.__main__.main`
with a command line written from that documentation, and must reach its own handler.
"""

import re

import pytest

from ground import __main__ as gmain

# A valid command line per documented sub-command (the docstring's usage lines); the handler
# is replaced, so nothing connects, reads a key or writes a file.
ARGS = {
    "command": ["--connect", "udpin:127.0.0.1:0", "--key", "k.hex", "reset_filter"],
    "param": ["--connect", "udpin:127.0.0.1:0", "--key", "k.hex", "TLM_HB_HZ", "2"],
    "replay": ["flight.tlog", "--port", "0"],
    "keys": ["--key", "k.hex"],
    "keygen": ["--key", "k.hex", "--owner", "halfsat"],
    "modes": ["--install"],
}


def _documented() -> list[str]:
    return re.findall(r"^\s+python -m ground (\w+)", gmain.__doc__, re.M)


def test_table_matches_the_documented_sub_commands():
    assert sorted(_documented()) == sorted(ARGS)
    assert sorted(gmain.SUBCOMMANDS) == sorted(ARGS)


def test_help_epilog_lists_every_row(capsys):
    with pytest.raises(SystemExit) as ex:
        gmain.main(["--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    for name, row in gmain.SUBCOMMANDS.items():
        assert re.search(rf"^  {re.escape(name)} +{re.escape(row.help)}$", out, re.M), name


@pytest.mark.parametrize("name", sorted(ARGS))
def test_every_row_is_reachable(name, monkeypatch, capsys):
    seen = []

    def fake(a):
        seen.append(a)
        return 7

    row = gmain.SUBCOMMANDS[name]
    monkeypatch.setitem(gmain.SUBCOMMANDS, name, row._replace(run=fake))
    assert gmain.main([name, *ARGS[name]]) == 7
    assert len(seen) == 1
    with pytest.raises(SystemExit) as ex:
        gmain.main([name, "--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: python -m ground {name} ") and row.help in out


def test_param_is_the_command_handler_with_param(monkeypatch):
    """``param NAME VALUE`` reaches cmd_command as ``command param NAME VALUE`` did."""
    got = []
    monkeypatch.setattr(gmain, "cmd_command", lambda ns: got.append((ns.name, ns.args)) or 0)
    argv = ["param", "--connect", "udpin:127.0.0.1:0", "--key", "k.hex", "TLM_HB_HZ", "-1"]
    assert gmain.main(argv) == 0
    assert got == [("param", ["TLM_HB_HZ", "-1"])]


@pytest.mark.parametrize("argv", [["bogus"], ["comand", "--connect", "udpin:127.0.0.1:0"],
                                  ["Keys", "--key", "k.hex"]])
def test_unknown_sub_command_is_one_clear_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as ex:
        gmain.main(argv)
    assert ex.value.code == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert f"unknown sub-command {argv[0]!r}" in err[0]
    for name in gmain.SUBCOMMANDS:
        assert name in err[0]
