"""halfsat ground station command line.

    python -m ground --connect URL [--key FILE] [--tlog PATH] [--no-viewer] [--port N]
    python -m ground command --connect URL --key FILE NAME [ARGS...]
    python -m ground param --connect URL --key FILE NAME VALUE
    python -m ground replay TLOG [--port N]
    python -m ground keys --key FILE     (MAVProxy passphrases of the two link keys)
    python -m ground keygen --key FILE [--owner USER]   (a new mission key, mode 0600)
    python -m ground modes [--install]   (HEARTBEAT mode names, for MAVProxy/mavutil)

URL: a pymavlink connection string (``udpin:0.0.0.0:14550``, ``/dev/ttyUSB0``
with ``--baud``). The key file holds the 32-byte mission key as 64 hex
characters, mode 0600, kept outside the repository. See docs/telemetry_ground.md.

Sub-commands: one row each in :data:`SUBCOMMANDS` (help, arguments, handler, the errors
reported as one line with exit status 2); the dispatch and the ``--help`` epilog both
read it. A first word that is no sub-command is refused with exit status 2 (live mode
takes no positional argument).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from flight.link import signing
from flight.app.cli_types import OneLineParser, tcp_port
from flight.link.mavlink import halfsat as mav


def _check_outside_repo(path: str) -> None:
    """The mission key must never live in a git work tree (it would end up committed)."""
    p = Path(path).resolve()
    for d in p.parents:
        if (d / ".git").exists():
            raise signing.KeyFileError(f"{p}: key file is inside the git work tree {d}; "
                                       "keep the mission key outside the repository")


def _station(a):
    from ground.station import Station

    if a.key:
        _check_outside_repo(a.key)
    key = signing.load_key(a.key) if a.key else None
    return Station(a.connect, key=key, tlog=getattr(a, "tlog", None), state_dir=a.state_dir,
                   baud=a.baud, target_system=a.target, peer=a.peer)


def _connect(text: str) -> str:
    from ground.ports import check_connect

    try:
        return check_connect(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _common(p):
    p.add_argument("--connect", required=True, type=_connect,
                   help="udpin:HOST:PORT, udpout:HOST:PORT or a serial device /dev/NAME")
    p.add_argument("--baud", type=int, default=57600, help="serial baud rate")
    p.add_argument("--state-dir", default=None, help="where the uplink signing timestamp persists")
    p.add_argument("--target", type=int, default=1, help="spacecraft MAVLink system id")
    p.add_argument("--peer", default=None,
                   help="udpin: the spacecraft's HOST:PORT, the only address commanded "
                        "(default: the sender of the last authenticated downlink packet)")


def _viewer(a, source, **kw):
    """Start the viewer on ``--bind``/``--port``; a busy port stops ``source`` and is one
    clear OSError (the caller prints it, exit 2)."""
    from ground.viewer.server import ViewerServer

    try:
        return ViewerServer(source.state, port=a.port, host=a.bind, **kw).start()
    except OSError as exc:
        source.stop()
        raise OSError(f"viewer on {a.bind}:{a.port}: {exc.strerror or exc} "
                      "(another viewer running? use --port)") from None


def cmd_live(a) -> int:
    st = _station(a).start()
    viewer = None
    if not a.no_viewer:
        viewer = _viewer(a, st, station=st)
        print(f"viewer: {viewer.url}", flush=True)
    try:
        end = time.monotonic() + a.duration if a.duration else None
        while end is None or time.monotonic() < end:
            time.sleep(1.0)
            ln = st.state.d["link"]
            print(f"records {ln.get('records', 0)} missing {ln.get('missing', 0)} "
                  f"loss {ln.get('loss_pct', 0.0):.1f}%", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        if viewer:
            viewer.stop()
        st.stop()
    return 0


def cmd_command(a) -> int:
    st = _station(a).start()
    try:
        if a.name == "param":
            if len(a.args) != 2:
                print("param needs NAME VALUE", file=sys.stderr)
                return 2
            pv = st.set_param(a.args[0], float(a.args[1]), timeout=a.timeout)
            if pv is None:
                print("no PARAM_VALUE echo (timeout)", file=sys.stderr)
                return 1
            print(f"PARAM_VALUE {pv.param_id} = {pv.param_value:g}")
            return 0
        ack = st.command(a.name, a.args, timeout=a.timeout)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        st.stop()
    if ack is None:
        print("no COMMAND_ACK (timeout)", file=sys.stderr)
        return 1
    result = mav.enums["MAV_RESULT"][ack.result].name
    print(f"COMMAND_ACK command={ack.command} result={result} result_param2={ack.result_param2}")
    return 0 if ack.result == mav.MAV_RESULT_ACCEPTED else 1


def cmd_replay(a) -> int:
    from ground.replay import Replay

    rp = Replay(a.tlog).start()
    viewer = _viewer(a, rp, replay=rp)
    print(f"viewer: {viewer.url}  ({rp.t1 - rp.t0:.1f} s of log)", flush=True)
    try:
        end = time.monotonic() + a.duration if a.duration else None
        while end is None or time.monotonic() < end:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
        rp.stop()
    return 0


def cmd_keys(a) -> int:
    """Print the MAVProxy passphrase of each direction's signing key (docs/telemetry_ground.md)."""
    _check_outside_repo(a.key)
    key = signing.load_key(a.key)
    print("# MAVProxy: 'signing key PASSPHRASE' sets SHA-256(PASSPHRASE) as its key.")
    print("# downlink (monitor: MAVProxy verifies telemetry; its own packets are refused on board)")
    print(f"downlink {signing.derived_passphrase(key, signing.DOWNLINK)}")
    print("# uplink (commanding: whoever holds it can command the spacecraft)")
    print(f"uplink {signing.derived_passphrase(key, signing.UPLINK)}")
    return 0


def cmd_keygen(a) -> int:
    """Create a new random mission key: 64 hex characters, mode 0600, never overwritten.

    ``--owner USER`` (as root) hands the file to the service user, which must read it
    (deploy/README.md); the key file is refused inside a git work tree.
    """
    p = Path(a.key)
    _check_outside_repo(str(p))
    if p.exists() or p.is_symlink():
        raise signing.KeyFileError(f"{p}: exists; a mission key is never overwritten "
                                   "(remove it first if you mean to replace it)")
    owner = None
    if a.owner:
        import pwd

        try:
            pw = pwd.getpwnam(a.owner)
        except KeyError:
            raise signing.KeyFileError(f"--owner {a.owner}: no such user") from None
        owner = (pw.pw_uid, pw.pw_gid)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(os.urandom(32).hex() + "\n")
    os.chmod(p, 0o600)
    if owner is not None:
        os.chown(p, *owner)
    print(f"mission key written: {p} (mode 0600{', owner ' + a.owner if owner else ''})")
    return 0


def cmd_modes(a) -> int:
    """Print halfsat's HEARTBEAT custom-mode names; ``--install`` writes them for pymavlink."""
    from ground import modes

    for num, name in sorted(modes.CUSTOM_MODES.items()):
        print(f"{num} {name}")
    if a.install:
        try:
            print(f"installed: {modes.install()}")
        except (OSError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    return 0


def _bind_arg(p):
    p.add_argument("--bind", default="127.0.0.1",
                   help="viewer address (default loopback; anything else exposes commanding)")


def _key_arg(p, text="mission key file (64 hex chars, mode 0600)"):
    p.add_argument("--key", required=True, help=text)


def _timeout_arg(p):
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the ACK")


def _args_command(p):
    _common(p)
    _key_arg(p)
    _timeout_arg(p)
    p.add_argument("name", help="reset_filter | save_checkpoint | set_message_interval | "
                                "request_backlog | reboot | param")
    p.add_argument("args", nargs="*")


def _args_param(p):
    _common(p)
    _key_arg(p)
    _timeout_arg(p)
    p.add_argument("param_name", metavar="NAME", help="parameter name, e.g. TLM_HB_HZ")
    p.add_argument("value", metavar="VALUE", help="new value")


def cmd_param(a) -> int:
    """``param NAME VALUE`` is ``command param NAME VALUE``: one handler for both."""
    a.name, a.args = "param", [a.param_name, a.value]
    return cmd_command(a)


def _args_replay(p):
    p.add_argument("tlog")
    p.add_argument("--port", type=tcp_port, default=8765, help="viewer port")
    _bind_arg(p)
    p.add_argument("--duration", type=float, default=0.0, help=argparse.SUPPRESS)


def _args_keygen(p):
    _key_arg(p, "file to create (outside any git work tree)")
    p.add_argument("--owner", default=None,
                   help="give the file to this user (root only), e.g. halfsat")


def _args_modes(p):
    p.add_argument("--install", action="store_true",
                   help="write them into ~/.pymavlink/custom_mode_map.json (MAVProxy, "
                        "mavlogdump.py and mavutil then name the modes)")


class SubCommand(NamedTuple):
    """One sub-command: its one-line help (also the ``--help`` epilog), the function
    that adds its arguments to its parser, its handler (returns the exit status) and the
    exceptions reported as one ``error:`` line with exit status 2."""

    help: str
    arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    errors: tuple[type[BaseException], ...]


SUBCOMMANDS: dict[str, SubCommand] = {
    "command": SubCommand("send one signed command and wait for its COMMAND_ACK",
                          _args_command, cmd_command, (signing.KeyFileError, OSError)),
    "param": SubCommand("set one parameter (signed PARAM_SET) and print the echo",
                        _args_param, cmd_param, (signing.KeyFileError, OSError)),
    "replay": SubCommand("replay a .tlog in the viewer",
                         _args_replay, cmd_replay, (OSError, ValueError)),
    "keys": SubCommand("print the MAVProxy passphrases of the two link keys",
                       _key_arg, cmd_keys, (signing.KeyFileError,)),
    "keygen": SubCommand("create a new mission key file (mode 0600)",
                         _args_keygen, cmd_keygen, (signing.KeyFileError, OSError)),
    "modes": SubCommand("list the HEARTBEAT mode names; --install them for MAVProxy/mavutil",
                        _args_modes, cmd_modes, ()),
}
"""The ground station's sub-commands, the one table the dispatch and ``--help`` read."""


def _live_parser() -> OneLineParser:
    p = OneLineParser(
        prog="python -m ground", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="halfsat ground station: live telemetry and the web viewer",
        epilog="sub-commands (python -m ground SUB --help):\n" + "\n".join(
            f"  {k:8s} {row.help}" for k, row in SUBCOMMANDS.items()))
    _common(p)
    p.add_argument("--key", default=None, help="mission key file (needed to command)")
    p.add_argument("--tlog", default=None, help="write received packets to this .tlog")
    p.add_argument("--no-viewer", action="store_true", help="do not serve the web viewer")
    p.add_argument("--port", type=tcp_port, default=8765, help="viewer port")
    _bind_arg(p)
    p.add_argument("--duration", type=float, default=0.0, help=argparse.SUPPRESS)
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        name = argv[0]
        row = SUBCOMMANDS[name]
        p = OneLineParser(prog=f"python -m ground {name}", description=row.help)
        row.arguments(p)
        a = p.parse_args(argv[1:])
        try:
            return row.run(a)
        except row.errors as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    p = _live_parser()
    if argv and not argv[0].startswith("-"):  # live mode takes no positional argument
        p.error(f"unknown sub-command {argv[0]!r}; sub-commands: {', '.join(SUBCOMMANDS)}")
    a = p.parse_args(argv)
    try:
        return cmd_live(a)
    except (signing.KeyFileError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
