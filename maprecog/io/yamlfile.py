"""Loading the YAML a user hands in (map YAML, params files), with bounds an attacker cannot pass.

PyYAML's safe loader still expands aliases (a "billion laughs" document grows
without bound when printed or walked), recurses once per nesting level, and lets
a repeated key silently replace the first. :func:`load_yaml` refuses each of
these with a one-line :class:`~maprecog.errors.MaprecogError` naming the file
and line, before any value is built.
"""

from __future__ import annotations

import os

import yaml

from maprecog.errors import MaprecogError

# Far beyond any map YAML or nav2 params file (a few kB), far below a memory problem.
MAX_YAML_BYTES = 1 << 20
# nav2 params nest four or five levels deep.
MAX_YAML_DEPTH = 32


def load_yaml(
    data: bytes | str,
    name: str | os.PathLike[str],
    error: type[MaprecogError] = MaprecogError,
) -> tuple[object, yaml.Node | None]:
    """The document in ``data`` and its root node (for line numbers), or ``error``.

    Refused: more than MAX_YAML_BYTES, nesting deeper than MAX_YAML_DEPTH, any
    alias (``*name``), a key given twice in one mapping, and invalid YAML.
    """
    if len(data) > MAX_YAML_BYTES:
        raise error(f"is {len(data)} bytes, more than a YAML file here may be "
                    f"({MAX_YAML_BYTES})", path=name)  # fmt: skip
    try:
        _check_events(data, name, error)
        loader = yaml.SafeLoader(data)
        try:
            node = loader.get_single_node()
            if node is not None:
                _check_keys(node, name, error)
            document = loader.construct_document(node) if node is not None else None
        finally:
            loader.dispose()
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise error(
            f"is not valid YAML ({problem})",
            path=name,
            line=None if mark is None else mark.line + 1,
        ) from None
    except UnicodeDecodeError:
        raise error("is not a text file (not UTF-8)", path=name) from None
    except (ValueError, TypeError, OverflowError) as err:
        raise error(f"is not a usable YAML file ({err})", path=name) from None
    return document, node


def _check_events(data: bytes | str, name, error) -> None:
    """Depth and aliases, from the event stream (the parser does not recurse)."""
    loader = yaml.SafeLoader(data)
    depth = 0
    try:
        while loader.check_event():
            event = loader.get_event()
            if isinstance(event, yaml.AliasEvent):
                raise error(
                    "uses a YAML alias (*name); write the value out instead",
                    path=name,
                    line=event.start_mark.line + 1,
                )
            if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                depth += 1
                if depth > MAX_YAML_DEPTH:
                    raise error(
                        f"nests deeper than {MAX_YAML_DEPTH} levels",
                        path=name,
                        line=event.start_mark.line + 1,
                    )
            elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
    finally:
        loader.dispose()


def _check_keys(node: yaml.Node, name, error) -> None:
    """No mapping gives one key twice (YAML says keys are unique; PyYAML keeps the last)."""
    stack = [node]
    while stack:
        current = stack.pop()
        if isinstance(current, yaml.MappingNode):
            seen: dict[object, int] = {}
            for key, value in current.value:
                if isinstance(key, yaml.ScalarNode):
                    line = key.start_mark.line + 1
                    if key.value in seen:
                        raise error(
                            f"gives the key '{key.value}' twice (first at line "
                            f"{seen[key.value]}); keep one",
                            path=name,
                            line=line,
                        )
                    seen[key.value] = line
                stack.append(value)
        elif isinstance(current, yaml.SequenceNode):
            stack.extend(current.value)
