"""Timestamped results folders with a `latest` link and the effective config."""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path


def make_results_dir(root: str | Path, verb: str) -> Path:
    """Create ``root/<verb>_<YYYYmmdd_HHMMSS>`` (unique) and point ``root/latest`` at it."""
    root = Path(root)
    stamp = _dt.datetime.now().strftime("%Y%m%d_%H%M%S")
    out = root / f"{verb}_{stamp}"
    k = 1
    while out.exists():
        out = root / f"{verb}_{stamp}_{k}"
        k += 1
    out.mkdir(parents=True)
    latest = root / "latest"
    try:
        tmp = root / f".latest.{os.getpid()}"
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(out.name)
        os.replace(tmp, latest)
    except OSError:
        pass  # a filesystem without symlinks still gets the results folder
    return out


def save_config(out_dir: Path, cfg_dict: dict, name: str = "config.yaml") -> Path:
    """Write the effective config as YAML next to the results."""
    import yaml

    path = Path(out_dir) / name
    path.write_text(yaml.safe_dump(cfg_dict, sort_keys=False))
    return path


def save_json(out_dir: Path, name: str, data: dict) -> Path:
    path = Path(out_dir) / name
    path.write_text(json.dumps(data, indent=2, default=float))
    return path
