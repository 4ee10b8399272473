"""The command line: a thin layer over the Python API. Errors print one line, no traceback."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from . import __version__
from .errors import FlyposeError


class Group(click.Group):
    """Turns FlyposeError into a one-line message and an exit code, unless --debug."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except FlyposeError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            click.echo(f"error: {exc}", err=True)
            sys.exit(exc.exit_code)


@click.group(cls=Group)
@click.version_option(__version__, prog_name="flypose-data")
@click.option("--debug", is_flag=True, help="Show tracebacks.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """flypose-data: aerial person detection and pose datasets in one COCO person format."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def _print_conversion(result, out: Path, report: Path, quiet: bool) -> None:
    if quiet:
        return
    led = result.ledger
    click.echo(f"{result.card.name} [{result.layout.split}]: {len(result.coco['images'])} images, "
               f"read {led.read} objects: kept {led.kept}, don't-care {led.ignored}, dropped {led.dropped}")
    for reason, n in sorted(led.dropped_by_reason.items()):
        click.echo(f"  dropped {n:>7}  {reason}")
    if led.image_problems:
        click.echo(f"  {len(led.image_problems)} image problem(s), see the report")
    click.echo(f"wrote {out}\nreport {report}")


CONVERT_HELP = """Convert one split of DATASET (a card name) found at SOURCE into OUT.json.

\b
  flypose-data convert --list                 the dataset cards
  flypose-data convert DATASET --help         the layout DATASET expects
  flypose-data convert generic --format coco|voc|yolo --person-class NAME SOURCE -o OUT.json
"""


@main.command("convert", help=CONVERT_HELP, add_help_option=False,
              context_settings={"ignore_unknown_options": False})
@click.argument("dataset", required=False)
@click.argument("source", required=False, type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), help="Output COCO person json.")
@click.option("--split", help="Split name (default: the card's default split).")
@click.option("--images-root", type=click.Path(path_type=Path), help="Image folder, if not where the card expects it.")
@click.option("--annotations", "annotations_glob", help="Annotation glob relative to SOURCE, overriding the card.")
@click.option("--strict", is_flag=True, help="Stop at the first problem (non-zero exit).")
@click.option("--verify-images", is_flag=True, help="Decode every image; report unreadable, truncated, wrong size.")
@click.option("--report", type=click.Path(path_type=Path), help="Report path (default OUT.report.json).")
@click.option("--point-box-size", type=float, help="Pseudo box side in px for point-labelled sources.")
@click.option("--format", "fmt", type=click.Choice(["coco", "voc", "yolo"]), help="generic only: the on-disk format.")
@click.option("--person-class", multiple=True, help="generic only: a class name (or YOLO id) that means person.")
@click.option("--ignore-class", multiple=True, help="generic only: a class that means don't-care.")
@click.option("--modality", type=click.Choice(["rgb", "thermal"]), default="rgb", help="generic only.")
@click.option("--list", "list_cards", is_flag=True, help="List the dataset cards.")
@click.option("--quiet", is_flag=True, help="Print nothing on success.")
@click.option("--help", "show_help", is_flag=True, help="Show this help, or DATASET's layout.")
@click.pass_context
def convert_cmd(ctx, dataset, source, output, split, images_root, annotations_glob, strict,
                verify_images, report, point_box_size, fmt, person_class, ignore_class,
                modality, list_cards, quiet, show_help):
    from .cards import card_names, load_card
    from .convert import convert, write_result
    from .generic import generic_card

    if list_cards:
        for name in card_names():
            card = load_card(name)
            flag = " (presumed format)" if card.data.get("status") == "presumed" else ""
            click.echo(f"{name:<16} {card.format:<13} {card.modality:<8} {card.data['title']}{flag}")
        return
    if show_help or dataset is None:
        if dataset and dataset != "generic":
            click.echo(load_card(dataset).describe_layout())
        else:
            click.echo(ctx.get_help())
        return
    if source is None or output is None:
        raise FlyposeError("convert needs DATASET SOURCE -o OUT.json "
                           f"(see 'flypose-data convert {dataset} --help')")
    if dataset == "generic":
        if not fmt or not person_class:
            raise FlyposeError("convert generic needs --format coco|voc|yolo and --person-class NAME")
        card = generic_card(fmt, list(person_class), list(ignore_class), modality)
        split = split or "all"
    else:
        card = load_card(dataset)
    result = convert(card, source, split=split, images_root=images_root,
                     annotations=annotations_glob, strict=strict, verify_images=verify_images,
                     point_box_size=point_box_size)
    report_path = write_result(result, output, report)
    _print_conversion(result, output, report_path, quiet)


if __name__ == "__main__":  # pragma: no cover
    main()
