"""``executor keys`` prints each path and fingerprint on one line, however long the path and
whatever the terminal's width (a regression test: piped output wrapped long paths at 80
columns, so scripts reading it got broken paths)."""

from __future__ import annotations

from pathlib import Path

import pytest

from executor.cli.main import main as executor_main


def test_keys_bus_prints_every_long_path_whole(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / ("a-rather-long-folder-name-for-the-credentials-" * 3) / "creds"
    target.parent.mkdir()
    assert len(str(target)) > 120
    assert executor_main(["keys", "bus", str(target), "--station", "gs1", "--client", "w",
                          "--days", "30"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name in ("ca.pem", "gs1.pem", "w.pem"):
        assert str(target / name) in lines, (name, lines)
