"""``regenctl check-config FILE``: validate a config file as start-up would (its keys, the paths
it names, the replay record it reads, the modules of a HAL plugin it chooses) and print the
effective configuration."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE")


def run(args: argparse.Namespace) -> int:
    from hal import registry
    from hal.params import ConfigError
    from regenctl.runtime.config import check_paths, load_config, render

    cfg = load_config(args.file)
    check_paths(cfg, args.file)
    for role in ("sensors", "rheostat"):  # a plugin's factory must import, as run would
        name = getattr(cfg.hal, role)
        try:
            registry.verify(name)
        except registry.PluginError as exc:
            raise ConfigError(f"hal.{role}", str(exc), args.file) from None
    print(f"# {args.file}: valid. Effective configuration (defaults filled in).")
    print("# (live) marks the keys a running daemon can take over at a cycle boundary;")
    print("# SIGHUP (systemctl reload regenctl) applies them; other keys need a restart.")
    for text in cfg.warnings():
        print(f"# warning: {text}")
    print(render(cfg))
    return 0
