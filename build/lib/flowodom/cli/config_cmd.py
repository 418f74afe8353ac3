"""`flowodom config`: print the configuration (every key with its meaning)."""

from __future__ import annotations

import argparse

from ..config import build_config, render_toml
from .common import add_config_options


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Print the default configuration as TOML, or the result of applying "
        "--config files and --set overrides to it."
    )
    add_config_options(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    print(render_toml(build_config(None, args.config, args.set)), end="")
    return 0
