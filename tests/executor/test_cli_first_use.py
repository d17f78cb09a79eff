"""What a new user meets on the command line: bad output folders, busy ports, error lines."""

from __future__ import annotations

import os
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from executor.cli.commands.dry_run import LOCAL_PORT_OFFSET, port_free
from executor.cli.main import main
from planning.plan_io import write_plan
from tests.executor.fly_support import mission_on_ports, out_and_back_plan, taskless

ROOT = Path(__file__).resolve().parents[2]


def _err_lines(captured) -> list[str]:
    return [line for line in captured.err.splitlines() if line.strip()]


@pytest.mark.parametrize("out", ["/sys/nc", "/proc/x"])
def test_demo_out_where_nothing_can_be_written_is_one_line_exit_2(out: str, capsys) -> None:
    if not Path(out).parent.is_dir():
        pytest.skip(f"{Path(out).parent} does not exist here")
    assert main(["demo", "--out", out]) == 2
    captured = capsys.readouterr()
    lines = _err_lines(captured)
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"executor demo: error: {out}: --out: "), lines[0]
    assert "Traceback" not in captured.err + captured.out


@pytest.mark.parametrize("argv, prefix", [
    (["plan", "--stop-at", "x", "m.yaml"], "executor plan: error: --stop-at: "),
    (["plan", "/nonexistent/m.yaml"], "executor plan: error: /nonexistent/m.yaml"),
    (["analyze", "/nonexistent/f.mcap"], "executor analyze: error: /nonexistent/f.mcap"),
    (["fly", "/nonexistent/plan.mcap"], "executor fly: error: "),
    (["sitl", "--home=-95,10,0"], "executor sitl: error: --home: out of range: '-95,10,0'"),
    (["fly", "p.mcap", "--connect", "uav1=http://x:1"], "executor fly: error: --connect: uav1: "),
])
def test_every_error_line_has_one_form(argv: list[str], prefix: str, capsys) -> None:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    assert code == 2
    lines = _err_lines(capsys.readouterr())
    assert len(lines) == 1 and lines[0].startswith(prefix), lines
    words = lines[0].split(": ")
    assert all(a != b for a, b in zip(words, words[1:], strict=False)), lines  # named once


def _free_block(n: int) -> int:
    """A base port with base..base+n-1 and their +40 free on loopback (UDP)."""
    rng = random.Random(os.getpid())
    for _ in range(500):
        base = rng.randrange(20000, 60000 - LOCAL_PORT_OFFSET - n)
        if all(port_free(base + i) and port_free(base + LOCAL_PORT_OFFSET + i)
               for i in range(n)):
            return base
    raise RuntimeError("no free block of ports")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sitl_on_busy_ports_prints_urls_that_fly_flies(tmp_path: Path) -> None:
    """A mission whose first vehicle's port another program holds: ``executor sitl`` moves
    that vehicle to free ports, says so and prints the ``--connect`` options; ``executor fly``
    given those flies the plan to the end (landed, disarmed: exit 0)."""
    base = _free_block(3)
    plan = out_and_back_plan(taskless(mission_on_ports(base)))
    plan_path = write_plan(plan, tmp_path / "plan.mcap")
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", base))  # the other program
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "executor", "sitl", "--mission", str(plan_path),
         "--speedup", "2", "--state-dir", str(tmp_path / "state")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        lines: list[str] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip())
            if "vehicle(s) up" in line:
                break
        text = "\n".join(lines)
        assert f"ports {base}" in text and "in use" in text, text
        fly_line = next(x for x in lines if x.startswith("fly them with: executor fly PLAN "))
        connect = fly_line.split("executor fly PLAN ", 1)[1].split()
        assert connect.count("--connect") == 3 and f":{base} " not in fly_line + " ", fly_line
        code = main(["fly", str(plan_path), *connect, "--speedup", "2", "--no-tui",
                     "--no-replan", "--log", str(tmp_path / "flight.mcap")])
        assert code == 0
    finally:
        blocker.close()
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_no_console_line_starts_with_a_date_or_ends_with_a_source_location(monkeypatch) -> None:
    """Log records (ours, a library's, one with an exception) as a user sees them, and the
    Foxglove server's handshake chatter kept out of the flight output."""
    import io
    import logging
    import re

    from executor.cli import main as cli

    root = logging.getLogger()
    saved = list(root.handlers)
    for h in saved:
        root.removeHandler(h)
    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    try:
        cli.setup_logging(0)
        logging.getLogger("executor.bus.bus").warning("bus: dropping message on %s", "k")
        logging.getLogger("sitl_mock.autopilot").warning("sys 3 fault at 21.66: gust")
        try:
            raise OSError("disk full")
        except OSError:
            logging.getLogger("executor.log.writer").exception("flight log: write failed")
        logging.getLogger("foxglove.websocket.server").error(
            "Dropping client 127.0.0.1:5: handshake failed")
    finally:
        for h in list(root.handlers):
            if h.get_name() == cli.HANDLER_NAME:
                root.removeHandler(h)
        for h in saved:
            root.addHandler(h)
    lines = stream.getvalue().splitlines()
    assert lines == ["warning: bus: dropping message on k", "warning: sys 3 fault at 21.66: gust",
                     "error: flight log: write failed (OSError: disk full)"], lines
    for line in lines:
        assert not re.match(r"^\d{4}-\d\d-\d\d", line)
        assert not re.search(r"\b\w+\.py:\d+\s*$", line)


def test_version(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("executor ")


@pytest.mark.parametrize("command, needles", [
    ("sitl", ["--seed", "seed of the simulated", "--autopilot", "flavour"]),
    ("fly", ["udpin://", "udp://", "udpout://", "tcp://", "tcpin://", "serial://"]),
    ("dry-run", ["run the mocks and the executor's clock", "sustains"]),
])
def test_help_texts(command: str, needles: list[str], capsys) -> None:
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = " ".join(capsys.readouterr().out.split())
    for needle in needles:
        assert needle in out, (needle, out)
    assert "must run at the same K" not in out or command == "fly"


def test_the_readme_outputs_are_git_ignored() -> None:
    text = (ROOT / ".gitignore").read_text()
    for entry in ("/stlfleet-demo/", "/plots/", "/report.html", "*.mcap"):
        assert entry in text.splitlines()


def test_watch_without_a_bus_says_nothing_runs_there(capsys) -> None:
    from executor.cli.commands.dry_run import free_ports

    (port,) = free_ports(1)
    code = main(["watch", "--once", "--duration", "1", "--bus", f"tcp/127.0.0.1:{port}"])
    assert code == 1
    err = capsys.readouterr().err
    assert "no flight" in err and "executor bus" in err, err
