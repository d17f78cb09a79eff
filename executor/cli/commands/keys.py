"""``executor keys``: MAVLink signing keys and bus credentials.

* ``executor keys new FILE`` — a fresh 32-byte MAVLink 2 signing secret (K1: 64 hex characters,
  mode 0600); refuses to overwrite; prints the key's fingerprint.
* ``executor keys fingerprint FILE`` — the fingerprint of an existing key file.
* ``executor keys provision --connect URL --key FILE`` — send the key to a vehicle with
  ``SETUP_SIGNING`` (over a link you trust: USB, or a cable; as PX4 and ArduPilot are
  provisioned), then check that the vehicle now signs with it. The vehicle must be disarmed
  and must not hold another key (changing one needs a message signed with the old key).
  A PX4 that stays unsigned after the key is told apart ("this autopilot has no MAVLink
  signing support": PX4 before v1.18 has no SETUP_SIGNING handler).
* ``executor keys clear --connect URL --key FILE`` — remove signing from a vehicle that signs
  with the key in FILE: ``SETUP_SIGNING`` with an all-zero key and timestamp, signed with that
  key (ArduPilot, PX4 v1.18+), then check that the vehicle's messages come unsigned.
* ``executor keys bus DIR`` — a CA and per-name certificates for the Zenoh bus
  (:func:`executor.bus.auth.create_bus_credentials`); prints the files written.

Exit codes: 0 done (the vehicle signs / no longer signs), 1 the vehicle refused, did not start
(or stop) signing, or cannot sign, 2 bad input (a key file, URL or folder that cannot be used),
one line on stderr.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from executor.cli.options import int_in

NAME = "keys"
HELP = ("MAVLink signing keys (new, fingerprint, provision or clear a vehicle) and bus "
        "credentials")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="keys_command", metavar="ACTION")
    p = sub.add_parser("new", help="write a fresh signing key (mode 0600) and print its "
                                   "fingerprint", description="Write a fresh MAVLink 2 signing "
                                   "key; never overwrites an existing file.")
    p.add_argument("file", metavar="FILE", help="key file to create")
    p = sub.add_parser("fingerprint", help="print a key file's fingerprint")
    p.add_argument("file", metavar="FILE", help="key file")
    p = sub.add_parser("provision", help="send a key to a vehicle (SETUP_SIGNING) and check "
                                         "that it signs",
                       description="Send the key to the vehicle at URL with SETUP_SIGNING, over "
                                   "a link you trust (USB or a cable), then check that the "
                                   "vehicle signs with it. Exit 0 when it does, 1 when not.")
    p.add_argument("--connect", required=True, metavar="URL",
                   help="the vehicle, e.g. udpin://127.0.0.1:14540 or serial:///dev/ttyACM0")
    p.add_argument("--key", required=True, metavar="FILE", help="the key file to provision")
    p.add_argument("--sysid", type=int_in(1, 254), default=None, metavar="N",
                   help="the vehicle's system id (default: the first vehicle heard)")
    p.add_argument("--timeout", type=_seconds, default=10.0, metavar="S",
                   help="seconds to wait for the heartbeat and for signed messages "
                        "(default 10)")
    p = sub.add_parser("clear", help="remove signing from a vehicle (zero-key SETUP_SIGNING "
                                     "signed with its key) and check that it is unsigned",
                       description="Remove signing from the vehicle at URL, which signs with "
                                   "the key in FILE: a SETUP_SIGNING with an all-zero key, "
                                   "signed with that key, then a check that its messages come "
                                   "unsigned. Exit 0 when they do, 1 when not.")
    p.add_argument("--connect", required=True, metavar="URL",
                   help="the vehicle, e.g. udpin://127.0.0.1:14540 or serial:///dev/ttyACM0")
    p.add_argument("--key", required=True, metavar="FILE",
                   help="the key file the vehicle signs with now")
    p.add_argument("--sysid", type=int_in(1, 254), default=None, metavar="N",
                   help="the vehicle's system id (default: the first vehicle heard)")
    p.add_argument("--timeout", type=_seconds, default=10.0, metavar="S",
                   help="seconds to wait for the heartbeat and for unsigned messages "
                        "(default 10)")
    p = sub.add_parser("bus", help="create a CA and certificates for the Zenoh bus",
                       description="Create a CA and per-name certificates and keys for the "
                                   "authenticated Zenoh bus in DIR (never overwrites).")
    p.add_argument("directory", metavar="DIR", help="folder for the CA, certificates and keys")
    p.add_argument("--station", action="append", default=None, metavar="NAME",
                   help="ground-station certificate name, repeatable (default: station)")
    p.add_argument("--client", action="append", default=None, metavar="NAME",
                   help="client (watch) certificate name, repeatable (default: watch)")
    p.add_argument("--days", type=int_in(1, 36500), default=365, metavar="N",
                   help="validity of the certificates in days (default 365)")
    p.add_argument("--host", action="append", default=[], metavar="HOST",
                   help="extra host name or IP address for the certificates' SANs (a router "
                        "on another machine), repeatable; loopback is always included")


def _seconds(text: str) -> float:
    from executor.cli.options import float_in

    return float_in(0.0, 3600.0, lo_open=True)(text)


def _error(text: str) -> int:
    from executor.cli.options import EXIT_BAD_INPUT

    print(f"executor keys: {text}", file=sys.stderr)
    return EXIT_BAD_INPUT


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from executor.cli.options import EXIT_BAD_INPUT, EXIT_OK

    console = Console(highlight=False, soft_wrap=True)  # paths and fingerprints on one line each
    action = getattr(args, "keys_command", None)
    if action is None:
        return _error("give an action: new, fingerprint, provision, clear or bus")
    if action == "new":
        from vehicles.signing import KeyFileError, fingerprint, write_key

        try:
            secret = write_key(args.file)
        except KeyFileError as exc:
            return _error(str(exc))
        console.print(f"wrote {args.file} (mode 0600), fingerprint {fingerprint(secret)}")
        return EXIT_OK
    if action == "fingerprint":
        from vehicles.signing import KeyFileError, fingerprint, read_key

        try:
            secret = read_key(args.file)
        except KeyFileError as exc:
            return _error(str(exc))
        console.print(fingerprint(secret))
        return EXIT_OK
    if action in ("provision", "clear"):
        return _vehicle_action(action, args, console)
    if action == "bus":
        from pathlib import Path

        from executor.cli.options import InputError, output_dir

        try:
            directory = output_dir(args.directory, "bus credentials folder")
        except InputError as exc:
            return _error(str(exc))
        try:
            from executor.bus.auth import create_bus_credentials
        except ImportError as exc:
            return _error(f"bus credentials are not available ({exc})")
        directory = Path(directory)
        directory.mkdir(parents=False, exist_ok=True)
        try:
            paths = create_bus_credentials(directory, stations=tuple(args.station or
                                                                     ("station",)),
                                           clients=tuple(args.client or ("watch",)),
                                           days=args.days, hosts=tuple(args.host))
        except ValueError as exc:
            return _error(str(exc))
        for path in paths:
            console.print(str(path))
        return EXIT_OK
    return EXIT_BAD_INPUT


def _vehicle_action(action: str, args: argparse.Namespace, console: Any) -> int:
    """``provision`` / ``clear``: one vehicle, one key; exit 0 / 1 / 2 (see the module)."""
    from executor.cli.options import EXIT_FAILED, EXIT_OK
    from vehicles.link import LinkError, parse_url
    from vehicles.provision import clear_signing, provision
    from vehicles.signing import KeyFileError, fingerprint, read_key

    try:
        parse_url(args.connect)
    except LinkError as exc:
        return _error(f"--connect: {exc}")
    try:
        secret = read_key(args.key)
    except KeyFileError as exc:
        return _error(str(exc))
    run_one = provision if action == "provision" else clear_signing
    what = "provisioning" if action == "provision" else "clearing"
    try:
        with console.status(f"{what} key {fingerprint(secret)}") as status:
            result = run_one(args.connect, secret, dialect="ardupilotmega",
                             timeout=args.timeout, sysid=args.sysid,
                             progress=lambda text: status.update(text))
    except LinkError as exc:
        return _error(f"--connect: {exc}")
    if result.ok:
        console.print(f"[green]✓[/] {result.message}")
        return EXIT_OK
    console.print(f"[red]✗[/] {result.message}")
    return EXIT_FAILED
