"""One config schema: YAML (plain and ROS form), overrides, unknown keys, validation."""

import pytest

from integer_ros.config import (
    RegisterNodeConfig,
    RegistratorConfig,
    flatten,
    from_dict,
    load_config,
    to_dict,
    unflatten,
)
from integer_ros.errors import ConfigError


def test_defaults_round_trip_through_dict_and_flat_names():
    cfg = RegisterNodeConfig()
    flat = flatten(to_dict(cfg))
    assert "sc2pcr.inlier_threshold" in flat and "node.mode" in flat
    assert from_dict(RegisterNodeConfig, unflatten(flat)) == cfg


def test_ros_params_file_is_the_same_schema(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("register:\n  ros__parameters:\n    sc2pcr.k1: 40\n"
                    "    node:\n      mode: pair\n")
    cfg = load_config(RegisterNodeConfig, path, node_name="register")
    assert cfg.sc2pcr.k1 == 40 and cfg.node.mode == "pair"


def test_shipped_register_yaml_equals_defaults():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "config" / "register.yaml"
    assert load_config(RegisterNodeConfig, path, node_name="register") == RegisterNodeConfig()
    # and it lists every parameter, so it documents them all
    from integer_ros.config import read_yaml

    assert set(flatten(read_yaml(path, "register"))) == set(flatten(to_dict(RegisterNodeConfig())))


def test_a_section_given_in_part_keeps_the_schemas_own_defaults(tmp_path):
    """The register node's model, matching and data sections differ from the plain
    sections' defaults; setting one key of them keeps the node's other values."""
    cfg = load_config(RegisterNodeConfig, overrides=["model.num_threads=2", "data.min_range=1",
                                                     "matching.topk=1"])
    node = RegisterNodeConfig()
    assert (cfg.model.checkpoint, cfg.model.num_threads) == (node.model.checkpoint, 2)
    assert (cfg.data.max_range, cfg.data.min_range) == (node.data.max_range, 1.0)
    assert (cfg.matching.num_samples, cfg.matching.topk) == (node.matching.num_samples, 1)
    path = tmp_path / "p.yaml"
    path.write_text("register:\n  ros__parameters:\n    model:\n      num_threads: 2\n")
    loaded = load_config(RegisterNodeConfig, path, node_name="register")
    assert (loaded.model.checkpoint, loaded.data.voxel_size) == ("coarse50", 0.5)
    # the registrator's own schema keeps its own defaults
    assert load_config(RegistratorConfig, overrides=["data.min_range=1"]).data.max_range == 100.0


def test_the_cli_takes_the_registrators_defaults_and_the_nodes_from_register_yaml():
    from pathlib import Path

    from integer_ros.cli.common import registrator_config

    cli, plain = registrator_config(None, ["model.num_threads=2"]), RegistratorConfig()
    assert (cli.model.checkpoint, cli.data.max_range, cli.matching.num_samples,
            cli.registration.auto_min_inliers) == (plain.model.checkpoint, plain.data.max_range,
                                                   plain.matching.num_samples,
                                                   plain.registration.auto_min_inliers)
    assert cli.model.num_threads == 2
    node_file = Path(__file__).resolve().parents[1] / "config" / "register.yaml"
    node = registrator_config(node_file, [])
    want = RegisterNodeConfig()
    assert (node.model.checkpoint, node.data.voxel_size, node.data.max_range,
            node.matching.num_samples, node.registration.auto_min_inliers) == (
        "coarse50", want.data.voxel_size, want.data.max_range, want.matching.num_samples,
        want.registration.auto_min_inliers)


def test_unknown_key_is_an_error_naming_the_section():
    with pytest.raises(ConfigError, match=r"unknown config key\(s\) in 'sc2pcr': k3"):
        load_config(RegistratorConfig, overrides=["sc2pcr.k3=1"])


@pytest.mark.parametrize("override, match", [
    ("data.voxel_size=-1", "voxel_size"),
    ("registration.method=icp", "registration.method"),
    ("sc2pcr.k1=true", "expected an integer"),
    ("sc2pcr.k1=5", "k1 >= k2"),
    ("model.channels=[8,8,8,8]", "unknown config key.*channels; valid: checkpoint"),
    ("matching.mode=both", "matching.mode"),
])
def test_bad_values_are_refused(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(RegistratorConfig, overrides=[override])


def test_override_needs_key_value():
    with pytest.raises(ConfigError, match="key=value"):
        load_config(RegistratorConfig, overrides=["sc2pcr.k1"])


def test_int_accepted_for_float_and_tuple_from_list():
    cfg = load_config(RegistratorConfig,
                      overrides=["data.voxel_size=1", "registration.yaw_priors_deg=[90,180]"])
    assert isinstance(cfg.data.voxel_size, float) and cfg.registration.yaw_priors_deg == (90, 180)
    assert all(isinstance(v, float) for v in cfg.registration.yaw_priors_deg)


def test_training_widths_are_checked_and_the_node_takes_them_from_the_checkpoint():
    from integer_ros.train.config import TrainConfig

    with pytest.raises(ConfigError, match="4 entries"):
        load_config(TrainConfig, overrides=["model.channels=[1,2]"])
    cfg = load_config(TrainConfig, overrides=["model.channels=[8,8,8,8]"])
    assert cfg.model.channels == (8, 8, 8, 8)
    assert not hasattr(load_config(RegistratorConfig).model, "channels")
