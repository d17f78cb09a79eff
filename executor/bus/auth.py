"""Credentials and access control of the authenticated status bus (issue #11 §3, contract K4).

The bus can run on Zenoh's TLS transport with *mutual* authentication: every node presents a
certificate signed by the fleet's own CA, and a node without one cannot even finish the TLS
handshake. On top of that every stlfleet node enforces Zenoh's access-control list, keyed on the
certificate's common name (CN):

- **stations** (ground stations, the ``executor bus`` router) may publish (``put``) and
  subscribe on ``stlfleet/**``;
- **clients** (``executor watch``, dashboards) may only subscribe;
- anything else is denied (``default_permission: deny``), including queries, queryables and
  liveliness, which the bus does not use.

Because the ACL filters *ingress* puts on every honest node, a forged status from a node that
holds only a client certificate is dropped by the first stlfleet node it reaches, whatever the
forger's own configuration says.

Zenoh 1.x configuration keys used (checked against the installed eclipse-zenoh 1.10 wheel with
``zenoh.Config().get_json("transport/link/tls")`` and its test-suite ``zenoh/tests/
authentication.rs``): ``transport/link/tls/{root_ca_certificate, listen_certificate,
listen_private_key, connect_certificate, connect_private_key, enable_mtls,
verify_name_on_connect}``, ``transport/link/protocols``, ``access_control/{enabled,
default_permission, rules, subjects (cert_common_names), policies}``.

:func:`create_bus_credentials` writes the CA and the certificates (``cryptography`` package):
ECDSA P-256 keys, PKCS#8 PEM, mode 0600; certificates valid for ``days`` with SANs
``localhost``, ``127.0.0.1`` and ``::1`` (plus any ``hosts``). The CA's private key is *not*
kept: it signs the set once and is discarded, so a copied credentials directory cannot mint new
identities. To add a name, create a new set and distribute it.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MANIFEST = "bus-credentials.json"
MANIFEST_FORMAT = "stlfleet.bus-credentials/1"
CA_CERT = "ca.pem"
KEY_EXPR_ALL = "stlfleet/**"
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_LOOPBACK_SANS = ("localhost", "127.0.0.1", "::1")
MAX_DAYS = 3650


class BusCredentialsError(ValueError):
    """Unusable bus credentials; ``str()`` is one line naming the file and the problem."""


def certificate_path(directory: Path, name: str) -> Path:
    """``<directory>/<name>.pem``: the certificate of ``name``."""
    return Path(directory) / f"{name}.pem"


def key_path(directory: Path, name: str) -> Path:
    """``<directory>/<name>.key``: the private key of ``name`` (mode 0600)."""
    return Path(directory) / f"{name}.key"


def _check_names(stations: Sequence[str], clients: Sequence[str]) -> None:
    if isinstance(stations, str) or isinstance(clients, str):
        raise ValueError("stations and clients must be sequences of names, not strings")
    if not stations:
        raise ValueError("bus credentials: at least one station is needed")
    seen: set[str] = set()
    for name in (*stations, *clients):
        if not isinstance(name, str) or not _NAME_RE.match(name) or name == "ca":
            raise ValueError(f"bus credentials: name {name!r}: use 1-64 letters, digits, '_' "
                             "or '-' (and not 'ca')")
        if name in seen:
            raise ValueError(f"bus credentials: name {name!r} given twice")
        seen.add(name)


def _san_entries(hosts: Sequence[str], name: str) -> list[Any]:
    from cryptography import x509

    out: list[Any] = []
    seen: set[str] = set()
    for host in (*_LOOPBACK_SANS, name, *hosts):
        if host in seen:
            continue
        seen.add(host)
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            if not re.match(r"^[A-Za-z0-9_.-]{1,253}$", host):
                raise ValueError(f"bus credentials: host {host!r} is neither an IP address "
                                 "nor a DNS name") from None
            out.append(x509.DNSName(host))
    return out


def _write_private(path: Path, data: bytes) -> None:
    """Create ``path`` with mode 0600 (O_EXCL: never overwrite) and write ``data``."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
    finally:
        os.close(fd)


def _write_public(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)


def create_bus_credentials(
    directory: Path,
    stations: Sequence[str] = ("station",),
    clients: Sequence[str] = ("watch",),
    *,
    days: int = 365,
    hosts: Sequence[str] = (),
) -> list[Path]:
    """Write a CA and one certificate/key per name into ``directory`` (contract K4).

    Files: ``ca.pem`` (the CA certificate every node trusts), ``<name>.pem`` and
    ``<name>.key`` (mode 0600) for every station and client, and ``bus-credentials.json`` (the
    roles, read by :meth:`BusSecurity.from_directory` to build the ACL). Certificates are valid
    for ``days`` from now, CN = the name, SANs ``localhost``/``127.0.0.1``/``::1``, the name and
    ``hosts``. Refuses (``ValueError``, one line) to overwrite any existing file; nothing is
    written then. Returns the written paths.

    One function: the CA key exists only inside it and is discarded when it returns.

    One function: the files are written in one sequence (CA, then each role) and the CA's
    key never leaves it."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    stations = list(stations)
    clients = list(clients)
    _check_names(stations, clients)
    if isinstance(days, bool) or not isinstance(days, int) or not 1 <= days <= MAX_DAYS:
        raise ValueError(f"bus credentials: days {days!r}: must be an integer 1-{MAX_DAYS}")
    directory = Path(directory)
    names = [*stations, *clients]
    planned = [directory / CA_CERT, directory / MANIFEST]
    for name in names:
        planned += [certificate_path(directory, name), key_path(directory, name)]
    for p in planned:
        if p.exists() or p.is_symlink():
            raise ValueError(f"bus credentials: {p} exists: refusing to overwrite")
    if directory.exists() and not directory.is_dir():
        raise ValueError(f"bus credentials: {directory} is not a directory")
    for name in names:  # validate SANs before writing anything
        _san_entries(hosts, name)
    directory.mkdir(parents=True, exist_ok=True, mode=0o700)

    now = dt.datetime.now(dt.UTC)
    not_before = now - dt.timedelta(minutes=5)  # tolerate small clock offsets between machines
    not_after = now + dt.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "stlfleet bus CA"),
                         x509.NameAttribute(NameOID.ORGANIZATION_NAME, "stlfleet")])
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name).issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before).not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                     key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, key_cert_sign=True, crl_sign=True,
                                     encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                       critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    pem = serialization.Encoding.PEM
    issued: dict[str, tuple[bytes, bytes]] = {}
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name),
                                     x509.NameAttribute(NameOID.ORGANIZATION_NAME, "stlfleet")]))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(not_before).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            # every node is a TLS server (it listens) and a TLS client (it connects)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(_san_entries(hosts, name)),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        issued[name] = (
            cert.public_bytes(pem),
            key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                              serialization.NoEncryption()),
        )
    manifest = {
        "format": MANIFEST_FORMAT,
        "ca": CA_CERT,
        "stations": stations,
        "clients": clients,
        "not_after": not_after.isoformat(timespec="seconds"),
    }
    written: list[Path] = []
    try:
        _write_public(directory / CA_CERT, ca_cert.public_bytes(pem))
        written.append(directory / CA_CERT)
        for name in names:
            cert_pem, key_pem = issued[name]
            _write_private(key_path(directory, name), key_pem)
            written.append(key_path(directory, name))
            _write_public(certificate_path(directory, name), cert_pem)
            written.append(certificate_path(directory, name))
        _write_public(directory / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode())
        written.append(directory / MANIFEST)
    except FileExistsError as exc:  # a race with another writer: leave nothing half-written
        for p in written:
            p.unlink(missing_ok=True)
        raise ValueError(f"bus credentials: {exc.filename} exists: refusing to overwrite") \
            from None
    except BaseException:
        for p in written:
            p.unlink(missing_ok=True)
        raise
    return written


# --------------------------------------------------------------------------- using them


@dataclass(frozen=True)
class BusSecurity:
    """How one node joins the authenticated bus: its identity and the fleet's roles.

    ``ca`` is the CA certificate, ``certificate``/``private_key`` this node's (CN = ``name``),
    ``stations`` the CNs allowed to publish, ``clients`` the CNs allowed to subscribe only.
    With ``acl`` (the default) this node enforces the access-control list on every message it
    receives or forwards.
    """

    name: str
    ca: Path
    certificate: Path
    private_key: Path
    stations: tuple[str, ...]
    clients: tuple[str, ...] = ()
    acl: bool = True
    directory: Path | None = field(default=None, compare=False)

    @property
    def is_station(self) -> bool:
        """Whether this node may publish."""
        return self.name in self.stations

    @classmethod
    def from_directory(cls, directory: str | os.PathLike[str], name: str) -> BusSecurity:
        """Load the credentials written by :func:`create_bus_credentials` for ``name``.

        Raises :class:`BusCredentialsError` (one line naming the file) when the directory,
        manifest, CA, certificate or key is missing, unreadable, of the wrong kind, or when
        ``name`` is not one of the manifest's stations or clients, or the key is readable by
        others.
        """
        d = Path(directory)
        if not d.is_dir():
            raise BusCredentialsError(f"{d}: not a directory of bus credentials "
                                      "(create one with `executor keys bus DIR`)")
        manifest_path = d / MANIFEST
        try:
            text = manifest_path.read_text(encoding="utf-8")
            if len(text) > 1_000_000:
                raise BusCredentialsError(f"{manifest_path}: too large")
            data = json.loads(text)
        except FileNotFoundError:
            raise BusCredentialsError(f"{manifest_path}: missing (not a directory written by "
                                      "`executor keys bus`)") from None
        except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
            if isinstance(exc, BusCredentialsError):
                raise
            raise BusCredentialsError(f"{manifest_path}: unreadable ({exc})") from None
        if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
            raise BusCredentialsError(f"{manifest_path}: field 'format': expected "
                                      f"{MANIFEST_FORMAT!r}")
        roles: dict[str, list[str]] = {}
        for role in ("stations", "clients"):
            value = data.get(role, [])
            if not isinstance(value, list) or not all(
                    isinstance(n, str) and _NAME_RE.match(n) for n in value):
                raise BusCredentialsError(f"{manifest_path}: field {role!r}: expected a list "
                                          "of names")
            roles[role] = value
        if not roles["stations"]:
            raise BusCredentialsError(f"{manifest_path}: field 'stations': empty")
        if not isinstance(name, str) or name not in (*roles["stations"], *roles["clients"]):
            raise BusCredentialsError(
                f"{manifest_path}: no credentials for {name!r} (stations "
                f"{', '.join(roles['stations'])}; clients {', '.join(roles['clients']) or '-'})")
        ca_name = data.get("ca", CA_CERT)
        if not isinstance(ca_name, str) or "/" in ca_name or ca_name.startswith("."):
            raise BusCredentialsError(f"{manifest_path}: field 'ca': expected a file name")
        security = cls(
            name=name,
            ca=(d / ca_name).resolve(),
            certificate=certificate_path(d, name).resolve(),
            private_key=key_path(d, name).resolve(),
            stations=tuple(roles["stations"]),
            clients=tuple(roles["clients"]),
            directory=d,
        )
        security.check()
        return security

    def check(self) -> None:
        """Check the files exist, are PEM of the right kind and the key is private (0600)."""
        from cryptography import x509
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives import serialization

        def read(path: Path, what: str) -> bytes:
            try:
                if not path.is_file():
                    raise BusCredentialsError(f"{path}: {what} missing or not a regular file")
                if path.stat().st_size > 1_000_000:
                    raise BusCredentialsError(f"{path}: {what} too large")
                return path.read_bytes()
            except OSError as exc:
                raise BusCredentialsError(f"{path}: {what} unreadable ({exc.strerror})") \
                    from None

        ca = read(self.ca, "CA certificate")
        cert = read(self.certificate, "certificate")
        if os.name == "posix" and self.private_key.is_file() and \
                self.private_key.stat().st_mode & 0o077:
            raise BusCredentialsError(f"{self.private_key}: private key is readable by others "
                                      f"(chmod 600 {self.private_key})")
        key = read(self.private_key, "private key")
        try:
            ca_cert = x509.load_pem_x509_certificate(ca)
        except ValueError:
            raise BusCredentialsError(f"{self.ca}: not a PEM certificate") from None
        try:
            own = x509.load_pem_x509_certificate(cert)
        except ValueError:
            raise BusCredentialsError(f"{self.certificate}: not a PEM certificate") from None
        try:
            private = serialization.load_pem_private_key(key, password=None)
        except (ValueError, TypeError):
            raise BusCredentialsError(f"{self.private_key}: not an unencrypted PEM private "
                                      "key") from None
        cn = own.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)
        if not cn or cn[0].value != self.name:
            raise BusCredentialsError(f"{self.certificate}: common name is not {self.name!r}")
        try:
            own.verify_directly_issued_by(ca_cert)  # issuer name and signature
        except (ValueError, TypeError, InvalidSignature):
            raise BusCredentialsError(f"{self.certificate}: not issued by the CA in "
                                      f"{self.ca}") from None
        pub = private.public_key().public_bytes(serialization.Encoding.DER,
                                                serialization.PublicFormat.SubjectPublicKeyInfo)
        if pub != own.public_key().public_bytes(serialization.Encoding.DER,
                                                serialization.PublicFormat.SubjectPublicKeyInfo):
            raise BusCredentialsError(f"{self.private_key}: does not match {self.certificate}")
        now = dt.datetime.now(dt.UTC)
        for path, c in ((self.ca, ca_cert), (self.certificate, own)):
            if c.not_valid_after_utc < now:
                raise BusCredentialsError(f"{path}: expired on "
                                          f"{c.not_valid_after_utc:%Y-%m-%d}")
            if c.not_valid_before_utc > now:
                raise BusCredentialsError(f"{path}: not valid before "
                                          f"{c.not_valid_before_utc:%Y-%m-%d %H:%M} UTC")

    def tls_config(self) -> dict[str, Any]:
        """``transport/link`` part of the Zenoh config: TLS only, mutual authentication.

        ``verify_name_on_connect`` is off: every certificate carries the loopback SANs, so a
        host-name check proves nothing; the identity that matters is the certificate's CN,
        which the CA vouches for and the ACL checks on every node.
        """
        return {
            "protocols": ["tls"],
            "tls": {
                "root_ca_certificate": str(self.ca),
                "listen_certificate": str(self.certificate),
                "listen_private_key": str(self.private_key),
                "connect_certificate": str(self.certificate),
                "connect_private_key": str(self.private_key),
                "enable_mtls": True,
                "verify_name_on_connect": False,
            },
        }

    def access_control(self) -> dict[str, Any]:
        """The ``access_control`` section: see :func:`bus_access_control`."""
        return bus_access_control(self.stations, self.clients, enabled=self.acl)


def bus_access_control(stations: Sequence[str], clients: Sequence[str] = (), *,
                       enabled: bool = True, key_exprs: Sequence[str] = (KEY_EXPR_ALL,)
                       ) -> dict[str, Any]:
    """Zenoh ``access_control`` config: stations publish and subscribe, clients subscribe.

    Deny by default. ``put``/``delete`` are accepted (ingress) only from station CNs;
    ``declare_subscriber`` from stations and clients; this node forwards (egress) puts and
    subscriber declarations to both. Queries, queryables and liveliness are denied.
    """
    everyone = [*stations, *clients]
    keys = list(key_exprs)
    return {
        "enabled": bool(enabled),
        "default_permission": "deny",
        "rules": [
            {"id": "publish", "permission": "allow", "flows": ["ingress"],
             "messages": ["put", "delete"], "key_exprs": keys},
            {"id": "deliver", "permission": "allow", "flows": ["egress"],
             "messages": ["put", "delete"], "key_exprs": keys},
            {"id": "subscribe", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": ["declare_subscriber"], "key_exprs": keys},
        ],
        "subjects": [
            {"id": "stations", "cert_common_names": list(stations)},
            {"id": "known", "cert_common_names": everyone},
        ],
        "policies": [
            {"rules": ["publish"], "subjects": ["stations"]},
            {"rules": ["deliver", "subscribe"], "subjects": ["known"]},
        ],
    }


# --------------------------------------------------------------------------- command line


def add_bus_security_arguments(parser: argparse.ArgumentParser | Any,
                               default_name: str = "station") -> None:
    """``--bus-credentials DIR`` and ``--bus-name NAME`` (the certificate this node uses).

    Without ``--bus-credentials`` the bus is the unauthenticated loopback default.
    """
    parser.add_argument(
        "--bus-credentials", metavar="DIR", default=None,
        help="join the authenticated bus (TLS with client certificates and access control) "
             "with the credentials in DIR (made by `executor keys bus DIR`); default: the "
             "unauthenticated loopback bus")
    parser.add_argument(
        "--bus-name", metavar="NAME", default=None,
        help=f"which certificate of --bus-credentials to use (default {default_name!r})")


def bus_security_from_args(args: argparse.Namespace,
                           default_name: str = "station") -> BusSecurity | None:
    """The :class:`BusSecurity` the flags ask for, ``None`` for the plain loopback bus.

    Raises :class:`executor.errors.InputError` (one line naming the option and file).
    """
    from executor.errors import InputError

    directory = getattr(args, "bus_credentials", None)
    name = getattr(args, "bus_name", None)
    if directory is None:
        if name is not None:
            raise InputError("--bus-name: needs --bus-credentials DIR")
        return None
    try:
        return BusSecurity.from_directory(directory, name or default_name)
    except BusCredentialsError as exc:
        raise InputError(f"--bus-credentials: {exc}") from None
