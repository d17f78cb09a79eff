"""Mission files: the built-in scenarios load; bad files fail with one line naming the field.

One regression test per case of a bad mission file: inf/NaN, huge horizons, tiny ts, deep
nesting, undecodable bytes, FIFOs and devices, the size limit, duplicate keys, bad ids, bad URL
schemes, headings in degrees, a start on the workspace floor; and the vehicle fields (signing
key, drag feed-forward, home tolerance). The same cases run through the CLI in ``tests/inputs/``.
"""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import planning.mission.loading as mission_loading
from planning.mission import (
    MAX_MISSION_BYTES,
    MAX_VEHICLE_SAMPLES,
    MissionError,
    builtin_scenario,
    check_plannable,
    load_mission,
    mission_from_dict,
    mission_to_dict,
    planner_memory_estimate,
    validate_vehicle_url,
)

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.yaml"))


@pytest.fixture(scope="module")
def raw() -> dict:
    return yaml.safe_load(builtin_scenario("wind_turbine").read_text())


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_builtin_scenarios_load(path: Path) -> None:
    mission = load_mission(path)
    assert mission.vehicles
    assert mission.timing.steps * mission.ts == pytest.approx(mission.horizon)


def test_wind_turbine_matches_paper_table(raw: dict) -> None:
    m = mission_from_dict(raw)
    assert len(m.vehicles) == 3
    assert len(m.targets) == 9
    assert len(m.blades) == 1 and len(m.blades[0].sides) == 2
    assert (m.ts, m.horizon) == (0.05, 13.0)
    assert m.safety.separation == 1.0 and m.safety.replan_threshold == 1.0
    assert (m.planner.smoothing, m.planner.margin) == (10.0, 0.2)
    blade = m.blades[0]
    assert (blade.standoff, blade.margin, blade.sweep_time) == (2.5, 1.0, 1.5)
    assert all(t.dwell == 1.0 for t in m.targets)
    for v in m.vehicles:
        assert v.limits.velocity.max == (1.0, 0.7, 1.0)
        assert v.limits.acceleration.max == (1.0, 0.7, 1.0)
        assert v.replan_limits.velocity.max == (2.0, 2.0, 2.0)
        assert v.replan_limits.acceleration.max == (5.0, 5.0, 5.0)
    w = m.weights
    assert w is not None
    assert (w.tr, w.bla, w.ws, w.hm, w.obs, w.dis) == (1, 1, 2, 1, 4, 3)
    # Coordination is needed: no drone may serve every task.
    tasks = [*m.targets, *m.blades]
    assert all(not all(v.can_serve(t.requires) for t in tasks) for v in m.vehicles)


def test_round_trip_through_plain_data(raw: dict) -> None:
    m = mission_from_dict(raw)
    assert mission_from_dict(mission_to_dict(m)) == m


def _broken(raw: dict, edit) -> dict:
    data = copy.deepcopy(raw)
    edit(data)
    return data


CASES = [
    ("unknown key", lambda d: d["vehicles"][0].update(colour="red"),
     "vehicles[0].colour", "unknown key"),
    ("negative ts", lambda d: d["timing"].update(ts=-0.05), "timing.ts", "greater than 0"),
    ("limit sign", lambda d: d["vehicles"][1]["limits"].update(
        velocity={"min": [1, -1, -1], "max": [1, 1, 1]}),
     "vehicles[1].limits.velocity", "min[0]=1.0 must be negative"),
    ("target outside", lambda d: d["targets"][2].update(max=[50.0, 0.5, 4.0]),
     "targets[2] (T3)", "not inside the workspace"),
    ("home in obstacle", lambda d: d["vehicles"][0].update(
        start=[0.0, 0.0, 1.0], home={"min": [-0.5, -0.5, 0.0], "max": [0.5, 0.5, 2.0]}),
     "vehicles[0].start", "inside obstacle 'tower'"),
    ("unreachable capability", lambda d: d["targets"][0].update(requires=["thermal"]),
     "targets[0].requires", "unreachable"),
    ("inverted box", lambda d: d["obstacles"][0].update(min=[1.0, -0.3, 0.0]),
     "obstacles[0]", "must be below"),
    ("start outside home", lambda d: d["vehicles"][2].update(start=[3.5, -3.0, 1.0]),
     "vehicles[2].start", "not inside the home box"),
    ("horizon not multiple", lambda d: d["timing"].update(horizon=13.01),
     "timing", "whole number"),
    # numbers
    ("horizon inf", lambda d: d["timing"].update(horizon=math.inf),
     "timing.horizon", "not a finite number"),
    ("horizon 1e308", lambda d: d["timing"].update(horizon=1e308),
     "timing", "infinitely many samples per vehicle"),
    ("horizon 100000", lambda d: d["timing"].update(horizon=100000.0),
     "timing", f"more than the {MAX_VEHICLE_SAMPLES:,}"),
    ("ts 1e-6", lambda d: d["timing"].update(ts=1e-6), "timing.ts", "0.01 s <= ts < 0.5 s"),
    ("ts 0.5 (2 Hz)", lambda d: d["timing"].update(ts=0.5, horizon=13.0), "timing.ts", "2 Hz"),
    ("workspace inf", lambda d: d["world"]["workspace"].update(max=[math.inf, 3.5, 6.0]),
     "world.workspace.max[0]", "inf is not a finite number"),
    ("nan separation", lambda d: d["safety"].update(separation=math.nan),
     "safety.separation", "nan is not a finite number"),
    ("nan weight", lambda d: d["weights"].update(obs=math.nan), "weights.obs", "finite"),
    ("inf limit", lambda d: d["vehicles"][0]["limits"].update(velocity=[1.0, math.inf, 1.0]),
     "vehicles[0].limits.velocity", "inf is not a finite number"),
    ("limit of lists", lambda d: d["vehicles"][0]["limits"].update(velocity=[[1], [2], [3]]),
     "vehicles[0].limits.velocity", "[1] is not a number"),
    ("huge coordinate", lambda d: d["obstacles"][0].update(max=[1e300, 0.25, 3.0]),
     "obstacles[0].max[0]", "from world.origin"),
    ("dwell longer than horizon", lambda d: d["targets"][0].update(dwell=20.0),
     "targets[0].dwell", "does not fit in the horizon"),
    # ids and links
    ("vehicle id not a bus key", lambda d: d["vehicles"][0].update(id="uav/1*"),
     "vehicles[0].id", "not a valid vehicle id"),
    ("vehicle id too long", lambda d: d["vehicles"][0].update(id="u" * 33),
     "vehicles[0].id", "1-32 letters"),
    ("target id with a dot", lambda d: d["targets"][0].update(id="T.1"),
     "targets[0].id", "not a valid id"),
    ("duplicate side id", lambda d: d["blades"][0]["sides"][1].update(id="T1"),
     "blades[0].sides[1].id", "duplicate id 'T1'"),
    ("http url", lambda d: d["vehicles"][0].update(url="http://127.0.0.1:14540"),
     "vehicles[0].url", "scheme 'http' is not a vehicle link"),
    ("broken ipv6 url", lambda d: d["vehicles"][0].update(url="udpin://[::1:1"),
     "vehicles[0].url", "not a URL"),
    ("ipv4 out of range", lambda d: d["vehicles"][1].update(url="udpout://256.0.0.1:14550"),
     "vehicles[1].url", "256.0.0.1 is not an IPv4 address"),
    ("no port", lambda d: d["vehicles"][0].update(url="udpin://127.0.0.1"),
     "vehicles[0].url", "no port"),
    ("same link without sysid", lambda d: d["vehicles"][1].update(url=d["vehicles"][0]["url"]),
     "vehicles[1].url", "distinct sysid"),
    # angles
    ("heading in degrees", lambda d: d["targets"][0].update(heading=90.0),
     "targets[0].heading", "radians"),
    ("heading 2π", lambda d: d["targets"][0].update(heading=2 * math.pi),
     "targets[0].heading", "[0, 2π)"),
    # the start: strictly inside the workspace (decided and documented in planning/mission.py)
    ("start on the floor", lambda d: d["vehicles"][0].update(start=[-1.2, 2.2, 0.0]),
     "vehicles[0].start", "z = 0 is on the workspace floor (world.workspace.min[2] = 0)"),
    ("start on the east face", lambda d: (
        d["world"]["workspace"].update(max=[1.2, 3.5, 6.0]),
        d["blades"].clear(), d["targets"].clear()),
     "vehicles[1].start", "x = 1.2 is on the workspace east face"),
    # vehicle fields: signing key, drag feed-forward, home tolerance
    ("signing key is a secret", lambda d: d["vehicles"][0].update(signing_key="ab" * 32),
     "vehicles[0].signing_key", "secret key, not the path"),
    ("signing key empty", lambda d: d["vehicles"][0].update(signing_key=" "),
     "vehicles[0].signing_key", "path of a key file"),
    ("negative drag", lambda d: d["vehicles"][0].update(drag_feedforward=-0.1),
     "vehicles[0].drag_feedforward", "greater than or equal to 0"),
    ("nan drag", lambda d: d["vehicles"][0].update(drag_feedforward=math.nan),
     "vehicles[0].drag_feedforward", "finite"),
    ("home tolerance negative", lambda d: d["vehicles"][2].update(home_tolerance=-1.0),
     "vehicles[2].home_tolerance", "greater than or equal to 0"),
    ("too many vehicles", lambda d: d.update(vehicles=d["vehicles"] * 40),
     "vehicles", "at most 100"),
]


@pytest.mark.parametrize(("name", "edit", "field", "problem"), CASES, ids=[c[0] for c in CASES])
def test_bad_mission_names_field(raw: dict, name: str, edit, field: str, problem: str) -> None:
    with pytest.raises(MissionError) as info:
        mission_from_dict(_broken(raw, edit), "m.yaml")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"m.yaml: {field}"), message
    assert problem in message


def test_invalid_yaml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nworld: [unclosed\n")
    with pytest.raises(MissionError, match=r"bad\.yaml: line \d+: invalid YAML"):
        load_mission(bad)
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(tmp_path / "nope.yaml")


def test_cli_bad_mission_exits_2(tmp_path: Path, raw: dict) -> None:
    """The plan command reports a bad mission on one line of stderr with exit code 2."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_broken(raw, lambda d: d["targets"][0].update(dwell=-1))))
    out = tmp_path / "plan.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "executor", "plan", str(bad), "-o", str(out)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert "bad.yaml: targets[0].dwell" in lines[0]
    assert not out.exists()


# ---- the start: what the validator says ---------------------------------------------------------


def test_start_on_the_floor_message_says_what_to_change(raw: dict) -> None:
    data = _broken(raw, lambda d: d["vehicles"][1].update(start=[1.2, 2.2, 0.0]))
    with pytest.raises(MissionError) as info:
        mission_from_dict(data, "m.yaml")
    msg = str(info.value)
    assert msg.startswith("m.yaml: vehicles[1].start: z = 0 is on the workspace floor")
    assert "ws.uav2" in msg and "give a start z above 0" in msg


# ---- the vehicle fields -------------------------------------------------------------------------


def test_new_vehicle_fields_default_and_round_trip(raw: dict) -> None:
    # the built-in scenario sets drag_feedforward; the defaults are those of an entry without it
    m = mission_from_dict(_broken(raw, lambda d: [v.pop("drag_feedforward", None)
                                                  for v in d["vehicles"]]))
    v = m.vehicles[0]
    assert (v.signing_key, v.drag_feedforward, v.home_tolerance) == (None, None, 0.5)
    data = _broken(raw, lambda d: d["vehicles"][0].update(
        signing_key="/keys/uav1.key", drag_feedforward=1.0, home_tolerance=0.8))
    m2 = mission_from_dict(data)
    assert (m2.vehicles[0].signing_key, m2.vehicles[0].drag_feedforward,
            m2.vehicles[0].home_tolerance) == ("/keys/uav1.key", 1.0, 0.8)
    assert mission_from_dict(mission_to_dict(m2)) == m2


def test_relative_signing_key_is_taken_from_the_mission_folder(tmp_path: Path, raw: dict) -> None:
    data = _broken(raw, lambda d: (d["vehicles"][0].update(signing_key="keys/uav1.key"),
                                   d["vehicles"][1].update(signing_key="~/uav2.key")))
    path = tmp_path / "sub" / "m.yaml"
    path.parent.mkdir()
    path.write_text(yaml.safe_dump(data))
    m = load_mission(path)
    assert m.vehicles[0].signing_key == str(tmp_path / "sub" / "keys" / "uav1.key")
    assert m.vehicles[1].signing_key == str(Path("~/uav2.key").expanduser())
    assert m.vehicles[2].signing_key is None


@pytest.mark.parametrize("url", [
    "udpin://127.0.0.1:14540", "udp://0.0.0.0:14550", "udpout://10.0.0.2:14550",
    "tcp://localhost:5760", "tcpin://0.0.0.0:5760", "serial:///dev/ttyUSB0:57600",
    "serial:///dev/ttyACM0?baud=115200", "tcp://sitl-host.example:5762",
])
def test_vehicle_urls_accepted(url: str) -> None:
    assert validate_vehicle_url(url) == url


@pytest.mark.parametrize(("url", "problem"), [
    ("http://127.0.0.1:80", "not a vehicle link"), ("udpin:127.0.0.1:14540", "SCHEME://"),
    ("udpin://[::1]:14540", "IPv6"), ("udpin://127.0.0.1:0", "no port"),
    ("udpin://127.0.0.1:99999", "1..65535"), ("tcp://a b:1", "no spaces"),
    ("tcp://user@host:5760", "no user"), ("udpin://127.0.0.1:14540/x", "unexpected path"),
    ("serial://", "no serial device"), ("serial:///dev/ttyUSB0:fast", "baud rate"),
    ("tcp://-bad-:5760", "not a valid host name"), ("", "empty"),
])
def test_vehicle_urls_refused(url: str, problem: str) -> None:
    with pytest.raises(ValueError) as info:
        validate_vehicle_url(url)
    assert problem in str(info.value) and "\n" not in str(info.value)


# ---- reading the file ---------------------------------------------------------------------------


def _load_error(path: Path) -> str:
    with pytest.raises(MissionError) as info:
        load_mission(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path)), message
    return message


def _scenario_text() -> str:
    return builtin_scenario("wind_turbine").read_text()


@pytest.mark.parametrize("python_loader", [False, True], ids=["libyaml", "pure-python"])
def test_deep_nesting_is_refused_without_recursion(tmp_path: Path, monkeypatch,
                                                   python_loader: bool) -> None:
    if python_loader:
        monkeypatch.setattr(mission_loading, "_loader_class", lambda: yaml.SafeLoader)
    for name, text in (("flow", "name: x\nworld: " + "[" * 100_000 + "]" * 100_000 + "\n"),
                       ("block", "".join("  " * i + "k:\n" for i in range(200))),
                       ("mapping", "a: " + "{b: " * 500 + "1" + "}" * 500 + "\n")):
        path = tmp_path / f"{name}.yaml"
        path.write_text(text)
        message = _load_error(path)
        assert "nest" in message, message


def test_aliases_cannot_explode_or_recurse(tmp_path: Path) -> None:
    bomb = "a: &a [" + ",".join(["x"] * 10) + "]\n" + "".join(
        f"{c}: &{c} [" + ",".join([f"*{p}"] * 10) + "]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)) + "name: *i\n"
    path = tmp_path / "bomb.yaml"
    path.write_text(bomb)
    assert "YAML nodes once aliases are expanded" in _load_error(path)
    path.write_text("name: &a [*a]\n")
    assert "recursive" in _load_error(path)


def test_merge_keys_and_anchors_still_work(tmp_path: Path) -> None:
    text = _scenario_text().replace(
        "    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}\n",
        "    limits: &paper {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}\n", 1)
    text = text.replace("timing: {ts: 0.05,", "defaults: &t {ts: 0.1}\ntiming: {<<: *t, ts: 0.05,")
    path = tmp_path / "m.yaml"
    path.write_text(text)
    assert "defaults: unknown key" in _load_error(path)  # the merge itself is fine
    path.write_text(text.replace("defaults: &t {ts: 0.1}\ntiming: {<<: *t, ", "timing: {"))
    assert load_mission(path).timing.ts == 0.05


@pytest.mark.parametrize(("edit", "field"), [
    (lambda t: t.replace("timing: {ts: 0.05,", "timing: {ts: 0.05, ts: 0.1,"), "timing.ts"),
    (lambda t: t.replace("name: wind_turbine\n", "name: wind_turbine\nname: other\n"), "name"),
    (lambda t: t.replace("    autopilot: px4\n", "    autopilot: px4\n    autopilot: ardupilot\n",
                         1), "vehicles[0].autopilot"),
])
def test_duplicate_keys_are_errors_naming_the_key(tmp_path: Path, edit, field: str) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text(edit(_scenario_text()))
    message = _load_error(path)
    assert message.startswith(f"{path}: {field}: duplicate key"), message


@pytest.mark.parametrize(("name", "data", "problem"), [
    ("random", os.urandom(4096) + b"\xff", "not UTF-8 text"),
    ("latin1", "name: café\n".encode("latin-1"), "not UTF-8 text: byte 0xe9"),
    ("utf16-bom", "name: x\n".encode("utf-16"), "UTF-16 text"),
    ("utf16-le", _scenario_text().encode("utf-16-le"), "UTF-16"),
    ("nul", b"name: a\x00b\n", "control characters"),
    ("empty", b"", "empty"),
    ("list", b"- 1\n- 2\n", "must be a YAML mapping"),
    ("two documents", b"name: a\n---\nname: b\n", "another document"),
    ("complex key", b"? [a, b]\n: 1\n", "a key must be text"),
    ("bad timestamp", b"name: x\ndescription: 2025-13-45\n", "invalid YAML value"),
    ("huge integer", b"name: x\ntiming: {ts: " + b"9" * 5000 + b"}\n", "4300 digits"),
])
def test_undecodable_or_odd_files(tmp_path: Path, name: str, data: bytes, problem: str) -> None:
    path = tmp_path / "m.yaml"
    path.write_bytes(data)
    message = _load_error(path)
    assert problem in message, message
    assert "sys.set_int_max_str_digits" not in message


def test_non_regular_files_are_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    result: list[str] = []
    worker = threading.Thread(target=lambda: result.append(_load_error(fifo)), daemon=True)
    worker.start()
    worker.join(timeout=60)  # a blocked open never returns; 60 s is only the give-up
    assert not worker.is_alive(), "load_mission blocked on a FIFO"
    assert "not a regular file" in result[0]
    assert "is a directory" in _load_error(tmp_path)
    assert "not a regular file" in _load_error(Path("/dev/zero"))
    assert "no such file" in _load_error(tmp_path / "nope.yaml")


def test_size_limit(tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    with big.open("wb") as f:  # sparse: 50 MB without writing them
        f.truncate(50 * 1024 * 1024)
    message = _load_error(big)
    assert f"at most {MAX_MISSION_BYTES:,} bytes" in message and "52,428,800 bytes" in message


# ---- the planner's memory -----------------------------------------------------------------------


def test_planner_memory_estimate_covers_the_measurement(raw: dict) -> None:
    """tests/inputs/planner_memory.py measured a 326 MiB peak for the paper scenario and 865 MiB
    at 1041 samples: the estimate is above both and not wildly above."""
    m = mission_from_dict(raw)
    assert 326 << 20 <= planner_memory_estimate(m) <= 1.2 * (326 << 20)
    longer = mission_from_dict(_broken(raw, lambda d: d["timing"].update(ts=0.025, horizon=26.0)))
    assert 865 << 20 <= planner_memory_estimate(longer) <= 1.2 * (865 << 20)


def test_unplannable_mission_is_refused_with_the_figures(tmp_path: Path, raw: dict) -> None:
    data = _broken(raw, lambda d: d["timing"].update(horizon=3000.0))
    m = mission_from_dict(data, "m.yaml")  # valid as a mission (a flight log may be this long)
    with pytest.raises(MissionError) as info:
        check_plannable(m, "m.yaml", limit=(8 << 30, "8.0 GiB"))
    message = str(info.value)
    assert message.startswith("m.yaml: timing: planning 3 vehicles × 60,001 samples would need "
                              "about ")
    assert "GiB of memory, more than 8.0 GiB" in message
    path = tmp_path / "long.yaml"
    path.write_text(yaml.safe_dump(data))
    assert load_mission(path, plannable=False).timing.steps == 60000


# ---- nothing crashes ----------------------------------------------------------------------------

_ODD_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-10**30, max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
    st.lists(st.floats(allow_nan=True), max_size=4), st.just([[1], [2], [3]]),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
)


def _leaves(data, path=()):
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _leaves(v, (*path, i))
    yield path


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_any_mutation_is_a_mission_error_or_a_mission(raw: dict, data) -> None:
    """Replace up to three random parts of the scenario by values of random types: the result
    is a valid Mission or one MissionError line, never another exception."""
    mutated = copy.deepcopy(raw)
    paths = list(_leaves(mutated))
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        if not path:
            continue
        parent = mutated
        try:
            for part in path[:-1]:
                parent = parent[part]
            parent[path[-1]] = data.draw(_ODD_VALUES)
        except (KeyError, IndexError, TypeError):
            continue
    try:
        mission_from_dict(mutated, "m.yaml")
    except MissionError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("m.yaml")
