"""The plant options shared by ``evaluate``, ``reproduce`` and ``emulate``: ``--randomize``,
``--plant``, ``--plant-set KEY=VALUE`` (repeatable) and ``--plant-file params.json``."""

from __future__ import annotations

import argparse
from typing import Any

from eddy_gym.plant.settings import load_plant_file, parse_plant_set

__all__ = ["PLANT_CHOICES", "add_plant_argument", "add_plant_arguments", "plant_kwargs"]

# written here so that `eddy-gym --help` does not import the simulation; a test checks it equals eddy_gym.plant.rig.PLANTS
PLANT_CHOICES = ("nominal", "rig")


def add_plant_argument(p: argparse.ArgumentParser) -> None:
    """Add ``--plant`` alone (``reproduce`` takes no other plant option)."""
    p.add_argument(
        "--plant",
        default="nominal",
        choices=PLANT_CHOICES,
        help="the plant: nominal, or rig (the rig-realistic error sources, docs/plant.md)",
    )


def add_plant_arguments(p: argparse.ArgumentParser, randomize_choices: tuple[str, ...]) -> None:
    """Add the plant options to a command's parser."""
    p.add_argument(
        "--randomize",
        nargs="?",
        const="default",
        default=None,
        choices=randomize_choices,
        help="domain randomization; a bare --randomize means 'default'",
    )
    add_plant_argument(p)
    p.add_argument(
        "--plant-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="fix one plant parameter exactly in every trial (SI: force_scale, weight_N, drag_scale, lag_s, "
        "latency_s, slew_A_per_s, pixel_std_px); repeatable, applied after --plant-file",
    )
    p.add_argument("--plant-file", default=None, help="JSON of fixed plant parameters (as eddy-gym identify writes it)")


def plant_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The env keyword arguments of the plant options (``randomize``, ``plant``, ``plant_set``).

    :raises ValueError: a bad ``--plant-set`` item or plant file, or --randomize with --plant rig
    """
    kwargs: dict[str, Any] = {}
    if args.randomize:
        kwargs["randomize"] = args.randomize
    if args.plant != "nominal":
        if args.randomize:
            raise ValueError("--randomize and --plant rig do not combine: the rig plant has its own per-trial ranges")
        kwargs["plant"] = args.plant
    fixed: dict[str, float] = {}
    if args.plant_file:
        try:
            fixed.update(load_plant_file(args.plant_file))
        except OSError as exc:
            raise ValueError(f"--plant-file: {exc.strerror or exc}: {args.plant_file!r}") from None
    fixed.update(parse_plant_set(args.plant_set))
    if fixed:
        kwargs["plant_set"] = fixed
    return kwargs
