"""The replay's ``--compare`` rows: their parsing and the config of each row."""

import pytest


def test_compare_parses_yaw_rows_and_rejects_yaw_on_fpfh():
    from integer_ros.config import RegistratorConfig, load_config
    from integer_ros.errors import ConfigError
    from integer_ros.evaluation.replay import method_config, parse_methods

    assert parse_methods("learned,learned+yaw@w.pt,fpfh") == [
        ("learned", None, False), ("learned", "w.pt", True), ("fpfh", None, False)]
    with pytest.raises(ConfigError):
        parse_methods("fpfh+yaw")
    cfg = load_config(RegistratorConfig)
    yaw_cfg = method_config(cfg, "learned", "w.pt", True)
    assert yaw_cfg.registration.yaw_priors_deg == (60.0, 120.0, 180.0, 240.0, 300.0)
    assert yaw_cfg.registration.pose_alternatives == 64  # the configured count
    assert yaw_cfg.model.checkpoint == "w.pt"
    assert method_config(cfg, "learned", None, False).registration.yaw_priors_deg == ()
    # the command line's 64 runner-up poses stay as configured; off, the yaw row turns on 3
    assert method_config(cfg, "learned", None, False).registration.pose_alternatives == 64
    off = load_config(RegistratorConfig, overrides=["registration.pose_alternatives=0"])
    assert method_config(off, "learned", None, False).registration.pose_alternatives == 0
    assert method_config(off, "learned", None, True).registration.pose_alternatives == 3
