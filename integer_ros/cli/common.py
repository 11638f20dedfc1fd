"""What several verbs share: existing-path arguments and the registrator's config flags."""

from __future__ import annotations

import argparse
from pathlib import Path

from integer_ros.config import METHODS


def existing(path: str) -> Path:
    """argparse ``type``: a path that exists."""
    p = Path(path)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"{path}: no such file or directory")
    return p


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=existing, help="YAML config (plain or ros__parameters)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set sc2pcr.inlier_threshold=0.5")
    p.add_argument("--method", choices=METHODS, help="registration.method override")
    p.add_argument("--weights", help="model.checkpoint override: a .pt file, 'default' or 'none'")
    p.add_argument("--device", help="model.device override: cpu, cuda, cuda:N or auto")


def registrator_config(config: Path | None, overrides: list[str], method: str | None = None,
                       weights: str | None = None, device: str | None = None):
    """The config from a YAML file, ``--set`` overrides and the shortcut flags.

    The register node's schema is used so that config/register.yaml serves the CLI too
    (its ``node.*`` section is simply unused here). Where no file or override sets them,
    the registration values are :class:`~integer_ros.config.RegistratorConfig`'s, not the
    node's: the shipped weights, 5000 samples (the protocol of pairs 5-50 m apart), the
    100 m range and auto's inlier bar of 100.
    """
    from integer_ros.config import RegisterNodeConfig, RegistratorConfig, load_config, to_dict

    overrides = list(overrides)
    if method:
        overrides.append(f"registration.method={method}")
    if weights is not None:
        overrides.append(f"model.checkpoint='{weights}'")
    if device:
        overrides.append(f"model.device={device}")
    return load_config(RegisterNodeConfig, config, overrides, node_name="register",
                       defaults=to_dict(RegistratorConfig()))


def config_from_args(args: argparse.Namespace):
    """:func:`registrator_config` of the flags :func:`add_config_args` added."""
    return registrator_config(args.config, args.overrides, args.method, args.weights,
                              args.device)
