"""pytest's own SIGTERM / SIGINT stop the run; a flight under test cannot take them over."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import signal_guard

from executor.flight.interrupts import Interrupts

TESTS = Path(__file__).resolve().parent


def test_product_code_cannot_replace_the_run_s_handlers() -> None:
    before = signal.getsignal(signal.SIGTERM)
    # only the signal plumbing of a flight is exercised
    flight = SimpleNamespace(options=SimpleNamespace(install_signal_handlers=True))
    interrupts = Interrupts(flight)  # type: ignore[arg-type]
    old = interrupts.install()
    try:
        assert signal.getsignal(signal.SIGTERM) is before
        assert signal.getsignal(signal.SIGINT) is not None
        assert any(m.startswith("executor.flight") for m, _ in signal_guard.refused)
    finally:
        interrupts.restore(old)
    assert signal.getsignal(signal.SIGTERM) is before


def test_sigterm_to_pytest_ends_the_run_while_a_flight_holds_handlers(tmp_path: Path) -> None:
    """Regression: a SIGTERM delivered to pytest became an operator interrupt of the flight
    under test and pytest carried on to the next test."""
    (tmp_path / "test_victim.py").write_text(textwrap.dedent('''
        import time
        from types import SimpleNamespace
        from executor.flight.interrupts import Interrupts

        def test_a_flight_is_running():
            f = SimpleNamespace(options=SimpleNamespace(install_signal_handlers=True))
            i = Interrupts(f)
            i.interrupt = lambda level=None: print("operator interrupt", flush=True)
            i.install()
            print("flying", flush=True)
            time.sleep(60)

        def test_after():
            print("carried on", flush=True)
    '''))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(TESTS), str(TESTS.parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-s", "-p", "signal_guard",
                             "-p", "no:cacheprovider", str(tmp_path)], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = ""
    assert proc.stdout is not None
    deadline = time.monotonic() + 120
    while "flying" not in out and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        out += line
    assert "flying" in out, out
    proc.send_signal(signal.SIGTERM)
    rest, _ = proc.communicate(timeout=60)
    out += rest
    assert proc.returncode == -signal.SIGTERM, out
    assert "operator interrupt" not in out and "carried on" not in out
