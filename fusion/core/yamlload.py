"""YAML for user files: ``yaml.safe_load`` that refuses a key given twice in one mapping.

PyYAML keeps the last of two equal keys silently, so ``height_m: 1.6`` followed later by
``height_m: 16`` would pass; here it is a ``yaml.YAMLError`` whose ``problem_mark`` points at the
second key (merge keys ``<<:`` may still be overridden, as YAML intends).
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml.constructor import ConstructorError
from yaml.nodes import MappingNode

_MERGE_TAG = "tag:yaml.org,2002:merge"


class UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that raises on duplicate mapping keys."""

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
        first_line: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG:
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                seen = first_line.get(key)
            except TypeError:  # an unhashable key: SafeLoader's own error follows
                continue
            if seen is not None:
                raise ConstructorError("while constructing a mapping", node.start_mark,
                                       f"key {key!r} is given twice (first on line {seen}); expected each key once",
                                       key_node.start_mark)
            first_line[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load(text)`` with duplicate keys refused."""
    return yaml.load(text, Loader=UniqueKeyLoader)  # a SafeLoader subclass: no arbitrary objects


def yaml_problem(e: yaml.YAMLError) -> tuple[str, int | None]:
    """A YAML error as one line of text and its 1-based line (None where PyYAML gives no mark); PyYAML's
    own str() spans several lines ('in "<unicode string>", line 3, column 1')."""
    if isinstance(e, yaml.reader.ReaderError):
        ch = e.character if isinstance(e.character, int) else (e.character or b"?")[0]
        return f"unacceptable character #x{ch:04x} at position {e.position}: {e.reason}", None
    mark = getattr(e, "problem_mark", None)
    problem = getattr(e, "problem", None) or str(e)
    return " ".join(str(problem).split()), None if mark is None else mark.line + 1
