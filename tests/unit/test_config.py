"""The typed configuration tree: defaults, YAML overlay, overrides, bounds, clear errors."""

import pytest
from pydantic import Field

from floorhop.config import Section, describe, load_config, param, save_config
from floorhop.errors import ConfigError


class Inner(Section):
    rate_hz: float = param(40.0, "scan rate", unit="Hz", ge=1.0, le=100.0)


class Tree(Section):
    name: str = param("mav1", "vehicle name")
    laser: Inner = Inner()


def test_defaults_yaml_and_override(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("laser:\n  rate_hz: 20\n")
    cfg = load_config(Tree, f, ["name=mav2"])
    assert cfg.laser.rate_hz == 20.0 and cfg.name == "mav2"
    assert load_config(Tree).laser.rate_hz == 40.0


class Pair(Section):
    a: float = param(1.0, "a")
    b: float = param(2.0, "b")


class Deep(Section):
    inner: Pair = Field(default_factory=lambda: Pair(a=10.0, b=20.0))


class Outer(Section):
    deep: Deep = Field(default_factory=Deep)


def test_an_override_keeps_the_section_default_of_the_other_fields(tmp_path):
    """A section made by a default factory (not its class defaults): overriding one field, by
    file or by ``--set``, keeps the factory's value of the others at every depth."""
    assert load_config(Outer, None, ["deep.inner.a=5"]).deep.inner == Pair(a=5.0, b=20.0)
    f = tmp_path / "c.yaml"
    f.write_text("deep:\n  inner:\n    b: 7\n")
    assert load_config(Outer, f).deep.inner == Pair(a=10.0, b=7.0)
    assert load_config(Outer).deep.inner == Pair(a=10.0, b=20.0)


def test_out_of_bounds_is_refused_with_the_field(tmp_path):
    with pytest.raises(ConfigError, match="laser.rate_hz"):
        load_config(Tree, None, ["laser.rate_hz=1000"])


def test_unknown_key_and_bad_yaml_are_refused(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("laser:\n  rate: 20\n")
    with pytest.raises(ConfigError, match="laser.rate"):
        load_config(Tree, f)
    f.write_text("laser:\n  rate_hz: [1,\n")
    with pytest.raises(ConfigError, match=r"c.yaml:\d+"):
        load_config(Tree, f)


def test_saved_config_loads_back(tmp_path):
    cfg = load_config(Tree, None, ["laser.rate_hz=25"])
    save_config(cfg, tmp_path / "run" / "config.yaml")
    assert load_config(Tree, tmp_path / "run" / "config.yaml") == cfg
    assert any("laser.rate_hz" in line and "Hz" in line for line in describe(Tree))
