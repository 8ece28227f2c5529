from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from waterseg import ConfigError
from waterseg.config import dump_yaml, from_dict, load_yaml, to_dict


@dataclass(frozen=True)
class Inner:
    size: tuple[int, int] = (640, 480)
    ratio: float = 0.5


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    mode: Literal["a", "b"] = "a"
    inner: Inner = field(default_factory=Inner)
    spans: tuple[tuple[int, int], ...] = ()
    path: Path | None = None
    flag: bool = False


def test_roundtrip_nested():
    obj = Outer(
        name="y", mode="b", inner=Inner((1, 2), 3.0), spans=((1, 2), (5, 9)), path=Path("/tmp/a"), flag=True
    )
    assert from_dict(Outer, to_dict(obj)) == obj
    assert load_yaml(Outer, dump_yaml(obj)) == obj


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"nmae": "x"}, "unknown key"),
        ({"mode": "c"}, "must be one of"),
        ({"inner": {"size": [1, 2, 3]}}, "expected 2 values"),
        ({"inner": {"ratio": "half"}}, "expected a number"),
        ({"flag": 1}, "expected true or false"),
        ({"inner": 5}, "expected a mapping"),
    ],
)
def test_errors_name_the_field(data, match):
    with pytest.raises(ConfigError, match=match):
        from_dict(Outer, data)


def test_load_yaml_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_yaml(Outer, tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_yaml(Outer, bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_yaml(Outer, bad)
    bad.write_text("!!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(ConfigError):
        load_yaml(Outer, bad)  # the safe loader refuses python tags
