"""``posekit annotate``: annotation tools for training data and models (paper 001 §V-A and §VII)."""

from __future__ import annotations

import typer

from posekit.cli.app import app

annotate_app = typer.Typer(
    help="Annotation tools: boxes for many views from a few (visual hull), grasp points on a model.",
    no_args_is_help=True,
)
app.add_typer(annotate_app, name="annotate")
