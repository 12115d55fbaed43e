"""``mocaplabel label``: label an anonymous C3D/TRC with a model file and write the labelled C3D."""

from __future__ import annotations

import json
from pathlib import Path

import click
from tqdm import tqdm

from ..errors import MocapError
from . import main


@main.command()
@click.argument("input_file", type=click.Path(dir_okay=False))
@click.option("--model", "model_path", type=click.Path(dir_okay=False), help="Model file.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True, help="Labelled C3D to write.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Also write assignments as JSON.")
def label(input_file: str, model_path: str | None, output: str, json_path: str | None) -> None:
    """Label INPUT_FILE (C3D or TRC): its points are taken as anonymous candidates."""
    from .. import model_io
    from ..pipeline import label_file

    if not model_path:
        raise MocapError("no model given: pass --model MODEL (a file written by 'mocaplabel train')")
    if not Path(input_file).is_file():
        raise MocapError(f"no such file: {input_file}")
    model = model_io.load(model_path)
    with tqdm(total=100, desc="labelling", unit="%") as bar:
        def progress(frac: float, _msg: str) -> None:
            bar.n = round(100 * frac)
            bar.refresh()

        labels = label_file(input_file, output, model, progress)
    if json_path:
        doc = {**labels.summary(), "assignment": labels.assignment.tolist(),
               "confidence": [[round(float(c), 4) for c in row] for row in labels.confidence]}
        Path(json_path).write_text(json.dumps(doc))
    cov = labels.coverage
    click.echo(f"wrote {output}: {labels.assignment.shape[0]} frames, mean marker coverage {cov.mean():.1%}")
