"""Every bad input of issue 12 through the real CLI: exit 2, one line naming the file or option
and the field, no traceback, bounded time and memory, nothing half-written (see inputs_corpus).

One test function per command, parametrised by case; the cases of a command run in parallel
subprocesses the first time one of them is asked for. Cases for commands owned by other helpers
fail until their work is merged; each case's id says what it checks.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from inputs_corpus import Case, Inputs, Result, build_inputs, run_cases


@pytest.fixture(scope="session")
def inputs(tmp_path_factory) -> Inputs:
    return build_inputs(tmp_path_factory.mktemp("corpus"))


def mission_cases(inp: Inputs, command: list[str], out: Path | None = None,
                  extra: list[str] | None = None) -> list[Case]:
    """The mission-file cases of issue 12, for a command that reads a mission file."""
    extra = extra or []
    outputs = [out] if out is not None else []

    def case(name: str, file: str, *names: str) -> Case:
        path = inp[file]
        return Case(f"mission-{name}", [*command, str(path), *extra], [str(path), *names],
                    outputs)

    return [
        case("horizon-inf", "horizon-inf.yaml", "timing.horizon", "finite"),
        case("horizon-1e308", "horizon-1e308.yaml", "timing", "samples"),
        case("horizon-100000", "horizon-100000.yaml", "timing", "2,000,001"),
        case("horizon-3000-memory", "horizon-3000.yaml", "timing", "memory", "GiB"),
        case("ts-1e-6", "ts-1e-6.yaml", "timing.ts"),
        case("deep-nesting", "deep.yaml", "line", "nest"),
        case("deep-mapping", "deep-map.yaml", "nest"),
        case("random-bytes", "random.yaml", "UTF-8"),
        case("invalid-utf8", "latin1.yaml", "UTF-8"),
        case("utf16", "utf16.yaml", "UTF-16"),
        case("utf16-no-bom", "utf16-nobom.yaml", "UTF-8"),
        case("nul-byte", "nul.yaml", "character"),
        case("fifo", "fifo.yaml", "not a regular file"),
        case("directory", "a-dir", "directory"),
        case("size-50MB", "big.yaml", "bytes", "1 MiB"),
        case("duplicate-key", "dup-key.yaml", "timing.ts", "duplicate key"),
        case("duplicate-top-key", "dup-key-top.yaml", "name", "duplicate key"),
        case("workspace-inf", "ws-inf.yaml", "world.workspace.max[0]", "finite"),
        case("nan", "nan.yaml", "safety.separation", "finite"),
        case("vehicle-id", "bad-id.yaml", "vehicles[0].id", "uav/1*"),
        case("http-url", "http-url.yaml", "vehicles[0].url", "http"),
        case("broken-ipv6-url", "ipv6-url.yaml", "vehicles[0].url"),
        case("heading-degrees", "heading-90.yaml", "targets[0].heading", "radians"),
        case("start-on-floor", "floor-start.yaml", "vehicles[0].start", "floor", "z"),
        case("secret-in-mission", "secret-in-mission.yaml", "vehicles[0].signing_key"),
        case("alias-bomb", "bomb.yaml", "aliases"),
        case("not-a-mapping", "not-a-mapping.yaml", "mapping"),
        case("empty", "empty.yaml", "empty"),
        Case("mission-missing", [*command, str(inp.root / "nope.yaml"), *extra],
             [str(inp.root / "nope.yaml"), "no such file"], outputs),
    ]


# ---- plan ---------------------------------------------------------------------------------------


def plan_cases(inp: Inputs) -> list[Case]:
    out = inp.out("plan.mcap")
    m = str(inp.mission)
    cases = mission_cases(inp, ["plan"], out, ["-o", str(out)])
    cases += [
        Case("output-missing-folder", ["plan", m, "-o", "/proc/nope/plan.mcap"],
             ["/proc/nope/plan.mcap"]),
        Case("output-is-directory", ["plan", m, "-o", str(inp["a-dir"])],
             [str(inp["a-dir"]), "directory"], [inp["a-dir"]]),
        Case("output-device", ["plan", m, "-o", str(inp["full"])], [str(inp["full"])],
             [inp["full"]]),
        Case("stop-at-nan", ["plan", m, "-o", str(out), "--stop-at", "nan"], ["--stop-at"],
             [out]),
        Case("stop-at-inf", ["plan", m, "-o", str(out), "--stop-at", "inf"], ["--stop-at"],
             [out]),
        Case("init-choice", ["plan", m, "-o", str(out), "--init", "bogus"], ["--init"], [out]),
        Case("weighted-and-unweighted", ["plan", m, "--weighted", "--unweighted"],
             ["--unweighted", "--weighted"]),
        Case("unknown-option", ["plan", m, "--bogus"], ["executor plan", "--bogus"]),
        Case("bad-mission-keeps-existing-output",
             ["plan", str(inp["nan.yaml"]), "-o", str(inp["existing.txt"])],
             [str(inp["nan.yaml"]), "safety.separation"], [inp["existing.txt"]]),
        Case("verbose-after-command", ["plan", str(inp["nan.yaml"]), "-v", "-o", str(out)],
             ["safety.separation"], [out]),
    ]
    return cases


# ---- analyze ------------------------------------------------------------------------------------


def analyze_cases(inp: Inputs) -> list[Case]:
    plots, html = inp.out("plots"), inp.out("report.html")
    f = str(inp.flight)
    return [
        Case("directory", ["analyze", str(inp["a-dir"])], [str(inp["a-dir"]), "directory"]),
        Case("fifo", ["analyze", str(inp["fifo.yaml"])],
             [str(inp["fifo.yaml"]), "not a regular file"]),
        Case("missing", ["analyze", str(inp.root / "nope.mcap")], ["nope.mcap", "no such file"]),
        Case("random-bytes", ["analyze", str(inp["random.yaml"]), "--plots", str(plots),
                              "--html", str(html)],
             [str(inp["random.yaml"]), "MCAP"], [plots, html]),
        Case("mcap-garbage", ["analyze", str(inp["mcap-garbage.mcap"])],
             [str(inp["mcap-garbage.mcap"])]),
        Case("empty-file", ["analyze", str(inp["empty.yaml"])], [str(inp["empty.yaml"])]),
        Case("plots-is-a-file", ["analyze", f, "--plots", str(inp["existing.txt"])],
             ["--plots", str(inp["existing.txt"])], [inp["existing.txt"]]),
        Case("html-missing-folder", ["analyze", f, "--html", "/proc/nope/report.html"],
             ["--html", "/proc/nope/report.html"]),
        Case("html-is-directory", ["analyze", f, "--html", str(inp["a-dir"])],
             ["--html", str(inp["a-dir"])], [inp["a-dir"]]),
        Case("time-runs-backwards", ["analyze", str(inp["flight-backwards.mcap"])],
             [str(inp["flight-backwards.mcap"]), "time"]),
        Case("nan-position", ["analyze", str(inp["flight-nan.mcap"])],
             [str(inp["flight-nan.mcap"]), "position"]),
        Case("plan-invalid-mission", ["analyze", str(inp["plan-http-url.mcap"])],
             [str(inp["plan-http-url.mcap"]), "vehicles[0].url"]),
        Case("plan-deep-json", ["analyze", str(inp["plan-deep-json.mcap"])],
             [str(inp["plan-deep-json.mcap"])]),
        Case("unknown-option", ["analyze", f, "--bogus"], ["executor analyze", "--bogus"]),
    ]


def analyze_controls(inp: Inputs) -> list[Case]:
    """Valid files: analysed (exit 0 or 1), never refused as bad input."""
    return [Case("control-flight", ["analyze", str(inp.flight)], [], control=True),
            Case("control-plan", ["analyze", str(inp.plan), "--json"], [], control=True)]


# ---- fly and dry-run ----------------------------------------------------------------------------


def flight_option_cases(inp: Inputs, command: str) -> list[Case]:
    """Options shared by fly and dry-run (executor/commands/fly.py add_flight_arguments)."""
    log = inp.out(f"{command}-flight.mcap")
    p = str(inp.plan)

    # a case accepted by mistake must not fly for long: fly gives up connecting after 1 s,
    # dry-run's mocks exit after 0.5 s of simulated time (neither changes what is checked)
    net = (["--connect-timeout", "1"] if command == "fly"
           else ["--mock-arg=--duration=0.5", "--connect-timeout", "1"])

    def case(name: str, args: list[str], *names: str) -> Case:
        return Case(name, [command, p, "--log", str(log), *net, *args], list(names), [log])

    return [
        case("min-battery-negative", ["--min-battery", "-5"], "--min-battery"),
        case("min-battery-500", ["--min-battery", "500"], "--min-battery"),
        case("max-loss-nan", ["--max-loss", "nan"], "--max-loss"),
        case("connect-timeout-negative", ["--connect-timeout", "-1"], "--connect-timeout"),
        case("connect-timeout-nan", ["--connect-timeout", "nan"], "--connect-timeout"),
        case("speedup-inf", ["--speedup", "inf"], "--speedup"),
        case("speedup-1e308", ["--speedup", "1e308"], "--speedup"),
        case("speedup-zero", ["--speedup", "0"], "--speedup"),
        case("lost-timeout-nan", ["--lost-timeout", "nan"], "--lost-timeout"),
        case("signing-key-missing", ["--signing-key", str(inp.root / "nope.key")],
             "--signing-key", "nope.key", "no such file"),
        case("signing-key-short", ["--signing-key", str(inp["short.key"])],
             str(inp["short.key"]), "64"),
        case("signing-key-not-hex", ["--signing-key", str(inp["nothex.key"])],
             str(inp["nothex.key"]), "hex"),
        case("unknown-option", ["--bogus"], f"executor {command}", "--bogus"),
        Case("log-is-directory", [command, p, "--log", str(inp["a-dir"])],
             ["--log", str(inp["a-dir"])], [inp["a-dir"]]),
        Case("log-missing-folder", [command, p, "--log", "/proc/nope/flight.mcap"],
             ["--log", "/proc/nope/flight.mcap"]),
        Case("log-device-full", [command, p, "--log", str(inp["full"])],
             ["--log", str(inp["full"])], [inp["full"]]),
        Case("plan-missing", [command, str(inp.root / "nope.mcap"), "--log", str(log)],
             ["nope.mcap", "no such file"], [log]),
        Case("plan-directory", [command, str(inp["a-dir"]), "--log", str(log)],
             [str(inp["a-dir"]), "directory"], [log]),
        Case("plan-fifo", [command, str(inp["fifo.yaml"]), "--log", str(log)],
             [str(inp["fifo.yaml"]), "not a regular file"], [log]),
        Case("plan-random-bytes", [command, str(inp["random.yaml"]), "--log", str(log)],
             [str(inp["random.yaml"]), "MCAP"], [log]),
        Case("plan-cut", [command, str(inp["plan-cut.mcap"]), "--log", str(log)],
             [str(inp["plan-cut.mcap"])], [log]),
        Case("plan-invalid-mission-url", [command, str(inp["plan-http-url.mcap"]), "--log",
                                          str(log)],
             [str(inp["plan-http-url.mcap"]), "vehicles[0].url", "http"], [log]),
        Case("plan-deep-json", [command, str(inp["plan-deep-json.mcap"]), "--log", str(log)],
             [str(inp["plan-deep-json.mcap"])], [log]),
        Case("plan-infeasible", [command, str(inp["plan-infeasible.mcap"]), "--log", str(log)],
             [str(inp["plan-infeasible.mcap"]), "feasible"], [log]),
        Case("plan-time-backwards", [command, str(inp["plan-backwards.mcap"]), "--log",
                                     str(log)],
             [str(inp["plan-backwards.mcap"]), "uav1"], [log]),
        Case("plan-outside-workspace", [command, str(inp["plan-outside.mcap"]), "--log",
                                        str(log)],
             [str(inp["plan-outside.mcap"]), "uav1", "workspace"], [log]),
        Case("plan-1e300", [command, str(inp["plan-1e300.mcap"]), "--log", str(log)],
             [str(inp["plan-1e300.mcap"]), "uav1"], [log]),
    ]


def fly_cases(inp: Inputs) -> list[Case]:
    log = inp.out("fly-connect.mcap")
    p = str(inp.plan)

    def connect(name: str, value: str, *names: str) -> Case:
        return Case(f"connect-{name}", ["fly", p, "--log", str(log), "--connect-timeout", "1",
                                          "--connect", value],
                    ["--connect", *names], [log])

    return flight_option_cases(inp, "fly") + [
        connect("broken-ipv6", "uav1=udpin://[::1:1", "uav1"),
        connect("http", "uav1=http://127.0.0.1:80", "http"),
        connect("unknown-vehicle", "uav9=udpin://127.0.0.1:14540", "uav9"),
        connect("no-equals", "udpin://127.0.0.1:14540", "ID=URL"),
        connect("bad-ipv4", "uav1=udpout://256.0.0.1:14550", "256.0.0.1"),
        connect("port-range", "uav1=udpin://127.0.0.1:70000", "uav1", "port"),
    ]


def dry_run_cases(inp: Inputs) -> list[Case]:
    log = inp.out("dry-run-mocks.mcap")
    p = str(inp.plan)

    net = ["--connect-timeout", "1"]

    def case(name: str, args: list[str], *names: str) -> Case:
        mocks = [] if name == "mock-arg-bogus" else ["--mock-arg=--duration=0.5"]
        return Case(name, ["dry-run", p, "--log", str(log), *net, *mocks, *args], list(names),
                    [log])

    return flight_option_cases(inp, "dry-run") + [
        case("faults-missing", ["--faults", str(inp.root / "nope.yaml")], "--faults",
             "nope.yaml"),
        case("faults-directory", ["--faults", str(inp["a-dir"])], "--faults",
             str(inp["a-dir"])),
        case("faults-fifo", ["--faults", str(inp["fifo.yaml"])], "--faults",
             str(inp["fifo.yaml"])),
        case("faults-garbage", ["--faults", str(inp["faults-garbage.yaml"])],
             str(inp["faults-garbage.yaml"])),
        case("faults-unknown-kind", ["--faults", f"uav1={inp['faults-unknown.yaml']}"],
             str(inp["faults-unknown.yaml"]), "meteor"),
        case("faults-unknown-vehicle", ["--faults", f"uav9={inp['faults-unknown.yaml']}"],
             "--faults", "uav9"),
        case("base-port-too-high", ["--base-port", "70000"], "--base-port"),
        case("base-port-privileged", ["--base-port", "80"], "--base-port"),
        case("mock-arg-bogus", ["--mock-arg=--bogus"], "--mock-arg", "--bogus"),
    ]


# ---- demo, sitl, bus, watch, keys ---------------------------------------------------------------


def demo_cases(inp: Inputs) -> list[Case]:
    out = inp.out("demo")
    return [
        Case("out-missing-folder", ["demo", "--out", "/proc/nope/demo"],
             ["--out", "/proc/nope/demo"]),
        Case("out-is-a-file", ["demo", "--out", str(inp["existing.txt"])],
             ["--out", str(inp["existing.txt"])], [inp["existing.txt"]]),
        Case("speedup-inf", ["demo", "--out", str(out), "--speedup", "inf"], ["--speedup"],
             [out]),
        Case("speedup-zero", ["demo", "--out", str(out), "--speedup", "0"], ["--speedup"],
             [out]),
        Case("speedup-1e308", ["demo", "--out", str(out), "--speedup", "1e308"], ["--speedup"],
             [out]),
        Case("scenario-unknown", ["demo", "--out", str(out), "--scenario", "nope"],
             ["nope", "scenario"], [out]),
        Case("base-port-too-high", ["demo", "--out", str(out), "--base-port", "70000"],
             ["--base-port"], [out]),
        Case("unknown-option", ["demo", "--bogus"], ["executor demo", "--bogus"]),
    ]


def sitl_cases(inp: Inputs) -> list[Case]:
    def case(name: str, args: list[str], *names: str) -> Case:
        return Case(name, ["sitl", *args], list(names))

    return [
        case("count-zero", ["--count", "0"], "--count"),
        case("count-huge", ["--count", "100000"], "--count"),
        case("count-text", ["--count", "three"], "--count"),
        case("speedup-1e308", ["--speedup", "1e308"], "--speedup"),
        case("speedup-inf", ["--speedup", "inf"], "--speedup"),
        case("speedup-zero", ["--speedup", "0"], "--speedup"),
        case("home-latitude", ["--home", "91,0,0"], "--home"),
        case("home-two-values", ["--home=-35.36,149.16"], "--home"),
        case("home-nan", ["--home", "nan,0,0"], "--home"),
        case("spacing-nan", ["--spacing", "nan"], "--spacing"),
        case("spacing-inf", ["--spacing", "inf"], "--spacing"),
        case("base-port-too-high", ["--base-port", "70000"], "--base-port"),
        case("base-port-no-room", ["--base-port", "65530", "--count", "3"], "--base-port"),
        case("faults-missing", ["--faults", str(inp.root / "nope.yaml")], "nope.yaml"),
        case("faults-garbage", ["--faults", str(inp["faults-garbage.yaml"])],
             str(inp["faults-garbage.yaml"])),
        case("faults-fifo", ["--faults", str(inp["fifo.yaml"])], str(inp["fifo.yaml"])),
        case("mission-invalid", ["--mission", str(inp["http-url.yaml"])],
             str(inp["http-url.yaml"]), "vehicles[0].url"),
        case("mission-fifo", ["--mission", str(inp["fifo.yaml"])], str(inp["fifo.yaml"]),
             "not a regular file"),
        case("signing-key-short", ["--signing-key", str(inp["short.key"])],
             str(inp["short.key"]), "64"),
        case("unknown-option", ["--bogus"], "executor sitl", "--bogus"),
    ]


def bus_cases(inp: Inputs) -> list[Case]:
    return [
        Case("listen-garbage", ["bus", "--listen", "garbage"], ["garbage"]),
        Case("listen-port-zero", ["bus", "--listen", "tcp/127.0.0.1:0"], ["--listen"]),
        Case("listen-port-range", ["bus", "--listen", "tcp/127.0.0.1:99999"], ["99999"]),
        Case("listen-broken-ipv6", ["bus", "--listen", "tcp/[::1:7447"], ["[::1:7447"]),
        Case("connect-garbage", ["bus", "--connect", "http://x"], ["http://x"]),
        Case("unknown-option", ["bus", "--bogus"], ["executor bus", "--bogus"]),
    ]


def watch_cases(inp: Inputs) -> list[Case]:
    quick = ["--once", "--duration", "1"]  # a case accepted by mistake ends by itself
    return [
        Case("duration-nan", ["watch", "--duration", "nan"], ["--duration"]),
        Case("duration-negative", ["watch", "--duration", "-1"], ["--duration"]),
        Case("duration-inf", ["watch", "--duration", "inf"], ["--duration"]),
        Case("events-negative", ["watch", *quick, "--events", "-1"], ["--events"]),
        Case("events-text", ["watch", *quick, "--events", "many"], ["--events"]),
        Case("bus-garbage", ["watch", *quick, "--bus", "garbage"], ["garbage"]),
        Case("mission-not-a-key", ["watch", *quick, "--mission", "a/b c"], ["--mission"]),
        Case("unknown-option", ["watch", "--bogus"], ["executor watch", "--bogus"]),
    ]


def keys_cases(inp: Inputs) -> list[Case]:
    existing = inp["existing.key"]
    return [
        Case("new-existing-file", ["keys", "new", str(existing)], [str(existing), "exists"],
             [existing]),
        Case("new-missing-folder", ["keys", "new", "/proc/nope/k.key"], ["/proc/nope/k.key"]),
        Case("new-directory", ["keys", "new", str(inp["a-dir"])], [str(inp["a-dir"])],
             [inp["a-dir"]]),
        Case("provision-http", ["keys", "provision", "--connect", "http://127.0.0.1:80",
                                "--key", str(existing)], ["--connect", "http"]),
        Case("provision-short-key", ["keys", "provision", "--connect",
                                     "udpin://127.0.0.1:14550", "--key", str(inp["short.key"])],
             [str(inp["short.key"]), "64"]),
        Case("provision-missing-key", ["keys", "provision", "--connect",
                                       "udpin://127.0.0.1:14550", "--key",
                                       str(inp.root / "nope.key")],
             ["nope.key", "no such file"]),
        Case("bus-existing-files", ["keys", "bus", str(inp["bus-keys"])],
             [str(inp["bus-keys"])], [inp["bus-keys"]]),
        Case("bus-missing-folder", ["keys", "bus", "/proc/nope/keys"], ["/proc/nope/keys"]),
    ]


def toplevel_cases(inp: Inputs) -> list[Case]:
    return [
        Case("unknown-command", ["nope"], ["executor", "nope"]),
        Case("unknown-option", ["--bogus"], ["executor", "--bogus"]),
        Case("verbose-then-unknown", ["-v", "nope"], ["nope"]),
    ]


GROUPS = {
    "toplevel": toplevel_cases, "plan": plan_cases, "analyze": analyze_cases,
    "analyze-controls": analyze_controls, "fly": fly_cases, "dry-run": dry_run_cases,
    "demo": demo_cases, "sitl": sitl_cases, "bus": bus_cases, "watch": watch_cases,
    "keys": keys_cases,
}


def _case_ids(group: str) -> list[str]:
    """Case ids without building inputs (the builders only format paths)."""
    dummy = Inputs(root=Path("/corpus"), mission=Path("/corpus/mission.yaml"),
                   plan=Path("/corpus/plan.mcap"), flight=Path("/corpus/flight.mcap"),
                   files=_AnyPath(Path("/corpus")))
    return [c.id for c in GROUPS[group](dummy)]


class _AnyPath(dict):
    def __init__(self, root: Path) -> None:
        super().__init__()
        self.root = root

    def __missing__(self, key: str) -> Path:
        return self.root / key


_results: dict[str, dict[str, Result]] = {}


def _result(group: str, case_id: str, inputs: Inputs) -> Result:
    if group not in _results:
        _results[group] = run_cases(GROUPS[group](inputs), inputs.root)
    return _results[group][case_id]


def _check(group: str, case_id: str, inputs: Inputs) -> None:
    result = _result(group, case_id, inputs)
    problems = result.problems()
    assert not problems, "; ".join(problems) + "\n" + result.describe()


def _params(group: str):
    return pytest.mark.parametrize("case_id", _case_ids(group))


@_params("toplevel")
def test_toplevel(inputs: Inputs, case_id: str) -> None:
    _check("toplevel", case_id, inputs)


@_params("plan")
def test_plan(inputs: Inputs, case_id: str) -> None:
    _check("plan", case_id, inputs)


@_params("analyze")
def test_analyze(inputs: Inputs, case_id: str) -> None:
    _check("analyze", case_id, inputs)


@_params("analyze-controls")
def test_analyze_controls(inputs: Inputs, case_id: str) -> None:
    _check("analyze-controls", case_id, inputs)


@_params("fly")
def test_fly(inputs: Inputs, case_id: str) -> None:
    _check("fly", case_id, inputs)


@_params("dry-run")
def test_dry_run(inputs: Inputs, case_id: str) -> None:
    _check("dry-run", case_id, inputs)


@_params("demo")
def test_demo(inputs: Inputs, case_id: str) -> None:
    _check("demo", case_id, inputs)


@_params("sitl")
def test_sitl(inputs: Inputs, case_id: str) -> None:
    _check("sitl", case_id, inputs)


@_params("bus")
def test_bus(inputs: Inputs, case_id: str) -> None:
    _check("bus", case_id, inputs)


@_params("watch")
def test_watch(inputs: Inputs, case_id: str) -> None:
    _check("watch", case_id, inputs)


@_params("keys")
def test_keys(inputs: Inputs, case_id: str) -> None:
    _check("keys", case_id, inputs)
