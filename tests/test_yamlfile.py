"""The bounded YAML loader: good documents load as PyYAML loads them, hostile ones are refused."""

from __future__ import annotations

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from maprecog.errors import ConfigError
from maprecog.io import yamlfile
from maprecog.io.yamlfile import load_yaml

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=10),
)
documents = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(st.text(min_size=1, max_size=8), inner, max_size=4)
    ),
    max_leaves=20,
)


@given(documents)
def test_a_plain_document_loads_as_pyyaml_loads_it(document):
    text = yaml.safe_dump(document)
    assert load_yaml(text, "f.yaml", ConfigError)[0] == yaml.safe_load(text)


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ("a: &x [1, 2]\nb: *x\n", 2, "alias"),
        ("resolution: 0.05\nresolution: 0.1\n", 2, "key 'resolution' twice (first at line 1)"),
        ("amcl:\n  alpha1: 0.2\n  alpha1: 0.3\n", 3, "key 'alpha1' twice"),
        ("a: [1,\n", 2, "not valid YAML"),
        ("[" * 33 + "]" * 33, 1, "deeper than 32"),
    ],
)
def test_hostile_documents_are_refused_with_the_line(text, line, words):
    with pytest.raises(ConfigError) as caught:
        load_yaml(text, "p.yaml", ConfigError)
    assert str(caught.value).startswith(f"p.yaml:{line}: ")
    assert words in str(caught.value)


def test_an_alias_bomb_is_refused_before_it_expands():
    bomb = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n" for i in range(8)
    )
    with pytest.raises(ConfigError, match="alias"):
        load_yaml(bomb, "bomb.yaml", ConfigError)


def test_thousands_of_levels_fail_cleanly_without_recursion():
    with pytest.raises(ConfigError, match="deeper than"):
        load_yaml("".join(" " * i + f"k{i}:\n" for i in range(1000)) + " " * 1000 + "v\n",
                  "d.yaml", ConfigError)  # fmt: skip
    with pytest.raises(ConfigError, match="deeper than"):
        load_yaml("[" * 5000 + "]" * 5000, "d.yaml", ConfigError)


def test_depth_at_the_limit_loads():
    depth = yamlfile.MAX_YAML_DEPTH
    assert load_yaml("[" * depth + "]" * depth, "d.yaml", ConfigError)[0] is not None


def test_a_file_over_the_size_limit_is_refused(monkeypatch):
    monkeypatch.setattr(yamlfile, "MAX_YAML_BYTES", 10)
    with pytest.raises(ConfigError, match="more than a YAML file here may be"):
        load_yaml("a: 12345678901\n", "big.yaml", ConfigError)


def test_bytes_that_are_not_utf8_are_refused():
    with pytest.raises(ConfigError, match=r"^x.yaml"):
        load_yaml(b"a: \xff\xfe\n", "x.yaml", ConfigError)
