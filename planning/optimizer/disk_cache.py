"""On-disk cache of built NLP graphs (CasADi ``Function.serialize``), so that a solver of a
mission shape is built once per machine, not once per flight.

What is cached is the NLP's graph — ``nlp(x, p) -> (f, g)`` and ``rho(x, p)`` of eq. 5/6, the
part built in Python by :mod:`planning.stl.smooth` (60 % of a build, measured) — not the IPOPT
instance: the instance carries a Python iteration callback (deadline and exact-ρ stops), which
CasADi cannot serialise, and making it from the loaded graph costs the rest.

Key: SHA-256 of the mission (its JSON), the shape (planned and fixed drones, tasks, N, spec
parts, weighted), the formulation options, the CasADi version and the code version (the source
of the modules that define the graph). A file is ``MAGIC + sha256(payload) + payload``; one
whose digest does not match (truncated, corrupted, written by another version) is ignored and
rebuilt, never trusted. Writes are atomic (a temporary file renamed into place), so two
processes building the same shape at once leave one valid file.

Directory: ``$STLFLEET_SOLVER_CACHE`` if set (``off`` disables the cache), else
``$XDG_CACHE_HOME/stlfleet/solvers`` (default ``~/.cache/stlfleet/solvers``).
"""

from __future__ import annotations

import hashlib
import logging
import os
import pickle
import tempfile
from functools import cache
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

MAGIC = b"STLFLEET-NLP-1\n"
ENV = "STLFLEET_SOLVER_CACHE"
#: modules or packages whose source defines the cached graph (a change in any file of them
#: invalidates every entry; a package counts with all its files, so a split changes nothing)
GRAPH_MODULES = ("planning.optimizer", "planning.specs", "planning.stl", "planning.mission")


def cache_dir() -> Path | None:
    """The cache directory (None: caching is off)."""
    env = os.environ.get(ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "stlfleet" / "solvers"


@cache
def code_version() -> str:
    """SHA-256 of the source files of :data:`GRAPH_MODULES` and the CasADi version."""
    import importlib.util

    import casadi as ca

    h = hashlib.sha256(ca.__version__.encode())
    for name in GRAPH_MODULES:
        spec = importlib.util.find_spec(name)
        if spec is None:
            continue
        if spec.submodule_search_locations:
            files = sorted(f for d in spec.submodule_search_locations
                           for f in Path(d).rglob("*.py"))
        else:
            files = [Path(spec.origin or "")]
        for f in files:
            h.update(str(f.name).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


#: vehicle fields the NLP's graph does not depend on (links, identities, the autopilot, the
#: executor's feed-forward): a dry run on other ports reuses the graphs of the plan
LINK_FIELDS = ("url", "sysid", "autopilot", "signing_key", "drag_feedforward",
               "home_tolerance")


def mission_key(mission: Any) -> str:
    """The mission as the graph sees it (JSON, without :data:`LINK_FIELDS`)."""
    import json

    data = mission.model_dump(mode="json")
    for v in data.get("vehicles", []):
        for name in LINK_FIELDS:
            v.pop(name, None)
    return json.dumps(data, sort_keys=True)


def key(*parts: str) -> str:
    """The entry key of a graph: SHA-256 of ``parts`` and :func:`code_version`."""
    h = hashlib.sha256(code_version().encode())
    for part in parts:
        h.update(b"\0" + part.encode())
    return h.hexdigest()


def load(entry: str, directory: Path | None = None) -> dict[str, Any] | None:
    """The payload stored under ``entry``, or None (absent, unreadable or corrupt: a corrupt
    file is removed)."""
    directory = directory if directory is not None else cache_dir()
    if directory is None:
        return None
    path = directory / f"{entry}.nlp"
    try:
        data = path.read_bytes()
    except OSError:
        return None
    head = len(MAGIC)
    digest, payload = data[head:head + 32], data[head + 32:]
    if data[:head] != MAGIC or hashlib.sha256(payload).digest() != digest:
        log.warning("solver cache: %s is corrupt: rebuilt", path)
        _remove(path)
        return None
    try:
        value = pickle.loads(payload)  # noqa: S301 - our own file, digest checked above
    except Exception as exc:  # noqa: BLE001 - any failure means: rebuild
        log.warning("solver cache: %s unreadable (%s): rebuilt", path, exc)
        _remove(path)
        return None
    return value if isinstance(value, dict) else None


def contains(entry: str, directory: Path | None = None) -> bool:
    """Whether a file is stored under ``entry`` (its digest is checked when it is loaded)."""
    directory = directory if directory is not None else cache_dir()
    return directory is not None and (directory / f"{entry}.nlp").is_file()


def store(entry: str, payload: dict[str, Any], directory: Path | None = None) -> Path | None:
    """Write ``payload`` under ``entry`` atomically; None if caching is off or it failed."""
    directory = directory if directory is not None else cache_dir()
    if directory is None:
        return None
    body = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
    data = MAGIC + hashlib.sha256(body).digest() + body
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{entry[:16]}-", dir=directory)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        path = directory / f"{entry}.nlp"
        os.replace(tmp, path)
        return path
    except OSError as exc:
        log.info("solver cache: cannot write to %s: %s", directory, exc)
        return None


def _remove(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass
