"""``aamclone show MODEL.aam -o sheet.png``: the model at a glance (the paper's Figure 1)."""

from __future__ import annotations

import argparse

from ..model import load_aam
from ..render import model_sheet
from ..video import write_image


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "show",
        help="draw a model's base shape, base appearance and first modes at ±3σ",
        description="Draw a model sheet: base mesh, base appearance, shape and appearance modes.",
    )
    p.add_argument("model", help="an .aam model file")
    p.add_argument("-o", "--output", required=True, help="PNG to write")
    p.add_argument("--modes", type=int, default=3, help="modes of each kind to show (default 3)")
    p.add_argument("--sigma", type=float, default=3.0, help="mode extent in sd (default 3)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    model = load_aam(args.model)
    write_image(args.output, model_sheet(model, n_modes=args.modes, k=args.sigma))
    print(f"wrote {args.output}")
    return 0
