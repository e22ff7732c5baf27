"""Command-line entry points: thin Typer wiring of `terrainforge` and `wbc`; no logic of its own."""

from __future__ import annotations

import typer

terrainforge_app = typer.Typer(help="Motion corpus -> Parquet motion-terrain dataset.",
                               no_args_is_help=True, add_completion=False)

# ---------------------------------------------------------------------------------- wbc ----
wbc_app = typer.Typer(help="Train, evaluate and export the whole-body tracker.",
                      no_args_is_help=True, add_completion=False)
