"""Read a ROS 2 parameters YAML (the `--params-file` format) without rclpy.

Values for a node are the defaults, overridden by the file's `/**` section and
then by the node's own section (`node_name:` or `/node_name:`), as ROS does.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


def node_parameters(path: str | Path | None, node_name: str, defaults: dict[str, Any]) -> dict[str, Any]:
    """Parameters of `node_name`: defaults updated from the file; unknown names are an error."""
    values = dict(defaults)
    if path is None:
        return values
    document = yaml.safe_load(Path(path).read_text()) or {}
    for section in ("/**", node_name, "/" + node_name):
        given = (document.get(section) or {}).get("ros__parameters", {})
        for name, value in given.items():
            if name == "use_sim_time":
                continue
            if name not in defaults:
                if section == "/**":
                    continue  # shared sections may hold other nodes' parameters
                raise ValueError(f"{path}: unknown parameter {name!r} for {node_name}")
            values[name] = tuple(value) if isinstance(defaults[name], tuple) else value
    return values


def write_with_overrides(base: str | Path, overrides: dict[str, dict[str, Any]], path: str | Path) -> Path:
    """Copy a params YAML to `path` with per-node values replaced or added: {node: {name: value}}."""
    document = yaml.safe_load(Path(base).read_text()) or {}
    for node, values in overrides.items():
        section = document.setdefault(node, {}) or {}
        document[node] = section
        section.setdefault("ros__parameters", {}).update(values)
    Path(path).write_text(yaml.safe_dump(document, sort_keys=False))
    return Path(path)
