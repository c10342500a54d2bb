"""Configuration files, --set parsing, parameter resolution and run manifests (torch_adaptive.design._config)."""

from __future__ import annotations

import json

import pytest

from torch_adaptive.design._config import as_layout, load_config, parse_set, write_manifest
from torch_adaptive.design._examples import get_example
from torch_adaptive.design._examples import resolve_config as resolve


def test_parse_set_floats_and_strings():
    assert parse_set(["K=5", "sigma = 0.5", "name=abc", "x=1e-3"]) == {"K": 5.0, "sigma": 0.5, "name": "abc",
                                                                       "x": 1e-3}
    assert parse_set([]) == {} and parse_set(None) == {}
    assert isinstance(parse_set(["K=5"])["K"], float)


@pytest.mark.parametrize("item", ["K5", "=5", "K=", "K=  "])
def test_parse_set_malformed_names_the_item(item):
    with pytest.raises(ValueError, match="--set") as err:
        parse_set(["C_1=2", item])
    assert repr(item) in str(err.value)


def test_resolve_layers_defaults_config_then_set():
    defaults = get_example("example2").defaults()
    assert resolve("example2", None, {}).to_spec() == defaults
    config = {"parameters": {"K": 10.0, "sigma": 1.0}}
    params = resolve("example2", config, {"K": 5.0}).to_spec()
    assert params["K"] == 5.0  # --set wins over the file
    assert params["sigma"] == 1.0  # the file wins over the default
    assert params["C_1"] == defaults["C_1"]


@pytest.mark.parametrize("config, sets, needle", [
    (None, {"bogus": 1.0}, "bogus"),
    ({"parameters": {"nope": 1.0}}, {}, "nope"),
    (None, {"K": "abc"}, "K=abc"),
    ({"parameters": {"K": True}}, {}, "K"),
])
def test_resolve_rejects_unknown_and_non_numeric(config, sets, needle):
    with pytest.raises(ValueError, match=needle):
        resolve("example2", config, sets)


def test_resolve_unknown_example():
    with pytest.raises(ValueError, match="example3"):
        resolve("example3", None, {})


def test_resolve_none_for_optional_leak():
    assert get_example("example2").defaults()["sigma_s1"] is None  # None: follows sigma
    assert resolve("example2", None, {"sigma_s1": 0.0}).gains.leak_step1 == 0.0
    assert resolve("example2", None, {"sigma_s1": "none"}).gains.leak_step1 is None


def test_load_config_layout(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('example = "example2"\nvariant = "no_dsc"\n[run]\nT = 4.0\ndt = 0.002\nplants = 2\n'
                    "[parameters]\nK = 5.0\n")
    config = load_config(path)
    assert config["example"] == "example2" and config["variant"] == "no_dsc"
    assert config["run"] == {"T": 4.0, "dt": 0.002, "plants": 2}
    assert resolve("example2", config, {}).gains.nussbaum_rate == 5.0


@pytest.mark.parametrize("text, needle", [
    ("example = \n", "not valid TOML"),
    ("[run]\nTT = 4\n", "TT"),
    ("[run]\nT = 'long'\n", "T must be a number"),
    ("parameters = 3\n", "table"),
    ("example = 2\n", "string"),
])
def test_load_config_malformed_names_the_path(tmp_path, text, needle):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=needle) as err:
        load_config(path)
    assert str(path) in str(err.value)


def test_load_config_missing_file(tmp_path):
    path = tmp_path / "missing.toml"
    with pytest.raises(ValueError, match="cannot read") as err:
        load_config(path)
    assert str(path) in str(err.value)


def test_manifest_round_trip(tmp_path):
    params = resolve("example2", None, {"K": 5.0, "C_1": 3.5}).to_spec()
    run = {"T": 4.0, "dt": 0.002, "record_every": 0.05, "plants": 1}
    layout = {"example": "example2", "variant": "proposed", "run": run, "parameters": params}
    manifest_path = write_manifest(tmp_path / "out", layout, seed=7, command=["torch-adaptive", "simulate"])
    assert manifest_path.name == "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    for key in ("config", "seed", "versions", "git_revision", "command", "date"):
        assert key in manifest
    assert manifest["seed"] == 7 and manifest["command"] == "torch-adaptive simulate"
    assert set(manifest["versions"]) >= {"torch", "torchdiffeq", "numpy", "pandas", "python"}
    assert manifest["git_revision"] == "unknown" or len(manifest["git_revision"]) == 40
    loaded = load_config(tmp_path / "out" / "config.toml")
    assert loaded["example"] == "example2" and loaded["run"]["T"] == 4.0
    expected = {k: v for k, v in params.items() if v is not None}  # TOML has no null: None means the default
    assert loaded["parameters"] == expected
    assert resolve("example2", loaded, {}).to_spec() == params  # and resolving it gives back every parameter


def test_manifest_accepts_flat_parameters_and_tensors(tmp_path):
    import torch

    write_manifest(tmp_path, {"K": torch.tensor(5.0), "C_1": 2.0})
    assert load_config(tmp_path / "config.toml")["parameters"] == {"K": 5.0, "C_1": 2.0}
    assert as_layout({"K": 1.0}) == {"parameters": {"K": 1.0}}
