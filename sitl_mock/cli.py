"""Command-line options of one mock vehicle (``python -m sitl_mock``) and their parsing."""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from sitl_mock.faults import FaultError, FaultSchedule, events_from_cli
from sitl_mock.geo import MapProjection
from sitl_mock.lockstep import LockstepError

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)
DEFAULT_BASE_PORT = 14540
HOME_SPACING_M = 5.0  # default homes of instances are this far apart, eastwards
MAX_SPEEDUP = 1000.0


class OneLineParser(argparse.ArgumentParser):
    """Bad input: one line naming the field, exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def parse_home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"--home: expected LAT,LON,ALT, not {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--home: not numbers: {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)
            and -1000.0 <= alt <= 20000.0):
        raise argparse.ArgumentTypeError(f"--home: out of range: {text!r}")
    return lat, lon, alt


def default_home(instance: int, base: tuple[float, float, float] = DEFAULT_HOME,
                 spacing: float = HOME_SPACING_M) -> tuple[float, float, float]:
    """Instance i's home: ``spacing * i`` metres east of ``base`` (distinct homes)."""
    lat, lon = MapProjection(*base).reproject(0.0, spacing * instance)
    return lat, lon, base[2]


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return v


def nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be >= 0: {text!r}")
    return v


def speedup(text: str, limit: float = MAX_SPEEDUP) -> float:
    """A speed-up factor: finite, > 0 and at most ``limit`` (MAX_SPEEDUP)."""
    v = positive_float(text)
    if v > limit:
        raise argparse.ArgumentTypeError(f"must be at most {limit:g}: {text!r}")
    return v


def speedup_up_to(limit: float):
    """An argparse type: :func:`speedup` with another upper bound."""
    def check(text: str) -> float:
        return speedup(text, limit)

    check.__name__ = "speedup"
    return check


def port_number(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"not a port number (1-65535): {text!r}")
    return v


def realism_list(text: str) -> frozenset[str]:
    from sitl_mock.config import REALISM_FEATURES

    items = {t.strip() for t in text.split(",") if t.strip()}
    if items == {"all"}:
        return frozenset(REALISM_FEATURES)
    bad = items - set(REALISM_FEATURES)
    if bad or not items:
        raise argparse.ArgumentTypeError(
            f"expected 'all' or some of {','.join(REALISM_FEATURES)}, not {text!r}")
    return frozenset(items)


def add_fleet_arguments(p: argparse.ArgumentParser, max_speedup: float = MAX_SPEEDUP) -> None:
    """Options shared by ``python -m sitl_mock`` and ``executor sitl`` (whose speed-up is
    bounded as ``executor fly``'s: ``max_speedup``)."""
    from sitl_mock.config import OFFBOARD_LOSS_ACTIONS

    p.add_argument("--base-port", type=port_number, default=DEFAULT_BASE_PORT,
                   help="PX4 multi-instance base: vehicle i binds base+40+i, sends to base+i")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--speedup", type=speedup_up_to(max_speedup), default=1.0,
                   help=f"simulated time runs K times faster than wall time (0 < K <= "
                        f"{max_speedup:g})")
    p.add_argument("--faults", metavar="FILE", help="faults YAML (see sitl_mock/README.md)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ready-delay", type=nonneg_float, default=None, metavar="SECONDS",
                   help="simulated seconds without a position estimate after boot "
                        "(default: PX4 7, ArduPilot 3)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="autopilot parameter at start, e.g. MPC_Z_VEL_MAX_DN=1.0 (repeatable)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file (64 hex characters): accept only signed "
                        "packets and sign everything sent")
    p.add_argument("--offboard-loss-action", choices=tuple(OFFBOARD_LOSS_ACTIONS),
                   help="PX4 COM_OBL_RC_ACT after COM_OF_LOSS_T without setpoints (default "
                        "position: PX4's fallback, a slow descent without RC)")
    p.add_argument("--realism-off", type=realism_list, default=frozenset(),
                   metavar="FEATURES",
                   help="turn off PX4 realism: 'all' or a comma list of wander, "
                        "landing_drift, fixed_heartbeat, mode_after_disarm, yaw_torque")
    p.add_argument("--realism-on", type=realism_list, default=frozenset(),
                   metavar="FEATURES",
                   help="turn on realism a flavour lacks by default: a comma list, e.g. "
                        "velocity_bias (PX4 SIH's velocity estimate reading off its position "
                        "estimate's motion)")
    p.add_argument("--drag", type=nonneg_float, metavar="PER_S",
                   help="airframe linear drag per unit mass, all axes (default: PX4 SIH 1.0, "
                        "ArduPilot 0.3)")
    p.add_argument("--bad-estimate", action="store_true",
                   help="the estimator reports a bad position solution from boot")
    p.add_argument("--keep-state", action="store_true",
                   help="keep signing keys across restarts in a per-user temporary directory "
                        "(default: every start has fresh storage, as a new SITL instance dir)")
    add_fault_flags(p)


def add_fault_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("quick faults (times in simulated s since arming)")
    g.add_argument("--wind", metavar="N,E,D", help="steady wind from boot (m/s, NED, towards)")
    g.add_argument("--gust", action="append", metavar="AT,BEARING_DEG,MAG,DUR",
                   help="1-cosine gust towards BEARING (repeatable)")
    g.add_argument("--push", action="append", metavar="AT,DN,DE,DD",
                   help="position push (m, NED) (repeatable)")
    g.add_argument("--packet-loss", metavar="PCT[,up|down|both[,AT[,DUR]]]",
                   help="packet loss percent (from boot unless AT is given)")
    g.add_argument("--latency", metavar="MS[,AT[,DUR]]",
                   help="added one-way latency (from boot unless AT is given)")
    g.add_argument("--link-cut", action="append", metavar="AT,DUR|forever",
                   help="cut the link (repeatable)")
    g.add_argument("--crash-at", type=nonneg_float, metavar="AT", help="vehicle stops responding")
    g.add_argument("--estimator-fail", metavar="AT[,DUR]",
                   help="position estimate bad from AT s after boot (for DUR s)")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m sitl_mock",
                      description="One PX4-like / ArduPilot-like mock vehicle on loopback.")
    p.add_argument("--instance", type=int, default=0, help="0-based instance index")
    p.add_argument("--sysid", type=int, help="MAVLink system id (default instance+1)")
    p.add_argument("--home", type=parse_home, metavar="LAT,LON,ALT",
                   help="boot position = home = local NED origin (default: PX4's, "
                        f"{HOME_SPACING_M:g} m east per instance); write --home=LAT,LON,ALT "
                        "for a negative latitude")
    p.add_argument("--gcs-port", type=int,
                   help="ground-station port (default base+instance; 0: send nothing until a "
                        "ground station talks)")
    p.add_argument("--local-port", type=port_number, help="own UDP port (default base+40+i)")
    p.add_argument("--tcp", type=port_number, metavar="PORT",
                   help="serve MAVLink as a TCP server on 127.0.0.1:PORT instead of UDP")
    add_fleet_arguments(p)
    p.add_argument("--setpoint-log", metavar="PATH",
                   help="write one line per received SET_POSITION_TARGET_*")
    p.add_argument("--rate", action="append", default=[], metavar="MSG=HZ",
                   help="default stream rate, e.g. LOCAL_POSITION_NED=50 (repeatable)")
    p.add_argument("--state-file", metavar="PATH",
                   help="where the vehicle keeps its signing key and timestamp (default: "
                        "nothing kept, fresh storage each start; with --keep-state a per-user "
                        "temp dir; 'none': not kept)")
    p.add_argument("--pin-timeout", type=positive_float, default=3.0, metavar="S",
                   help="silence of the pinned ground station before another may take over")
    p.add_argument("--battery-percent", type=nonneg_float, default=100.0)
    p.add_argument("--parent-pid", type=int, help="exit when this parent process dies")
    p.add_argument("--lockstep", metavar="PATH",
                   help="a fleet's lockstep file (sitl_mock.lockstep): the vehicle's clock "
                        "never runs more than the lead ahead of the ground station's")
    p.add_argument("--duration", type=positive_float, help="exit after this much sim time")
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p


def setup_logging(verbose: int) -> None:
    """The vehicle's own log on stderr (a ground station's console, usually): warnings only, as
    ``sitl_mock: <message>`` without timestamps; ``-v`` adds info, ``-vv`` debug, both with the
    time and the logger's name."""
    level = logging.WARNING - 10 * min(verbose, 2)
    fmt = "%(asctime)s %(name)s %(levelname)s: %(message)s" if verbose else \
        "sitl_mock: %(message)s"
    logging.basicConfig(level=level, stream=sys.stderr, format=fmt)


def _key_values(p: argparse.ArgumentParser, items: Sequence[str], flag: str) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            v = float(value)
            if not math.isfinite(v):
                raise ValueError
            out[name.strip()] = v
        except ValueError:
            p.error(f"{flag}: expected NAME=NUMBER, not {item!r}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sitl_mock``: parse, check every input (one line, exit 2), start the runner.
    Long because it is the one place that turns the options into an AutopilotConfig."""
    from sitl_mock.autopilot import streamable
    from sitl_mock.config import REALISM_FEATURES, AutopilotConfig, default_quad
    from sitl_mock.params import ParamError, check_assignments
    from sitl_mock.runner import Runner, RunnerConfig, announce_ready, install_signal_handlers
    from sitl_mock.signing import SigningError, default_state_file, read_key_file

    p = build_parser()
    a = p.parse_args(argv)
    setup_logging(a.verbose)
    if a.instance < 0:
        p.error("--instance: must be >= 0")
    sysid = a.sysid if a.sysid is not None else a.instance + 1
    if not 1 <= sysid <= 255:
        p.error(f"--sysid: must be in 1..255, not {sysid}")
    gcs_port = a.gcs_port if a.gcs_port is not None else a.base_port + a.instance
    local_port = a.local_port if a.local_port is not None else a.base_port + 40 + a.instance
    if gcs_port != 0 and not 1 <= gcs_port <= 65535:
        p.error(f"--gcs-port: port {gcs_port} out of range")
    if not 1 <= local_port <= 65535:
        p.error(f"--local-port: port {local_port} out of range")
    rates = _key_values(p, a.rate, "--rate")
    for name in rates:
        if name not in streamable(a.autopilot):
            p.error(f"--rate: {a.autopilot} cannot stream {name} (one of "
                    f"{', '.join(streamable(a.autopilot))})")
    params = _key_values(p, a.param, "--param")
    try:
        check_assignments(a.autopilot, params)
    except ParamError as exc:
        p.error(str(exc))
    try:
        schedule = FaultSchedule.load(a.faults) if a.faults else FaultSchedule()
        schedule = schedule.extend(events_from_cli(a))
        key = read_key_file(a.signing_key) if a.signing_key else None
    except (FaultError, SigningError) as exc:
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        return 2
    state = None if a.state_file == "none" else (
        Path(a.state_file) if a.state_file else default_state_file(
            sysid, a.tcp if a.tcp is not None else local_port) if a.keep_state else None)
    quad = default_quad(a.autopilot)
    if a.drag is not None:
        quad.drag_xy = quad.drag_z = a.drag
    from sitl_mock.config import DEFAULT_REALISM

    realism = (DEFAULT_REALISM[a.autopilot] | a.realism_on) - a.realism_off
    assert realism <= set(REALISM_FEATURES)
    try:
        acfg = AutopilotConfig(
            sysid=sysid, autopilot=a.autopilot,
            home=a.home if a.home is not None else default_home(a.instance),
            seed=a.seed, ready_delay=a.ready_delay, faults=schedule, rates=rates,
            params=params, offboard_loss_action=a.offboard_loss_action,
            battery_percent=a.battery_percent, quad=quad, realism=frozenset(realism),
            bad_estimate=a.bad_estimate, signing_key=key, state_file=state)
        runner = Runner(RunnerConfig(acfg, local_port, gcs_port or None, a.speedup,
                                     a.setpoint_log, a.parent_pid, a.duration, a.tcp,
                                     a.pin_timeout, a.lockstep))
    except (ValueError, SigningError, LockstepError) as exc:
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        port = a.tcp if a.tcp is not None else local_port
        print(f"{p.prog}: error: cannot bind 127.0.0.1:{port}: {exc.strerror}",
              file=sys.stderr)
        return 1
    from sitl_mock.signing import fingerprint

    sg = runner.ap.signing if runner.ap is not None else None
    if key is not None:
        logging.getLogger("sitl_mock").info("sys %d signing with key %s", sysid,
                                            fingerprint(key))
    elif sg is not None and sg.active and sg.secret is not None:
        logging.getLogger("sitl_mock").warning(
            "sys %d comes up signed with the stored key %s from %s (unsigned clients are "
            "ignored); to clear it delete that file, or start without --keep-state/--state-file",
            sysid, fingerprint(sg.secret), state)
    install_signal_handlers(runner)
    announce_ready(runner)
    return runner.run()
