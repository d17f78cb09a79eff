"""executor/cli/options.py (checked argparse types, paths, KEY=VALUE, vehicle options) and the CLI
plumbing of executor/cli/main.py (one-line argument errors, --verbose anywhere, logging once)."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from pathlib import Path

import pytest

from executor.cli import main as cli
from executor.cli import options
from executor.cli.options import InputError


def _type_error(check, text: str) -> str:
    with pytest.raises(argparse.ArgumentTypeError) as info:
        check(text)
    return str(info.value)


# ---- numbers ------------------------------------------------------------------------------------


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "1e999", "x", ""])
def test_finite_float_refuses(text: str) -> None:
    assert "number" in _type_error(options.finite_float, text)


def test_ranges() -> None:
    assert options.percent("30") == 30.0
    assert ">= 0" in _type_error(options.percent, "-5")
    assert "<= 100" in _type_error(options.percent, "500")
    assert "> 0" in _type_error(options.positive_float, "0")
    assert options.speedup("2") == 2.0
    assert "<= 100" in _type_error(options.speedup, "1e308")
    assert "> 0" in _type_error(options.speedup, "0")
    assert options.int_in(1, 200)("3") == 3
    assert "whole number" in _type_error(options.int_in(1, 200), "3.5")
    assert "<= 200" in _type_error(options.int_in(1, 200), "1000")
    assert "port" in _type_error(options.port, "70000")


def test_port_block() -> None:
    options.check_port_block(14540, 80)
    with pytest.raises(InputError, match="--base-port: 65530 \\+ 48 ports goes past 65535"):
        options.check_port_block(65530, 48)
    with pytest.raises(InputError, match="privileged"):
        options.check_port_block(80, 3)


# ---- KEY=VALUE and vehicles ---------------------------------------------------------------------


def test_key_values() -> None:
    assert options.key_value("A=b=c") == ("A", "b=c")
    assert "KEY=VALUE" in _type_error(options.key_value, "novalue")
    got = options.key_values(["MPC_XY_P=0.95", "GUID_TIMEOUT=3"], "--param",
                             value=options.finite_float)
    assert got == {"MPC_XY_P": 0.95, "GUID_TIMEOUT": 3.0}
    with pytest.raises(InputError, match=r"^--param: MPC_XY_P=nan: 'nan' is not a finite"):
        options.key_values(["MPC_XY_P=nan"], "--param", value=options.finite_float)
    with pytest.raises(InputError, match="given twice"):
        options.key_values(["A=1", "A=2"], "--param")
    with pytest.raises(InputError, match="unknown 'B'"):
        options.key_values(["B=1"], "--rate", keys=("A",))


def test_vehicle_options() -> None:
    assert options.vehicle_link("uav1=udpin://127.0.0.1:14540") == (
        "uav1", "udpin://127.0.0.1:14540")
    assert "Invalid IPv6 URL" in _type_error(options.vehicle_link, "uav1=udpin://[::1:1")
    assert "not a vehicle link" in _type_error(options.vehicle_link, "uav1=http://x:1")
    assert "ID=URL" in _type_error(options.vehicle_link, "udpin://127.0.0.1:1")
    assert "not a vehicle id" in _type_error(options.vehicle_link, "uav/1=udpin://1.2.3.4:5")
    assert options.per_vehicle("uav3=gust.yaml") == ("uav3", "gust.yaml")
    assert options.per_vehicle("gust.yaml") == (None, "gust.yaml")
    assert options.per_vehicle("./a=b.yaml") == (None, "./a=b.yaml")
    got = options.vehicle_options([("uav1", "a"), (None, "b")], ["uav1", "uav2"], "--faults")
    assert got == {"uav1": "a", "*": "b"}
    with pytest.raises(InputError, match=r"--connect: unknown vehicle 'uav9' \(the plan has "):
        options.vehicle_options([("uav9", "x")], ["uav1"], "--connect")
    with pytest.raises(InputError, match="--connect: uav1 given twice"):
        options.vehicle_options([("uav1", "x"), ("uav1", "y")], ["uav1"], "--connect")


# ---- files --------------------------------------------------------------------------------------


def test_read_input_file_never_blocks(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    errors: list[str] = []

    def read() -> None:
        try:
            options.read_input_file(fifo, "--faults")
        except InputError as exc:
            errors.append(str(exc))

    worker = threading.Thread(target=read, daemon=True)
    worker.start()
    worker.join(timeout=10)
    assert not worker.is_alive(), "read_input_file blocked on a FIFO"
    assert errors == [f"{fifo}: --faults: not a regular file"]
    small = tmp_path / "f.yaml"
    small.write_bytes(b"x" * 100)
    assert options.read_input_file(small, "--faults", max_bytes=100) == b"x" * 100
    with pytest.raises(InputError, match="more than the 99 allowed"):
        options.read_input_file(small, "--faults", max_bytes=99)


def test_paths(tmp_path: Path) -> None:
    existing = tmp_path / "plan.mcap"
    existing.write_text("x")
    assert options.output_file(tmp_path / "new.mcap", "-o") == tmp_path / "new.mcap"
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for path, problem in ((tmp_path, "is a directory"), (fifo, "not a regular"),
                          (Path("/proc/nope/p.mcap"), "folder /proc/nope does not exist"),
                          (existing / "x", "is not a folder"), (Path("a\0b"), "NUL"),
                          (tmp_path / ("x" * 5000), "too long")):
        with pytest.raises(InputError) as info:
            options.output_file(path, "-o")
        assert problem in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(InputError, match="already exists"):
        options.output_file(existing, "keys new", overwrite=False)
    with pytest.raises(InputError, match="exists and is not a directory"):
        options.output_dir(existing, "--plots")
    with pytest.raises(InputError, match="is a directory, not a file"):
        options.input_file(tmp_path, "plan")
    assert "is a directory" in _type_error(options.readable_file(), str(tmp_path))
    assert _type_error(options.writable_file, str(tmp_path)).startswith(f"{tmp_path}: is a")
    assert options.writable_dir(str(tmp_path / "figures")) == tmp_path / "figures"


def test_free_space(tmp_path: Path) -> None:
    assert options.check_free_space(tmp_path / "log.mcap", 1024, "--log") > 2048
    with pytest.raises(InputError, match=r"--log: .* free on its file system, less than 2 × "):
        options.check_free_space(tmp_path / "log.mcap", 1 << 60, "--log")


def test_atomic_output_leaves_nothing_half_written(tmp_path: Path) -> None:
    target = tmp_path / "report.html"
    target.write_text("old")
    with pytest.raises(RuntimeError), options.atomic_output(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk died")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]
    with options.atomic_output(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]


def test_native_stdout_silenced_keeps_python_output(capfd) -> None:
    with options.native_stdout_silenced():
        os.write(1, b"native banner\n")
        print("python line", flush=True)
    with options.native_stdout_silenced(enabled=False):
        os.write(1, b"verbose banner\n")
    out = capfd.readouterr().out
    assert "native banner" not in out
    assert "python line" in out and "verbose banner" in out


# ---- the command line ---------------------------------------------------------------------------


def _parse_error(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_argument_errors_are_one_line(capsys) -> None:
    assert _parse_error(["plan"], capsys) == (
        "executor plan: error: the following arguments are required: mission")
    assert _parse_error(["plan", "m.yaml", "--weighted", "--unweighted"], capsys) == (
        "executor plan: error: --unweighted: not allowed with argument --weighted")
    assert _parse_error(["plan", "m.yaml", "--bogus"], capsys) == (
        "executor plan: error: unrecognized arguments: --bogus")
    assert _parse_error(["nope"], capsys).startswith("executor: error: COMMAND: invalid choice")
    assert "write OPTION=VALUE" in _parse_error(["sitl", "--home", "-35.3,149.1,0"], capsys)


def test_verbose_before_and_after_the_command(monkeypatch) -> None:
    seen: list[int] = []
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    monkeypatch.setattr(cli, "build_parser", lambda argv=None: parser)
    sub.choices["plan"].set_defaults(_run=lambda args: seen.append(options.verbosity(args)) or 0)
    for argv, expected in ((["plan", "m.yaml"], 0), (["-v", "plan", "m.yaml"], 1),
                           (["plan", "m.yaml", "-v"], 1), (["-v", "plan", "-vv", "m.yaml"], 3)):
        assert cli.main(argv) == 0
        assert seen[-1] == expected, argv


def test_input_error_from_a_command_is_one_line(monkeypatch, capsys) -> None:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    monkeypatch.setattr(cli, "build_parser", lambda argv=None: parser)

    def run(args):
        options.output_file("/proc/nope/plan.mcap", "-o")

    sub.choices["plan"].set_defaults(_run=run)
    assert cli.main(["plan", "m.yaml"]) == 2
    assert capsys.readouterr().err == (
        "executor plan: error: /proc/nope/plan.mcap: -o: folder /proc/nope does not exist\n")


@pytest.fixture
def clean_root_logger():
    root = logging.getLogger()
    saved = (list(root.handlers), root.level)
    for h in list(root.handlers):
        root.removeHandler(h)
    yield root
    for h in list(root.handlers):
        root.removeHandler(h)
    for h in saved[0]:
        root.addHandler(h)
    root.setLevel(saved[1])
    logging.captureWarnings(False)


def test_logging_is_set_up_once_and_each_warning_printed_once(clean_root_logger,
                                                              monkeypatch) -> None:
    import io

    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    cli.setup_logging(0)
    cli.setup_logging(0)  # demo runs main() three times
    assert [h.get_name() for h in clean_root_logger.handlers].count(cli.HANDLER_NAME) == 1
    log = logging.getLogger("executor.monitor.monitor")
    for _ in range(3):
        log.warning("monitor: cannot publish status: %s", "closed")
    log.warning("monitor: uav2 lost")
    # the flight mirrors each warning event into logging; the reporter already printed it
    logging.getLogger("executor.flight.flight").warning("%s", "uav1: offboard lost")
    logging.getLogger("executor.x").warning("shown", extra={cli.FLIGHT_EVENT_ATTR: True})
    logging.getLogger("executor.flight.flight").info("not shown at the default level")
    lines = stream.getvalue().splitlines()
    # what a user reads: no date, no logger name, no source location
    assert lines == ["warning: monitor: cannot publish status: closed",
                     "warning: monitor: uav2 lost"]


def test_verbose_shows_the_mirrored_events(clean_root_logger, monkeypatch) -> None:
    import io

    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    cli.setup_logging(1)
    logging.getLogger("executor.flight.flight").warning("%s", "uav1: offboard lost")
    assert "uav1: offboard lost" in stream.getvalue()


def test_the_handler_follows_sys_stderr(clean_root_logger, monkeypatch) -> None:
    """rich's Live replaces sys.stderr while it runs: log lines must go through it."""
    import io

    cli.setup_logging(0)
    first, second = io.StringIO(), io.StringIO()
    monkeypatch.setattr(sys, "stderr", first)
    logging.getLogger("t").warning("one")
    monkeypatch.setattr(sys, "stderr", second)
    logging.getLogger("t").warning("two")
    assert "one" in first.getvalue() and "two" in second.getvalue()
    assert "two" not in first.getvalue()


def test_only_the_chosen_command_builds_its_arguments(monkeypatch, capsys) -> None:
    built: list[str] = []
    for module in cli._command_modules():
        original = module.add_arguments
        monkeypatch.setattr(module, "add_arguments",
                            lambda p, _o=original, _n=module.NAME: (built.append(_n), _o(p)))
    with pytest.raises(SystemExit) as info:
        cli.main(["-v", "plan", "--help"])
    assert info.value.code == 0 and built == ["plan"]
    assert "--stop-at" in capsys.readouterr().out
    built.clear()
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    listing = capsys.readouterr().out
    assert built == [] and all(name in listing for name in ("plan", "fly", "analyze", "sitl"))
