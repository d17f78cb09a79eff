"""The authenticated bus (issue #11 §3-4): credentials, TLS with client certificates, ACL.

Live tests run on loopback TLS, on ports from tests/ports.py (one per test). Every
"nothing arrives" check is ordered behind a marker from a legitimate station that must arrive,
and the ACL test has a negative control (the same attack with the ACL off gets through), so
none of them can pass by being too early or by testing nothing.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import ipaddress
import json
import math
import os
import queue
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from ports import free_port

from executor.bus.auth import (
    CA_CERT,
    MANIFEST,
    BusCredentialsError,
    BusSecurity,
    add_bus_security_arguments,
    bus_access_control,
    bus_security_from_args,
    certificate_path,
    create_bus_credentials,
    key_path,
)
from executor.bus.bus import Bus, BusError, key_expr, zenoh_config_dict
from executor.bus.messages import VehicleStatus
from executor.cli.options import InputError


def _status(vehicle: str, x: float, mode: str = "OFFBOARD") -> VehicleStatus:
    return VehicleStatus(vehicle, 1.0, (x, 0.0, 2.0), (0.0, 0.0, 0.0), mode, True,
                         landed="IN_AIR")


def _wait(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return bool(predicate())


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("ZENOH_CONFIG", None)
    return env


@pytest.fixture(scope="module")
def creds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("bus") / "creds"
    create_bus_credentials(d, ["station", "gs2"], ["watch"], days=2)
    return d


@pytest.fixture(scope="module")
def other_ca(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Credentials of another fleet (another CA), using the same names."""
    d = tmp_path_factory.mktemp("bus") / "other"
    create_bus_credentials(d, ["station"], ["watch"], days=2)
    return d


# --------------------------------------------------------------------------- credentials


def test_create_bus_credentials_writes_ca_certificates_and_private_keys(tmp_path: Path) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    d = tmp_path / "creds"
    paths = create_bus_credentials(d, ["gs1", "gs2"], ["watch", "dash"], days=30,
                                   hosts=["192.168.1.10", "ground.local"])
    names = {p.name for p in paths}
    assert names == {CA_CERT, MANIFEST, "gs1.pem", "gs1.key", "gs2.pem", "gs2.key",
                     "watch.pem", "watch.key", "dash.pem", "dash.key"}
    assert all(p.parent == d and p.is_file() for p in paths)
    for name in ("gs1", "gs2", "watch", "dash"):
        assert stat.S_IMODE(key_path(d, name).stat().st_mode) == 0o600
    assert "PRIVATE" not in (d / CA_CERT).read_text()  # the CA key is not kept
    assert not any("ca" in p.name and p.suffix == ".key" for p in paths)

    ca = x509.load_pem_x509_certificate((d / CA_CERT).read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    now = dt.datetime.now(dt.UTC)
    for name in ("gs1", "watch"):
        cert = x509.load_pem_x509_certificate(certificate_path(d, name).read_bytes())
        cert.verify_directly_issued_by(ca)  # raises if not signed by the CA
        cn = cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value
        assert cn == name
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert set(san.get_values_for_type(x509.DNSName)) >= {"localhost", name,
                                                              "ground.local"}
        assert set(san.get_values_for_type(x509.IPAddress)) >= {
            ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1"),
            ipaddress.ip_address("192.168.1.10")}
        days = (cert.not_valid_after_utc - now).total_seconds() / 86400
        assert 29.9 < days <= 30.0  # short, as asked
        assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
    manifest = json.loads((d / MANIFEST).read_text())
    assert manifest["stations"] == ["gs1", "gs2"] and manifest["clients"] == ["watch", "dash"]


def test_create_bus_credentials_refuses_to_overwrite_and_bad_names(tmp_path: Path) -> None:
    d = tmp_path / "creds"
    create_bus_credentials(d)  # the K4 defaults: station + watch
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    with pytest.raises(ValueError, match="exists: refusing to overwrite") as err:
        create_bus_credentials(d)
    assert "\n" not in str(err.value)
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before
    # one clashing file: nothing else is written either
    d2 = tmp_path / "partial"
    d2.mkdir()
    (d2 / "watch.key").write_text("mine")
    with pytest.raises(ValueError, match="watch.key"):
        create_bus_credentials(d2)
    assert [p.name for p in d2.iterdir()] == ["watch.key"]
    for stations, clients, days in ((["a/b"], [], 1), (["x", "x"], [], 1), ([], ["w"], 1),
                                    (["ca"], [], 1), (["s"], [], 0), (["s"], [], 100000)):
        with pytest.raises(ValueError):
            create_bus_credentials(tmp_path / "bad", stations, clients, days=days)
    assert not (tmp_path / "bad").exists()


def test_load_credentials_and_errors_name_the_file(creds: Path, tmp_path: Path) -> None:
    sec = BusSecurity.from_directory(creds, "station")
    assert sec.is_station and sec.stations == ("station", "gs2") and sec.clients == ("watch",)
    assert not BusSecurity.from_directory(creds, "watch").is_station
    with pytest.raises(BusCredentialsError, match="no credentials for 'nobody'"):
        BusSecurity.from_directory(creds, "nobody")
    with pytest.raises(BusCredentialsError, match="not a directory"):
        BusSecurity.from_directory(tmp_path / "missing", "station")
    # a private key readable by others is refused
    d = tmp_path / "loose"
    create_bus_credentials(d, days=1)
    key_path(d, "station").chmod(0o644)
    with pytest.raises(BusCredentialsError, match=r"readable by others.*station\.key"):
        BusSecurity.from_directory(d, "station")
    # a certificate of another CA under the right name is refused
    d3 = tmp_path / "mixed"
    create_bus_credentials(d3, days=1)
    other = tmp_path / "other"
    create_bus_credentials(other, days=1)
    certificate_path(d3, "watch").write_bytes(certificate_path(other, "watch").read_bytes())
    with pytest.raises(BusCredentialsError, match="not issued by the CA"):
        BusSecurity.from_directory(d3, "watch")

    # command-line options: bad input is one line naming the option (exit 2 in commands)
    import argparse

    parser = argparse.ArgumentParser()
    add_bus_security_arguments(parser)
    assert bus_security_from_args(parser.parse_args([])) is None
    got = bus_security_from_args(parser.parse_args(["--bus-credentials", str(creds)]))
    assert got is not None and got.name == "station"
    got = bus_security_from_args(parser.parse_args(["--bus-credentials", str(creds),
                                                    "--bus-name", "watch"]))
    assert got is not None and got.name == "watch"
    for argv, needle in ((["--bus-name", "watch"], "needs --bus-credentials"),
                         (["--bus-credentials", str(tmp_path / "nope")], "--bus-credentials")):
        with pytest.raises(InputError, match=needle) as err:
            bus_security_from_args(parser.parse_args(argv))
        assert "\n" not in str(err.value)


def test_secure_config_is_tls_only_with_mtls_and_default_deny(creds: Path) -> None:
    sec = BusSecurity.from_directory(creds, "station")
    cfg = zenoh_config_dict("peer", ["tls/127.0.0.1:0"], [], security=sec)
    link = cfg["transport"]["link"]
    assert link["protocols"] == ["tls"]
    assert link["tls"]["enable_mtls"] is True
    assert link["tls"]["root_ca_certificate"] == str(sec.ca)
    assert cfg["scouting"]["multicast"]["enabled"] is False
    acl = cfg["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"
    publish = next(p for p in acl["policies"] if p["rules"] == ["publish"])
    subject = next(s for s in acl["subjects"] if s["id"] == publish["subjects"][0])
    assert subject["cert_common_names"] == ["station", "gs2"]  # clients may not publish
    with pytest.raises(ValueError, match="tls/"):
        zenoh_config_dict("peer", ["tcp/127.0.0.1:0"], [], security=sec)
    with pytest.raises(ValueError, match="tls/"):
        Bus.open("m", connect=[f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"],
                 mode="client", security=sec)
    assert bus_access_control(["s"], ["w"], enabled=False)["enabled"] is False
    # zenoh accepts the whole configuration
    import zenoh

    zenoh.Config.from_json5(json.dumps(cfg))


# --------------------------------------------------------------------------- live TLS bus


class _Inbox:
    """Statuses received by a subscription, and a way to wait for a marker."""

    def __init__(self) -> None:
        self.items: list[VehicleStatus] = []
        self.lock = threading.Lock()

    def __call__(self, status: VehicleStatus) -> None:
        with self.lock:
            self.items.append(status)

    def modes(self) -> list[str]:
        with self.lock:
            return [s.mode for s in self.items]

    def has(self, mode: str) -> bool:
        return mode in self.modes()


def _forged(mission: str, x: float) -> bytes:
    """A status saying d1 is disarmed and ``x`` m off, as a forger would put it."""
    s = VehicleStatus("d1", 1.0, (x, 0.0, 2.0), (0, 0, 0), "FORGED", False, mission=mission,
                      station="gs2", session="copied")
    return s.to_json().encode()


def _mark(station: Bus, inboxes: list[_Inbox], mode: str) -> None:
    """Publish a station's ``mode`` status until every inbox has it (subscriptions may still
    be propagating)."""
    def seen() -> bool:
        station.publish_status(_status("d1", 0.0, mode))
        return all(box.has(mode) for box in inboxes)

    assert _wait(seen, 30.0), [box.modes() for box in inboxes]


def _forge_then_mark(forger: Bus | None, station: Bus, inboxes: list[_Inbox],
                     forge: callable) -> None:
    """Forge 20 statuses, then a station's MARK until every inbox has it; 5 more forgeries,
    then MARK2 likewise. A forgery that got through would be in the inboxes by then."""
    for i in range(20):
        forge(i)
    _mark(station, inboxes, "MARK")
    for i in range(5):
        forge(100 + i)
    _mark(station, inboxes, "MARK2")


@pytest.mark.timeout(120)
def test_tls_router_stations_publish_clients_only_subscribe(creds: Path) -> None:
    """Through a TLS router: a station's statuses reach a client; a client certificate holder
    (allowed to join, not to publish) has its forged statuses dropped by the ACL."""
    ep = f"tls/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    sec = {n: BusSecurity.from_directory(creds, n) for n in ("station", "gs2", "watch")}
    with Bus.open("acl", listen=[ep], mode="router", security=sec["station"]) as router, \
            Bus.open("acl", connect=[ep], mode="client", security=sec["gs2"]) as station, \
            Bus.open("acl", connect=[ep], mode="client", security=sec["watch"]) as watcher, \
            Bus.open("acl", connect=[ep], mode="client", security=sec["watch"]) as forger:
        assert router.secure and station.station == "gs2" and watcher.station == "watch"
        at_watch, at_station = _Inbox(), _Inbox()
        watcher.subscribe_status(at_watch)
        station.subscribe_status(at_station)
        assert station.wait_for_subscribers(["d1"], timeout=20.0)

        with pytest.raises(BusError, match="only stations"):  # our own code refuses at once
            forger.publish_status(_status("d1", 5.0, "FORGED"))

        # a forger with the watch certificate and its own code; it does see the subscribers
        # (so its puts are really sent), as in the ACL-off control below
        raw = forger.session.declare_publisher(key_expr("acl", "d1", "status"))
        assert _wait(lambda: raw.matching_status.matching, 20.0)

        def forge(i: int) -> None:
            raw.put(_forged("acl", 5.0 + i))

        _forge_then_mark(forger, station, [at_watch], forge)
        assert "FORGED" not in at_watch.modes() and "FORGED" not in at_station.modes()
        got = next(s for s in at_watch.items if s.mode == "MARK")
        assert (got.station, got.session) == ("gs2", station.session_id)
        # the forger did join (its certificate is genuine): it is just not allowed to publish
        assert forger.info()["routers"] == [router.zid]


@pytest.mark.timeout(120)
def test_acl_is_what_stops_a_client_certificate_from_publishing(creds: Path) -> None:
    """Negative control of the test above: the same attack with the ACL off gets through."""
    ep = f"tls/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    open_acl = {n: dataclasses.replace(BusSecurity.from_directory(creds, n), acl=False)
                for n in ("station", "gs2", "watch")}
    with Bus.open("acl", listen=[ep], mode="router", security=open_acl["station"]), \
            Bus.open("acl", connect=[ep], mode="client", security=open_acl["gs2"]) as station, \
            Bus.open("acl", connect=[ep], mode="client", security=open_acl["watch"]) as w, \
            Bus.open("acl", connect=[ep], mode="client", security=open_acl["watch"]) as forger:
        inbox = _Inbox()
        w.subscribe_status(inbox)
        assert station.wait_for_subscribers(["d1"], timeout=20.0)
        raw = forger.session.declare_publisher(key_expr("acl", "d1", "status"))
        assert _wait(lambda: raw.matching_status.matching, 20.0)
        _mark(station, [inbox], "MARK")  # the route to the watcher is up
        raw.put(_forged("acl", 5.0))  # exactly as in the test above
        assert _wait(lambda: inbox.has("FORGED"), 20.0), inbox.modes()


@pytest.mark.timeout(120)
def test_secure_peer_rendezvous_drops_client_publications(creds: Path) -> None:
    """`executor fly` without --bus on the secure bus: a TLS peer rendezvous with the ACL."""
    rendezvous = f"tls/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    station = BusSecurity.from_directory(creds, "station")
    watch = BusSecurity.from_directory(creds, "watch")
    with Bus.open("peer", rendezvous=rendezvous, security=station) as fly, \
            Bus.open("peer", rendezvous=rendezvous,
                     security=BusSecurity.from_directory(creds, "gs2")) as second, \
            Bus.open("peer", connect=[rendezvous], mode="client", security=watch) as forger:
        assert fly.listen == [rendezvous] and second.connect == [rendezvous]
        at_fly, at_second = _Inbox(), _Inbox()
        fly.subscribe_status(at_fly)
        second.subscribe_status(at_second)
        assert second.wait_for_subscribers(["d1"], timeout=20.0)

        raw = forger.session.declare_publisher(key_expr("peer", "d1", "status"))
        assert _wait(lambda: raw.matching_status.matching, 20.0)

        def forge(i: int) -> None:
            raw.put(_forged("peer", 5.0 + i))

        _forge_then_mark(forger, second, [at_fly], forge)
        assert "FORGED" not in at_fly.modes()
        # a second station publishes fine and the first sees it (stations mesh)
        assert at_fly.has("MARK") and not at_second.has("FORGED")


@pytest.mark.timeout(120)
def test_client_without_certificate_cannot_join_or_publish(creds: Path, other_ca: Path) -> None:
    import zenoh

    port = free_port(socket.SOCK_STREAM)
    ep = f"tls/127.0.0.1:{port}"
    sec = BusSecurity.from_directory(creds, "station")
    base = {"scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "connect": {"endpoints": [ep]}}

    def config(**extra) -> zenoh.Config:
        return zenoh.Config.from_json5(json.dumps({**base, **extra}))

    with Bus.open("nocert", listen=[ep], mode="router", security=sec) as router, \
            Bus.open("nocert", connect=[ep], mode="client",
                     security=BusSecurity.from_directory(creds, "gs2")) as station:
        inbox = _Inbox()
        router.subscribe_status(inbox)
        assert station.wait_for_subscribers(["d1"], timeout=20.0)
        # a client that trusts our CA but has no certificate: the TLS handshake fails
        with pytest.raises(zenoh.ZError):
            zenoh.open(config(mode="client", transport={"link": {"tls": {
                "root_ca_certificate": str(sec.ca)}}}))
        # plain TCP to the TLS port
        with pytest.raises(zenoh.ZError):
            zenoh.open(config(mode="client", connect={"endpoints": [
                f"tcp/127.0.0.1:{port}"]}))
        # a certificate of another fleet's CA (same names): refused as well
        other = BusSecurity.from_directory(other_ca, "station")
        with pytest.raises(BusError):
            Bus.open("nocert", connect=[ep], mode="client", security=other)
        # a *peer* without a certificate opens (peers retry in the background) but never
        # joins: what it publishes goes nowhere
        lurker = zenoh.open(config(mode="peer", listen={"endpoints": []},
                                   transport={"link": {"tls": {
                                       "root_ca_certificate": str(sec.ca)}}}))
        try:
            key = key_expr("nocert", "d1", "status")
            forged = VehicleStatus("d1", 1.0, (9.0, 0, 2), (0, 0, 0), "FORGED", False)
            forged.mission = "nocert"
            for _ in range(10):
                lurker.put(key, forged.to_json())
            _mark(station, [inbox], "MARK")
            for _ in range(10):
                lurker.put(key, forged.to_json())
            _mark(station, [inbox], "MARK2")
            assert "FORGED" not in inbox.modes()
            assert str(lurker.zid()) not in {str(z) for z in router.session.info.peers_zid()}
            assert list(lurker.info.routers_zid()) == []
        finally:
            lurker.close()


# --------------------------------------------------------------------------- commands


def _lines(stream) -> queue.Queue[str]:
    q: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in stream:
            q.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return q


def test_secure_cli_bad_input_exits_2(creds: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    from executor.cli.main import main

    cases = [
        (["bus", "--bus-credentials", str(tmp_path / "none")], "--bus-credentials"),
        (["bus", "--bus-credentials", str(creds), "--bus-name", "watch"], "station"),
        (["bus", "--bus-credentials", str(creds), "--listen",
          f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"], "tls/"),
        (["watch", "--bus-name", "watch", "--once"], "--bus-credentials"),
        (["watch", "--bus-credentials", str(creds), "--bus", "tcp/127.0.0.1:1", "--once"],
         "tls/"),
        (["watch", "--session", "a/b", "--once"], "--session"),
    ]
    for argv, needle in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], (argv, err)


@pytest.mark.timeout(120)
def test_executor_bus_and_watch_with_credentials(creds: Path) -> None:
    """`executor bus --bus-credentials` routes; `executor watch --bus-credentials` (the
    `watch` certificate) sees a station's fleet with station/session; without credentials
    watch cannot join."""
    ep = f"tls/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    proc = subprocess.Popen([sys.executable, "-m", "executor", "bus", "--listen", ep,
                             "--bus-credentials", str(creds)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=_env())
    lines = _lines(proc.stdout)
    stop = threading.Event()
    try:
        first = lines.get(timeout=30)
        assert f"listening on {ep}" in first and "TLS" in first, first
        station = Bus.open("cli", connect=[ep], mode="client",
                           security=BusSecurity.from_directory(creds, "gs2"),
                           session_id="flight42")

        def publish() -> None:
            i = 0
            while not stop.is_set():
                for v in ("d1", "d2"):
                    station.publish_status(_status(v, 0.1 * i))
                i += 1
                stop.wait(0.1)

        threading.Thread(target=publish, daemon=True).start()
        try:
            watch = subprocess.run(
                [sys.executable, "-m", "executor", "watch", "--bus", ep, "--bus-credentials",
                 str(creds), "--mission", "cli", "--once", "--json", "--duration", "2"],
                capture_output=True, text=True, timeout=60, env=_env())
            assert watch.returncode == 0, watch.stderr
            rows = [json.loads(line) for line in watch.stdout.splitlines()]
            statuses = [r for r in rows if r["schema"] == "stlfleet.status/1"]
            assert {r["vehicle"] for r in statuses} == {"d1", "d2"}
            assert {(r["station"], r["session"]) for r in statuses} == {("gs2", "flight42")}
            table = subprocess.run(
                [sys.executable, "-m", "executor", "watch", "--bus", ep, "--bus-credentials",
                 str(creds), "--once", "--duration", "2", "--session", "flight42"],
                capture_output=True, text=True, timeout=60, env=_env())
            assert table.returncode == 0, table.stderr
            assert "gs2/flight42" in table.stdout and "station/session" in table.stdout
            # no credentials: the client cannot finish the TLS handshake, sees nothing
            plain = subprocess.run(
                [sys.executable, "-m", "executor", "watch", "--bus", ep, "--once",
                 "--duration", "1"], capture_output=True, text=True, timeout=60, env=_env())
            assert plain.returncode == 1 and not plain.stdout.strip()
        finally:
            stop.set()
            time.sleep(0.15)
            station.close()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            assert proc.wait(15) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)


def test_contradiction_math_is_finite() -> None:
    # guard for the helper used by the monitor: NaN positions never count as contradictions
    from executor.bus.bus import status_contradicts

    s = _status("d1", math.nan)
    assert status_contradicts(s, type("S", (), {"position": (0.0, 0.0, 2.0)})()) is None
