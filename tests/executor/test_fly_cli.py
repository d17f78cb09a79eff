"""``executor fly`` / ``executor dry-run`` on bad input: one line naming file and field, exit 2."""

from __future__ import annotations

import re
import socket
from pathlib import Path

import pytest
from fly_support import mission_on_ports, out_and_back_plan, taskless
from ports import free_block

from executor.cli.main import main
from planning.plan_io import write_plan


@pytest.fixture
def plan_file(tmp_path: Path) -> Path:
    return write_plan(out_and_back_plan(mission_on_ports(free_block(70))), tmp_path / "plan.mcap")


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_unreadable_plan(tmp_path: Path, capsys) -> None:
    assert main(["fly", str(tmp_path / "nope.mcap")]) == 2
    assert f"{tmp_path / 'nope.mcap'}: plan: no such file" in _err(capsys)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    assert main(["fly", str(bad)]) == 2
    assert str(bad) in _err(capsys)


def test_unknown_vehicle_in_connect(plan_file: Path, capsys) -> None:
    assert main(["fly", str(plan_file), "--connect", "uav9=udpin://127.0.0.1:1"]) == 2
    line = _err(capsys)
    assert "--connect" in line and "'uav9'" in line and "uav1" in line


def test_bad_url_in_connect(plan_file: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fly", str(plan_file), "--connect", "uav1=http://x:1"])
    assert exc.value.code == 2
    line = _err(capsys)
    assert line.startswith("executor fly: error: --connect: uav1: 'http://x:1': "
                           "scheme 'http' "), line


def test_dry_run_faults_file_missing(plan_file: Path, capsys) -> None:
    assert main(["dry-run", str(plan_file), "--faults", "uav2=/nonexistent.yaml"]) == 2
    assert "--faults" in _err(capsys)


def test_dry_run_flies_the_plan_file_and_exits_0_when_satisfied(tmp_path: Path,
                                                                 capsys) -> None:
    """The zero-setup path: mocks from the plan, fly, stop them; a flight that satisfies its
    specification (a mission without tasks, flown by hover plans) ends SATISFIED, exit 0 —
    unless the machine could not keep the mocks at x5: then the output says the simulation
    slipped and the exit code is 1 (the verdict is not a measurement)."""
    plan = out_and_back_plan(taskless(mission_on_ports(free_block(70))))
    path = write_plan(plan, tmp_path / "plan.mcap")
    log = tmp_path / "flight.mcap"
    code = main(["dry-run", str(path), "--speedup", "5", "--no-tui", "--log", str(log),
                 "--lost-timeout", "5"])
    out = capsys.readouterr().out
    slipped = "the simulation slipped" in " ".join(out.split())
    assert code == (1 if slipped else 0), out
    # the status line follows the exit code: a slipped simulation is not an OK flight
    assert ("FAILED (done)" if slipped else "OK (done)") in out and log.exists()
    assert "verdict: SATISFIED" in out
    assert out.count("mock end state:") == 3 and "armed," not in out.replace("disarmed,", "")


def test_dry_run_of_a_violated_flight_exits_1(tmp_path: Path, capsys) -> None:
    """The same hover plans on the wind-turbine mission serve almost none of its tasks (a
    start next to a target may count): the flight is flown and landed fine, but VIOLATES its
    specification: exit 1 (README, K6)."""
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    path = write_plan(plan, tmp_path / "plan.mcap")
    log = tmp_path / "flight.mcap"
    code = main(["dry-run", str(path), "--speedup", "5", "--no-tui", "--log", str(log),
                 "--lost-timeout", "5"])
    out = " ".join(capsys.readouterr().out.split())  # rich wraps long lines
    assert code == 1, out
    # the flight itself went fine, but no "OK" above a violation; the verdict is the last line
    assert "FAILED (done)" in out and "OK (done)" not in out
    assert "verdict: VIOLATED" in out
    assert out.rstrip().splitlines()[-1].startswith("verdict: VIOLATED") or \
        out.rindex("verdict: VIOLATED") > out.rindex("FAILED (done)")
    done = re.search(r"(\d+)/11 tasks done", out)
    assert done and int(done.group(1)) < 11, out


# ---- options, paths and links: one line, exit 2, before anything starts ------------------------


@pytest.mark.parametrize("argv, option", [
    (["--min-battery", "-5"], "--min-battery"),
    (["--min-battery", "500"], "--min-battery"),
    (["--max-loss", "nan"], "--max-loss"),
    (["--connect-timeout", "-1"], "--connect-timeout"),
    (["--connect-timeout", "nan"], "--connect-timeout"),
    (["--speedup", "1e308"], "--speedup"),
    (["--speedup", "inf"], "--speedup"),
    (["--speedup", "0"], "--speedup"),
])
@pytest.mark.parametrize("command", ["fly", "dry-run"])
def test_option_ranges(plan_file: Path, capsys, command, argv, option) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, str(plan_file), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    # the contract (executor.cli.options.ArgumentParser): one line
    # `executor fly: error: OPTION: why`
    assert len(err) == 1 and err[0].startswith(f"executor {command}: error: {option}: "), err


def test_connect_timeout_has_help(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["fly", "--help"])
    out = capsys.readouterr().out
    assert "--connect-timeout S" in out and "heartbeat" in out


@pytest.mark.parametrize("log, problem", [
    ("/proc/nope/flight.mcap", "does not exist"),
    ("/dev/null", "not a regular file"),
])
def test_unwritable_log_is_refused_before_connecting(plan_file: Path, capsys, log,
                                                     problem) -> None:
    for command in ("fly", "dry-run"):
        assert main([command, str(plan_file), "--log", log]) == 2
        captured = capsys.readouterr()
        line = _err_of(captured)
        assert line.startswith(f"executor {command}: error: ") and "--log" in line \
            and problem in line, line
        assert "starting" not in captured.out and "connecting" not in captured.out


def _err_of(captured) -> str:
    err = captured.err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_log_folder_is_refused(plan_file: Path, tmp_path: Path, capsys) -> None:
    """``--log DIR`` is a mistake (the corpus' log-is-directory case): one line, exit 2,
    nothing written into the folder."""
    folder = tmp_path / "logs"
    folder.mkdir()
    for command in ("fly", "dry-run"):
        assert main([command, str(plan_file), "--no-tui", "--log", str(folder)]) == 2
        captured = capsys.readouterr()
        line = _err_of(captured)
        assert line == f"executor {command}: error: {folder}: --log: is a directory, give a " \
                       "file name", line
        assert not list(folder.iterdir())


def test_bad_faults_file_is_reported_once_before_any_mock(plan_file: Path, tmp_path: Path,
                                                          capsys) -> None:
    bad = tmp_path / "faults.yaml"
    bad.write_text("events:\n  - {at: 1, kind: gust, bearing_deg: 90, magnitude: lots}\n")
    assert main(["dry-run", str(plan_file), "--faults", f"uav2={bad}"]) == 2
    captured = capsys.readouterr()
    line = _err_of(captured)
    assert str(bad) in line and "events[0]" in line and "magnitude" in line, line
    assert "starting" not in captured.out


def test_bad_ipv6_url_in_connect(plan_file: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fly", str(plan_file), "--connect", "uav1=udpin://[::1:1"])
    assert exc.value.code == 2
    line = _err(capsys)
    assert line.startswith("executor fly: error: --connect: uav1: 'udpin://[::1:1': "
                           "not a URL"), line


def test_a_port_in_use_is_bad_input(tmp_path: Path, capsys) -> None:
    base = free_block(70)
    plan = out_and_back_plan(mission_on_ports(base))
    path = write_plan(plan, tmp_path / "plan.mcap")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", base + 1))
        code = main(["fly", str(path), "--no-tui", "--log", str(tmp_path / "f.mcap")])
    assert code == 2
    line = _err(capsys)
    assert line.startswith("executor fly: error: mission.vehicles[1].url: uav2: ") \
        and str(base + 1) in line and "in use" in line.lower(), line


def test_an_unresolvable_host_is_bad_input(plan_file: Path, tmp_path: Path, capsys) -> None:
    code = main(["fly", str(plan_file), "--no-tui", "--connect",
                 "uav3=udpout://nonexistent.invalid:14550", "--log", str(tmp_path / "f.mcap")])
    assert code == 2
    line = _err(capsys)
    assert line.startswith("executor fly: error: --connect uav3: ") \
        and "uav3: uav3" not in line, line


def test_an_address_that_cannot_be_is_refused_when_parsed(plan_file: Path, capsys) -> None:
    """256.0.0.1 is not an address at all: refused by the option's own check (no lookup)."""
    with pytest.raises(SystemExit) as exc:
        main(["fly", str(plan_file), "--connect", "uav3=udpout://256.0.0.1:14550"])
    assert exc.value.code == 2
    line = _err(capsys)
    assert line.startswith("executor fly: error: --connect: uav3: ") and "256.0.0.1" in line, line


def test_dry_run_base_port_in_use_is_bad_input(plan_file: Path, capsys) -> None:
    base = free_block(70)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", base + 42))  # base + 40 + 2: the third mock's own port
        assert main(["dry-run", str(plan_file), "--base-port", str(base)]) == 2
    captured = capsys.readouterr()
    line = _err_of(captured)
    assert line == f"executor dry-run: error: --base-port {base}: port {base + 42} is in use " \
                   "on 127.0.0.1", line
    assert "starting" not in captured.out


def test_mock_ports_for_tcp_missions_and_taken_ports() -> None:
    from executor.cli.commands.dry_run import choose_ports, mission_ports, mock_specs

    m = mission_on_ports(free_block(70), "ardupilot")
    vehicles = tuple(v.model_copy(update={"url": f"tcp://127.0.0.1:{5760 + 10 * i}"})
                     for i, v in enumerate(m.vehicles))
    plan = out_and_back_plan(m.model_copy(update={"vehicles": vehicles}))
    assert mission_ports(plan) == {"uav1": 14540, "uav2": 14541, "uav3": 14542}
    specs = mock_specs(plan, 1.0, ports={"uav1": 20000, "uav2": 20001, "uav3": 20002})
    assert [(s.gcs_port, s.local_port, s.autopilot) for s in specs] == [
        (20000, 20040, "ardupilot"), (20001, 20041, "ardupilot"), (20002, 20042, "ardupilot")]
    assert specs[0].url == "udpin://127.0.0.1:20000"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 14581))
        ports, note = choose_ports(plan, None)
    assert note is not None and note.startswith("ports 14581 are in use: the mocks use")
    assert len(set(ports.values())) == 3 and 14541 not in ports.values()
    base = free_block(70)
    assert choose_ports(plan, base) == ({"uav1": base, "uav2": base + 1, "uav3": base + 2}, None)


@pytest.mark.slow
def test_dry_run_of_an_ardupilot_tcp_mission_on_taken_ports(tmp_path: Path, capsys) -> None:
    """ArduPilot SITL missions use tcp:// URLs: the dry run maps them onto mock UDP ports, picks
    free ones when the default ones are taken, says so; --allow-infeasible flies a plan not
    marked feasible with one warning (printed once, logged as an event)."""
    from executor.log.flightlog import read_flight_log

    m = taskless(mission_on_ports(free_block(70), "ardupilot"))
    vehicles = tuple(v.model_copy(update={"url": f"tcp://127.0.0.1:{5760 + 10 * i}"})
                     for i, v in enumerate(m.vehicles))
    plan = out_and_back_plan(m.model_copy(update={"vehicles": vehicles}))
    plan.feasible = False
    path = write_plan(plan, tmp_path / "plan.mcap")
    log = tmp_path / "flight.mcap"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 14541))
        code = main(["dry-run", str(path), "--speedup", "5", "--no-tui", "--allow-infeasible",
                     "--log", str(log), "--lost-timeout", "5"])
    captured = capsys.readouterr()
    out = captured.out + captured.err
    slipped = "the simulation slipped" in " ".join(out.split())  # a loaded machine at x5
    assert code == (1 if slipped else 0), out
    assert "ports 14541 are in use: the mocks use" in out
    assert out.count("not marked feasible") == 1, out
    assert "verdict: SATISFIED" in out
    warnings = read_flight_log(log).events_of("plan_gate")
    assert len(warnings) == 1 and warnings[0].level == "warning"
