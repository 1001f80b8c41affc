"""host/'s public signatures name their types: the count of those with ``Any`` only goes down.

A public function or method (its name not starting with ``_``) whose parameters or return
annotation mention ``Any`` is counted; the ceiling is what was left when the count was last
lowered. Lower it when you type one; never raise it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import host

CEILING = 1


def _with_any(root: Path) -> list[str]:
    found = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            if node.name.startswith("_"):
                continue
            signature = ast.unparse(node.args)
            if node.returns is not None:
                signature += " -> " + ast.unparse(node.returns)
            if "Any" in signature:
                found.append(f"{path.relative_to(root.parent)}:{node.lineno} {node.name}")
    return found


def test_public_signatures_with_any_do_not_grow() -> None:
    offenders = _with_any(Path(host.__file__).parent)
    assert len(offenders) <= CEILING, (
        f"{len(offenders)} public signatures in host/ mention Any (ceiling {CEILING}):\n"
        + "\n".join(offenders)
    )


def test_the_count_sees_what_it_should(tmp_path: Path) -> None:
    src = "from typing import Any\ndef f(x: Any) -> int: ...\ndef _g(x: Any) -> Any: ...\n"
    src += "class C:\n    def m(self) -> dict[str, Any]: ...\n    def n(self) -> int: ...\n"
    (tmp_path / "host").mkdir()
    (tmp_path / "host" / "probe.py").write_text(src)
    assert [o.split()[1] for o in _with_any(tmp_path / "host")] == ["f", "m"]


def test_scenario_changes_names_every_field_of_scenario() -> None:
    """Scenario.replace's typed keywords (ScenarioChanges) are the dataclass's fields."""
    import dataclasses

    from host.scenarios.scenario import Scenario, ScenarioChanges

    fields = {f.name for f in dataclasses.fields(Scenario)}
    assert set(ScenarioChanges.__optional_keys__) == fields
