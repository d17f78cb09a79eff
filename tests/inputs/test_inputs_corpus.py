"""Every bad input of issue 12 through the real CLI: exit 2, one line naming the file or option
and the field, no traceback, bounded time and memory, nothing half-written (see inputs_corpus).

One test function per command, parametrised by case; the cases of a command run in parallel
subprocesses the first time one of them is asked for. Cases for commands owned by other helpers
fail until their work is merged; each case's id says what it checks.
"""

from __future__ import annotations

import pytest
from inputs_corpus import GROUPS, Inputs, Result, build_inputs, case_ids, run_cases


@pytest.fixture(scope="session")
def inputs(tmp_path_factory) -> Inputs:
    return build_inputs(tmp_path_factory.mktemp("corpus"))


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
    return pytest.mark.parametrize("case_id", case_ids(group))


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
