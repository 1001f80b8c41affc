"""The requirements a team keeps: a TOML file of ids, titles, sources and tags.

Tests name the requirements they cover with ``@pytest.mark.requirement("FW-SAFE-01")``;
the file says what each requirement is, so that the report can show every one of them,
the ones no test covers among them::

    [[requirement]]
    id = "FW-SAFE-01"
    title = "SAFE and 0 V within the feedback timeout"
    text = "After PLANT_FEEDBACK stops, the node reports SAFE and commands 0 V ..."
    source = "docs/firmware.md, State machine"
    tags = ["safety", "timeout"]

An id is letters, digits, ``-``, ``_`` and ``.``; each appears once.  :func:`load` refuses a
file that is not this, in one line naming the file and the entry.
"""

from __future__ import annotations

import fnmatch
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from host.base.errors import InputError
from host.base.jsonfile import FileTooLarge, read_bounded

ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
MAX_FILE_BYTES = 1 << 20
_KEYS = ("id", "title", "text", "source", "tags")


@dataclass(frozen=True)
class Requirement:
    id: str
    title: str = ""
    text: str = ""
    source: str = ""
    tags: tuple[str, ...] = ()


@dataclass(frozen=True)
class Requirements:
    """The file's requirements, in its order (empty: no file)."""

    items: tuple[Requirement, ...] = ()
    path: Path | None = None
    by_id: dict[str, Requirement] = field(default_factory=dict)

    @classmethod
    def of(cls, items: Iterable[Requirement], path: Path | None = None) -> Requirements:
        items = tuple(items)
        return cls(items, path, {r.id: r for r in items})

    def tagged(self, tag: str) -> set[str]:
        return {r.id for r in self.items if tag in r.tags}


def check_id(text: object, where: str) -> str:
    if not isinstance(text, str) or not ID_RE.fullmatch(text):
        raise InputError(f"{where}: not a requirement id: {text!r} (letters, digits, . _ -)")
    return text


def load(path: Path) -> Requirements:
    """The requirements file at ``path`` (InputError naming the file and entry)."""
    try:
        data = tomllib.loads(read_bounded(path, MAX_FILE_BYTES).decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"requirements file not found: {path}") from None
    except FileTooLarge as exc:
        raise InputError(f"{exc}: not a requirements file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    extra = set(data) - {"requirement"}
    if extra:
        raise InputError(f"{path}: unknown key {sorted(extra)[0]!r} (only [[requirement]])")
    entries = data.get("requirement", [])
    if not isinstance(entries, list):
        raise InputError(f"{path}: requirement: expected [[requirement]] tables")
    out: list[Requirement] = []
    seen: set[str] = set()
    for i, entry in enumerate(entries):
        where = f"{path}: requirement[{i}]"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: expected a table")
        unknown = set(entry) - set(_KEYS)
        if unknown:
            raise InputError(f"{where}: unknown key {sorted(unknown)[0]!r} (known: {_KEYS})")
        rid = check_id(entry.get("id", ""), f"{where}.id")
        if rid in seen:
            raise InputError(f"{where}.id: {rid} appears twice")
        seen.add(rid)
        texts = {k: entry.get(k, "") for k in ("title", "text", "source")}
        for key, value in texts.items():
            if not isinstance(value, str):
                raise InputError(f"{where}.{key}: expected a string")
        tags = entry.get("tags", [])
        if not isinstance(tags, list) or not all(isinstance(t, str) for t in tags):
            raise InputError(f"{where}.tags: expected a list of strings")
        out.append(Requirement(rid, tags=tuple(tags), **texts))
    return Requirements.of(out, path)


def matches(ids: Iterable[str], patterns: Iterable[str]) -> bool:
    """Whether any id matches any pattern (``FW-SAFE-*``, exact ids, case-sensitive)."""
    ids = list(ids)
    return any(fnmatch.fnmatchcase(i, p) for p in patterns for i in ids)
