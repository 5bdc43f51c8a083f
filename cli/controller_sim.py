"""``trunkplan controller-sim``: the simulated OctArm controller on its own (asyncio TCP server)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from trunkplan.hardware.cliargs import add_sim_arguments

    add_sim_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from trunkplan.hardware.sim import run as run_sim

    return run_sim(args)
