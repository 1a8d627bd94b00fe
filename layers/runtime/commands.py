"""Subcommands of ``layers`` that start processes: run, router, launch, demo, record, replay, info."""

from __future__ import annotations

import argparse


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register this package's subcommands on the ``layers`` parser."""
