"""convert, build, stats: sources into the COCO person format, recipes into merged sets."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ..sources.ledger import missing_images_line
from ..utils.errors import FlyposeError
from .options import images_root_option
from .output import warn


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
    missing = missing_images_line(led.images_not_found(), str(result.layout.images_root))
    if missing:
        click.echo(f"  warning: {missing}")
    for w in led.warnings:
        click.echo(f"  warning: {w}")
    click.echo(f"wrote {out}\nreport {report}")


def _annotation_inputs(card, source: Path, split: str | None, annotations: str | None) -> list[Path]:
    """The annotation files a conversion will read (none when SOURCE cannot be resolved yet:
    convert then says why)."""
    from ..sources.layout import resolve_layout

    try:
        return list(resolve_layout(card, source, split, None, annotations).annotation_files)
    except FlyposeError:
        return []


CONVERT_HELP = """Convert one split of DATASET (a card name) found at SOURCE into OUT.json.

\b
  flypose-data convert --list                 the dataset cards
  flypose-data convert DATASET --help         the layout DATASET expects
  flypose-data convert generic --format coco|voc|yolo --person-class NAME SOURCE -o OUT.json
"""


@click.command("convert", help=CONVERT_HELP, add_help_option=False,
              context_settings={"ignore_unknown_options": False})
@click.argument("dataset", required=False)
@click.argument("source", required=False, type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), help="Output COCO person json.")
@click.option("--split", help="Split name; needed unless SOURCE's own name names one, or the card has only one.")
@images_root_option("Image folder, if not where the card expects it.")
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
    from ..sources.cards import card_names, load_card
    from ..convert.split import convert, write_result
    from ..sources.generic import generic_card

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
    from ..convert.split import report_path_for
    from ..utils.io import check_outputs

    inputs = {"SOURCE": source, **{f"annotation file {f.name}": f
                                   for f in _annotation_inputs(card, source, split, annotations_glob)}}
    check_outputs({"-o": output, "--report": report_path_for(output, report)}, inputs)
    result = convert(card, source, split=split, images_root=images_root,
                     annotations=annotations_glob, strict=strict, verify_images=verify_images,
                     point_box_size=point_box_size, progress=not quiet and sys.stderr.isatty())
    report_path = write_result(result, output, report)
    _print_conversion(result, output, report_path, quiet)


@click.command("build")
@click.argument("recipe", type=click.Path(path_type=Path))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(path_type=Path), help="Output folder.")
@click.option("--link", is_flag=True, help="Also build OUT/images/ as a symlink tree.")
@click.option("--copy", is_flag=True, help="Also build OUT/images/ as a copy.")
@click.option("--hash-images", is_flag=True, help="Find exact-duplicate images by content hash.")
@click.option("--strict", is_flag=True, help="Stop at the first conversion problem.")
@click.option("--quiet", is_flag=True, help="Print nothing on success.")
def build_cmd(recipe, out_dir, link, copy, hash_images, strict, quiet):
    """Convert, filter and merge the sources of RECIPE into one COCO person file per output set."""
    from ..build.merge import build
    from ..quality.stats import format_table

    result = build(recipe, out_dir, link=link, copy=copy, hash_images=hash_images, strict=strict,
                   progress=not quiet and sys.stderr.isatty())
    warn(result.notes)  # even with --quiet: a repaired cache is said, and images not found
    if quiet:
        return
    for name, rows in result.stats.items():
        n = result.counts[name]
        click.echo(f"\n{name} ({result.recipe.outputs[name].role}): {n['images']} images, "
                   f"{n['annotations']} annotations -> {result.set_files[name]}")
        click.echo(format_table(rows))
    click.echo("\nconversion (read = kept + don't-care + dropped):")
    for key, rep in sorted(result.summaries.items()):
        reasons = ", ".join(f"{r} {n}" for r, n in rep["dropped_by_reason"].items())
        problems = f"; {rep['image_problems']} image problem(s)" if rep["image_problems"] else ""
        click.echo(f"  {key:<24} {rep['read']:>6} = {rep['kept']} + {rep['ignored']} + {rep['dropped']}"
                   f"{f'  ({reasons})' if reasons else ''}{problems}")
    click.echo("\nfilters (read = kept + don't-care + dropped; objects, then images):")
    for key, led in result.ledgers.items():
        why = ", ".join([*(f"{r} {n}" for r, n in led["ignored_by_reason"].items() if r != "dont_care_in_source"),
                         *(f"dropped {r} {n}" for r, n in led["dropped_by_reason"].items())])
        repeats = (f"; 'repeat' copied {led['repeat_copies']} annotation(s) of {led.get('repeated_images', '?')} "
                   "image(s)" if led.get("repeat_copies") else "")
        click.echo(f"  {key:<24} {led['read']:>6} = {led['kept']} + {led['ignored']} + {led['dropped']}"
                   f"{f'  ({why})' if why else ''}; images {led['images_kept']} of {led['images_read']}{repeats}")
    click.echo(f"converted {len(result.converted)} source split(s), reused {len(result.reused)}; "
               f"reports in {out_dir / 'converted'}")
    click.echo(f"manifest {result.manifest_path}\nstats    {result.stats_path}")
    if link or copy:
        click.echo(f"images   {out_dir / 'images'}")


@click.command("stats")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--by", help="Group by an image attribute (e.g. source, modality, split).")
@click.option("--csv", "csv_path", type=click.Path(path_type=Path), help="Also write CSV.")
@click.option("--json", "json_path", type=click.Path(path_type=Path), help="Also write JSON.")
@click.option("--plot", "plot_path", type=click.Path(path_type=Path), help="PNG of the box-size distribution.")
def stats_cmd(file, by, csv_path, json_path, plot_path):
    """Images, persons, don't-care regions, box sizes, modality and altitude of a COCO person FILE."""
    from ..core import PersonSet
    from ..utils.io import atomic_write_bytes, check_outputs, write_json
    from ..quality.stats import compute_stats, format_table, plot_box_sizes, to_csv

    check_outputs({"--csv": csv_path, "--json": json_path, "--plot": plot_path}, {"FILE": file})

    persons = PersonSet.from_coco(file)
    rows = compute_stats(persons, by=by)
    click.echo(format_table(rows))
    if csv_path:
        atomic_write_bytes(csv_path, to_csv(rows).encode())
        click.echo(f"csv  {csv_path}")
    if json_path:
        write_json(json_path, rows, indent=True)
        click.echo(f"json {json_path}")
    if plot_path:
        plot_box_sizes(persons, plot_path, by=by or "source")
        click.echo(f"plot {plot_path}")
