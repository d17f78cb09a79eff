"""Reading a mission file: bounded, never blocking, UTF-8, safe YAML (one document, bounded
depth and expanded size, no duplicate keys), then :func:`mission_from_dict`; the built-in
scenarios."""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import yaml

from planning.files import FileProblem, read_bounded
from planning.mission.models import (
    MAX_MISSION_BYTES,
    MAX_YAML_DEPTH,
    MAX_YAML_NODES,
    Mission,
    MissionError,
)
from planning.mission.validation import check_plannable, mission_from_dict


def _decode(data: bytes, source: str) -> str:
    for bom, name in ((b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe\x00\x00", "UTF-32"),
                      (b"\xfe\xff", "UTF-16"), (b"\xff\xfe", "UTF-16")):
        if data.startswith(bom):
            raise MissionError(source, "", f"is {name} text: save the mission file as UTF-8")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        hint = " (it looks like UTF-16: save it as UTF-8)" if b"\x00" in data[:64] else ""
        raise MissionError(source, f"line {line}", f"not UTF-8 text: byte "
                           f"0x{data[exc.start]:02x} at offset {exc.start}{hint}") from None


def _yaml_problem(exc: Exception) -> tuple[str, str]:
    """(``line N``, problem) of a PyYAML error."""
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    where = f"line {mark.line + 1}" if mark is not None else ""
    problem = getattr(exc, "problem", None)
    if problem is None and hasattr(exc, "reason"):  # ReaderError: a character YAML forbids
        problem = f"{exc.reason} (character #x{getattr(exc, 'character', 0):04x} at " \
                  f"position {getattr(exc, 'position', '?')})"
    if problem is None:
        problem = (str(exc).splitlines() or [type(exc).__name__])[0]
    return where, f"invalid YAML: {problem}"


def _loader_class() -> type:
    return getattr(yaml, "CSafeLoader", None) or yaml.SafeLoader  # libyaml when installed


def _check_nodes(root: yaml.Node, source: str) -> None:
    """Bound the document once aliases are expanded (depth, node count, no cycles), then check
    that every mapping key is text and appears once (with the field path of the mapping)."""
    size: dict[int, int] = {}
    depth: dict[int, int] = {}
    open_nodes: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]

    def children(node: yaml.Node) -> list[yaml.Node]:
        if isinstance(node, yaml.MappingNode):
            return [n for pair in node.value for n in pair]
        if isinstance(node, yaml.SequenceNode):
            return list(node.value)
        return []

    while stack:
        node, done = stack.pop()
        key = id(node)
        line = f"line {node.start_mark.line + 1}"
        if done:
            kids = children(node)
            size[key] = 1 + sum(size[id(c)] for c in kids)
            depth[key] = 1 + max((depth[id(c)] for c in kids), default=0)
            open_nodes.discard(key)
            if size[key] > MAX_YAML_NODES:
                raise MissionError(source, line, f"more than {MAX_YAML_NODES:,} YAML nodes "
                                   "once aliases are expanded")
            if depth[key] > MAX_YAML_DEPTH + 1:
                raise MissionError(source, line, f"nested more than {MAX_YAML_DEPTH} levels "
                                   "once aliases are expanded")
            continue
        if key in size:
            continue
        if key in open_nodes:
            raise MissionError(source, line, "invalid YAML: an alias refers to a node that "
                               "contains it (a recursive structure)")
        open_nodes.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in children(node) if id(c) not in size)

    seen: set[int] = set()
    queue: deque[tuple[yaml.Node, str]] = deque([(root, "")])
    while queue:
        node, path = queue.popleft()
        if id(node) in seen:
            continue
        seen.add(id(node))
        if isinstance(node, yaml.SequenceNode):
            queue.extend((c, f"{path}[{i}]") for i, c in enumerate(node.value))
        elif isinstance(node, yaml.MappingNode):
            first: dict[str, str] = {}
            for k, v in node.value:
                if k.tag == "tag:yaml.org,2002:merge":
                    queue.append((v, path))
                    continue
                if not isinstance(k, yaml.ScalarNode):
                    raise MissionError(source, path or f"line {k.start_mark.line + 1}",
                                       f"line {k.start_mark.line + 1}: a key must be text, "
                                       "not a list or mapping")
                child = f"{path}.{k.value}" if path else str(k.value)
                at = f"{k.start_mark.line + 1}:{k.start_mark.column + 1}"
                if k.value in first:
                    raise MissionError(source, child, f"duplicate key {k.value!r} at line:column "
                                       f"{at}, first at {first[k.value]} (YAML would keep only "
                                       "the last)")
                first[k.value] = at
                queue.append((v, child))


def parse_mission_yaml(text: str, source: str = "<mission>") -> Any:
    """Parse mission YAML text safely: one document, bounded depth (checked on the event stream
    before anything is built, so no recursion), bounded expanded size, no duplicate keys.
    Raises :class:`MissionError` (one line)."""
    loader_class = _loader_class()
    level = 0
    try:
        for event in yaml.parse(text, Loader=loader_class):
            if isinstance(event, yaml.CollectionStartEvent):
                level += 1
                if level > MAX_YAML_DEPTH:
                    raise MissionError(source, f"line {event.start_mark.line + 1}",
                                       f"nested more than {MAX_YAML_DEPTH} levels")
            elif isinstance(event, yaml.CollectionEndEvent):
                level -= 1
    except yaml.YAMLError as exc:
        raise MissionError(source, *_yaml_problem(exc)) from None
    loader = loader_class(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_nodes(node, source)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise MissionError(source, *_yaml_problem(exc)) from None
    except (ValueError, TypeError, OverflowError) as exc:  # e.g. !!timestamp 2025-13-45
        if isinstance(exc, MissionError):
            raise
        text = str(exc).split(";")[0]  # int("9" * 5000): drop the hint about sys.set_int_...
        raise MissionError(source, "", f"invalid YAML value: {text}") from None
    finally:
        loader.dispose()


def _absolute_key_paths(mission: Mission, folder: Path) -> Mission:
    vehicles = []
    changed = False
    for v in mission.vehicles:
        if v.signing_key is not None:
            key = Path(v.signing_key).expanduser()
            if not key.is_absolute():
                key = folder / key
            if str(key) != v.signing_key:
                v = v.model_copy(update={"signing_key": str(key)})
                changed = True
        vehicles.append(v)
    return mission.model_copy(update={"vehicles": tuple(vehicles)}) if changed else mission


def _read_file(path: Path, source: str) -> bytes:
    """The bytes of a regular file of at most MAX_MISSION_BYTES
    (:func:`planning.files.read_bounded`: never blocking on a FIFO, never opening a device)."""
    try:
        return read_bounded(path, MAX_MISSION_BYTES, what="mission file")
    except FileProblem as exc:
        raise MissionError(source, "", exc.problem) from None


def load_mission(path: str | Path, *, plannable: bool = True) -> Mission:
    """Read and validate a YAML mission file (see the module docstring for every rule).

    ``plannable``: also refuse a mission the planner could not hold in memory here
    (:func:`check_plannable`). Relative ``signing_key`` paths become absolute, from the file's
    folder. Raises :class:`MissionError` with one line ``FILE: field: problem``."""
    path = Path(path)
    source = str(path)
    text = _decode(_read_file(path, source), source)
    data = parse_mission_yaml(text, source)
    mission = _absolute_key_paths(mission_from_dict(data, source), path.absolute().parent)
    if plannable:
        check_plannable(mission, source)
    return mission


SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"


def builtin_scenario(name: str = "wind_turbine") -> Path:
    """Path of a scenario shipped with stlfleet (``scenarios/<name>.yaml``)."""
    path = SCENARIO_DIR / f"{name}.yaml"
    if not path.exists():
        available = sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))
        raise MissionError(str(path), "", f"no built-in scenario {name!r}; have {available}")
    return path
