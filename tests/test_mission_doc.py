"""docs/mission.md and ``executor schema`` are generated from the mission models and kept in
step with them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from planning.mission import Mission
from planning.mission.doc import main, mission_markdown, mission_schema, schema_text

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "mission.md"


def _fields(model) -> dict[str, object]:
    out = {}
    for name, info in model.model_fields.items():
        out[f"{model.__name__}.{name}"] = info
        ann = info.annotation
        for arg in getattr(ann, "__args__", ()) + (ann,):
            for inner in getattr(arg, "__args__", ()) + (arg,):
                if isinstance(inner, type) and issubclass(inner, Mission.__mro__[1]) and \
                        inner is not model and f"{inner.__name__}." not in str(out.keys()):
                    out.update(_fields(inner))
    return out


def test_docs_mission_md_is_the_generated_reference():
    """Regenerate and compare: edit planning/mission/models.py, then run
    ``python -m planning.mission.doc --write docs/mission.md``."""
    assert DOC.read_text(encoding="utf-8") == mission_markdown()
    assert main(["--check", str(DOC)]) == 0


def test_every_field_is_documented_with_its_unit_and_default():
    text = mission_markdown()
    fields = _fields(Mission)
    assert len(fields) > 50
    for key, info in fields.items():
        model, name = key.split(".")
        assert info.description, f"{key} has no description"
        section = text.split(f"\n## {model}\n", 1)[1].split("\n## ", 1)[0]
        row = next((line for line in section.splitlines() if line.startswith(f"| `{name}` |")),
                   None)
        assert row is not None, f"{key} missing from docs/mission.md"
        unit = (info.json_schema_extra or {}).get("unit")
        if unit:
            assert f"| {unit} |" in row
    assert "| `yaw_rate` | number | rad/s | `1.0472` | > 0 |" in text  # 60°/s
    assert "```yaml" in text and "vehicles:" in text  # the example


def test_the_schema_is_the_models_and_executor_schema_prints_it(tmp_path):
    schema = mission_schema()
    assert schema["$schema"].endswith("2020-12/schema")
    assert set(schema["properties"]) == set(Mission.model_fields)
    assert schema["$defs"]["Limits"]["properties"]["yaw_rate"]["unit"] == "rad/s"
    shorthand = schema["$defs"]["AxisLimits"]["anyOf"]
    assert {"type": "number"}.items() <= shorthand[1].items()  # `velocity: 1.0` is accepted
    out = subprocess.run([sys.executable, "-m", "executor", "schema"], capture_output=True,
                         text=True, cwd=ROOT, check=True, timeout=120)
    assert out.stdout == schema_text()
    assert json.loads(out.stdout) == json.loads(json.dumps(schema))
    target = tmp_path / "mission.schema.json"
    written = subprocess.run([sys.executable, "-m", "executor", "schema", "-o", str(target)],
                             capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert written.returncode == 0 and target.read_text() == schema_text()
    bad = subprocess.run([sys.executable, "-m", "executor", "schema", "-o", "/proc/x/y"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("name", ["wind_turbine", "wind_turbine_6", "wind_turbine_full"])
def test_the_shipped_scenarios_use_only_documented_keys(name):
    """A light check of the schema against real files: every key of the scenarios is a property
    the schema names (the models forbid unknown keys, so the schema must know them all)."""
    import yaml

    schema = mission_schema()
    defs = schema["$defs"]
    data = yaml.safe_load((ROOT / "scenarios" / f"{name}.yaml").read_text())

    def props(node):
        if "$ref" in node:
            return props(defs[node["$ref"].rsplit("/", 1)[1]])
        for alt in node.get("anyOf", []):
            found = props(alt)
            if found:
                return found
        return node.get("properties")

    def walk(value, node, where):
        if isinstance(value, dict):
            known = props(node)
            assert known is not None, where
            for key, item in value.items():
                assert key in known, f"{where}.{key} is not in the schema"
                walk(item, known[key], f"{where}.{key}")
        elif isinstance(value, list):
            items = node.get("items") or next((a.get("items") for a in node.get("anyOf", [])
                                               if "items" in a), None)
            for i, item in enumerate(value):
                if items:
                    walk(item, items, f"{where}[{i}]")

    walk(data, schema, name)
