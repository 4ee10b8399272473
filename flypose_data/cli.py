"""The command line: a thin layer over the Python API. Errors print one line, no traceback."""

from __future__ import annotations

import os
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
        except BrokenPipeError:  # output piped into `head` and the like: stop quietly
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            sys.exit(1)
        except OSError as exc:  # a file we could not read or write: name it, no traceback
            if ctx.obj and ctx.obj.get("debug"):
                raise
            where = exc.filename or ""
            click.echo(f"error: {where}{': ' if where else ''}{exc.strerror or exc}", err=True)
            sys.exit(2)


@click.group(cls=Group)
@click.version_option(__version__, prog_name="flypose-data")
@click.option("--debug", is_flag=True, help="Show tracebacks.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """flypose-data: aerial person detection and pose datasets in one COCO person format."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    if debug:  # libraries' own messages (FiftyOne's) are shown only then
        os.environ["FLYPOSE_DATA_DEBUG"] = "1"


_ALLOW_OTHER_SET = click.option("--allow-other-set", is_flag=True,
                                help="Use findings/results/eval files made from another set anyway (a warning says so).")


def _warn(warnings: list[str]) -> None:
    for w in warnings:
        click.echo(f"warning: {w}", err=True)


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
    for w in led.warnings:
        click.echo(f"  warning: {w}")
    click.echo(f"wrote {out}\nreport {report}")


def _annotation_inputs(card, source: Path, split: str | None, annotations: str | None) -> list[Path]:
    """The annotation files a conversion will read (none when SOURCE cannot be resolved yet:
    convert then says why)."""
    from .convert import resolve_layout
    from .errors import FlyposeError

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


@main.command("convert", help=CONVERT_HELP, add_help_option=False,
              context_settings={"ignore_unknown_options": False})
@click.argument("dataset", required=False)
@click.argument("source", required=False, type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), help="Output COCO person json.")
@click.option("--split", help="Split name; needed unless SOURCE's own name names one, or the card has only one.")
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
    from .convert import report_path_for
    from .io import check_outputs

    inputs = {"SOURCE": source, **{f"annotation file {f.name}": f
                                   for f in _annotation_inputs(card, source, split, annotations_glob)}}
    check_outputs({"-o": output, "--report": report_path_for(output, report)}, inputs)
    result = convert(card, source, split=split, images_root=images_root,
                     annotations=annotations_glob, strict=strict, verify_images=verify_images,
                     point_box_size=point_box_size, progress=not quiet and sys.stderr.isatty())
    report_path = write_result(result, output, report)
    _print_conversion(result, output, report_path, quiet)


@main.command("build")
@click.argument("recipe", type=click.Path(path_type=Path))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(path_type=Path), help="Output folder.")
@click.option("--link", is_flag=True, help="Also build OUT/images/ as a symlink tree.")
@click.option("--copy", is_flag=True, help="Also build OUT/images/ as a copy.")
@click.option("--hash-images", is_flag=True, help="Find exact-duplicate images by content hash.")
@click.option("--strict", is_flag=True, help="Stop at the first conversion problem.")
@click.option("--quiet", is_flag=True, help="Print nothing on success.")
def build_cmd(recipe, out_dir, link, copy, hash_images, strict, quiet):
    """Convert, filter and merge the sources of RECIPE into one COCO person file per output set."""
    from .build import build
    from .stats import format_table

    result = build(recipe, out_dir, link=link, copy=copy, hash_images=hash_images, strict=strict,
                   progress=not quiet and sys.stderr.isatty())
    _warn(result.notes)  # even with --quiet: a repaired cache is said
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


@main.command("stats")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--by", help="Group by an image attribute (e.g. source, modality, split).")
@click.option("--csv", "csv_path", type=click.Path(path_type=Path), help="Also write CSV.")
@click.option("--json", "json_path", type=click.Path(path_type=Path), help="Also write JSON.")
@click.option("--plot", "plot_path", type=click.Path(path_type=Path), help="PNG of the box-size distribution.")
def stats_cmd(file, by, csv_path, json_path, plot_path):
    """Images, persons, don't-care regions, box sizes, modality and altitude of a COCO person FILE."""
    from .core import PersonSet
    from .io import atomic_write_bytes, check_outputs, write_json
    from .stats import compute_stats, format_table, plot_box_sizes, to_csv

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


@main.command("eval")
@click.argument("gt", type=click.Path(path_type=Path))
@click.argument("results", type=click.Path(path_type=Path))
@click.option("--type", "iou_type", type=click.Choice(["bbox", "keypoints"]), default="bbox", show_default=True)
@click.option("--max-dets", help="Caps per image, e.g. 1,10,100, or 'auto' (from the most persons in one image).")
@click.option("--area-ranges", default="coco", show_default=True, help="coco, tiny (adds TinyPerson's), or a YAML/JSON file.")
@click.option("--sigmas", type=click.Path(path_type=Path), help="OKS sigmas: a YAML/JSON list or {keypoint: sigma}.")
@click.option("--by", help="Also evaluate per value of an image attribute (e.g. source).")
@click.option("--category", help="The category to evaluate: a name or an id, or 'all' (default: person, by name).")
@click.option("--json", "json_path", type=click.Path(path_type=Path), help="Write the numbers as JSON.")
@click.option("--plot", "plot_path", type=click.Path(path_type=Path), help="Write PR curves as PNG.")
def eval_cmd(gt, results, iou_type, max_dets, area_ranges, sigmas, by, category, json_path, plot_path):
    """Score RESULTS (a COCO results list) against GT exactly as pycocotools does, and more."""
    from .evaluate import evaluate, format_summary, plot_pr
    from .io import check_outputs, write_json

    check_outputs({"--json": json_path, "--plot": plot_path}, {"GT": gt, "RESULTS": results})

    res = evaluate(gt, results, iou_type, max_dets=max_dets, area_ranges=area_ranges, sigmas=sigmas, by=by,
                   category=category)
    click.echo(format_summary(res))
    if json_path:
        write_json(json_path, res.to_dict(), indent=True)  # with `set`: which set the stats are about
        click.echo(f"json {json_path}")
    if plot_path:
        plot_pr(res, plot_path)
        click.echo(f"plot {plot_path}")


@main.command("eval-table")
@click.argument("suite", type=click.Path(path_type=Path))
@click.option("--format", "fmt", type=click.Choice(["markdown", "csv", "json"]), default="markdown", show_default=True)
@click.option("--digits", default=2, show_default=True, help="Decimals of the markdown table (the paper shows 2).")
def eval_table_cmd(suite, fmt, digits):
    """AP and AR per test set of SUITE.yaml and their weighted average, as in the paper's Table 2."""
    from .eval_table import format_csv, format_markdown, run_suite
    from .io import dumps_json

    table = run_suite(suite)
    if fmt == "json":
        click.echo(dumps_json(table.to_dict(), indent=True).decode(), nl=False)
    else:
        click.echo(format_markdown(table, digits) if fmt == "markdown" else format_csv(table), nl=fmt == "markdown")


@main.command("augment-preview")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--images-root", type=click.Path(path_type=Path),
              help="Folder the file_names are relative to (not needed for a built set's file).")
@click.option("--preset", default="aerial_pose", show_default=True, help="aerial_pose, aerial_detection, or a YAML file.")
@click.option("-n", "n", default=16, show_default=True, type=click.IntRange(min=1),
              help="Samples (persons for pose presets, images otherwise).")
@click.option("--seed", default=0, show_default=True)
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path), help="PNG grid to write.")
def augment_preview_cmd(dataset, images_root, preset, n, seed, output):
    """A before/after grid of an augmentation preset, with boxes and skeletons drawn."""
    from .preview import write_preview

    click.echo(f"wrote {write_preview(dataset, images_root, output, preset, n, seed)}")


@main.command("validate")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--images-root", type=click.Path(path_type=Path),
              help="Also check the image files (a built set's file finds them through its manifest).")
@click.option("--margin", default=0.1, show_default=True, help="kpt.outside_box tolerance, as a fraction of the box.")
@click.option("--json", "json_path", type=click.Path(path_type=Path), help="Write every finding as JSON.")
@click.option("--fix", "fix_path", type=click.Path(path_type=Path), help="Write a copy with the safe repairs applied.")
@click.option("--examples", default=3, show_default=True, help="Examples shown per finding code.")
def validate_cmd(file, images_root, margin, json_path, fix_path, examples):
    """Lint a COCO person FILE (boxes or pose). Exit 0 clean, 1 errors found, 2 unusable input."""
    from .io import check_outputs, write_json
    from .validate import format_report, validate_file, write_fixed

    check_outputs({"--json": json_path, "--fix": fix_path}, {"FILE": file})

    report, data = validate_file(file, images_root=images_root, margin=margin)
    click.echo(format_report(report, examples))
    if json_path:
        from .core.identity import KEY, identity

        doc = report.to_dict()
        if isinstance(data, dict) and isinstance(data.get("images"), list):
            doc[KEY] = identity(data["images"], file)  # which set the findings are about (core.identity)
        write_json(json_path, doc, indent=True)
        click.echo(f"json {json_path}")
    if fix_path and data is not None:
        changed = write_fixed(data, file, fix_path)
        click.echo(f"fixed copy {fix_path}: " + (", ".join(f"{k} x{n}" for k, n in changed.items()) or "nothing to repair"))
    sys.exit(report.exit_code)


def _data_arg(data: Path, set_name: str | None):
    """DATA is a COCO file, or a build folder with --set NAME."""
    if set_name is not None:
        from .core import BuiltSet

        return BuiltSet(data, set_name)
    if data.is_dir():
        raise click.UsageError(f"{data} is a folder: name one of its sets with --set NAME, or pass a COCO file")
    return data


@main.command("inspect")
@click.argument("data", type=click.Path(path_type=Path))
@click.option("--set", "set_name", help="With DATA a build folder: the output set to load.")
@click.option("--images-root", type=click.Path(path_type=Path), help="Image folder (not needed for a built set).")
@click.option("--results", type=click.Path(path_type=Path), help="COCO results to add as predictions, matched TP/FP/FN.")
@click.option("--findings", type=click.Path(path_type=Path), help="A 'validate --json' output: findings become tags.")
@click.option("--name", help="FiftyOne dataset name (default flypose-<build>-<set> for a built set, else "
                             "flypose-<file stem>); an existing one is replaced.")
@click.option("--threshold", default=0.5, show_default=True, help="IoU (boxes) or OKS (keypoints) of a match.")
@click.option("--launch", is_flag=True, help="Serve the FiftyOne App on 127.0.0.1 and wait (Ctrl-C stops).")
@click.option("--port", default=5151, show_default=True)
@_ALLOW_OTHER_SET
def inspect_cmd(data, set_name, images_root, results, findings, name, threshold, launch, port, allow_other_set):
    """Load a set (and predictions, and validator findings) into a persistent FiftyOne dataset."""
    from .inspection import launch as launch_app
    from .inspection import to_fiftyone

    said: list[str] = []
    ds = to_fiftyone(_data_arg(data, set_name), images_root=images_root, results=results, findings=findings,
                     name=name, threshold=threshold, allow_other_set=allow_other_set, warnings=said)
    _warn(said)
    gt = ds.count("ground_truth.detections")
    line = f"FiftyOne dataset {ds.name!r}: {len(ds)} samples, {gt} ground-truth objects"
    if "ground_truth_keypoints" in ds.get_field_schema():
        line += f", {ds.count('ground_truth_keypoints.keypoints')} with keypoints"
    if results is not None:
        field = "predictions_keypoints.keypoints" if "predictions_keypoints" in ds.get_field_schema() else "predictions.detections"
        ev = ds.count_values(f"{field}.eval")
        line += f"; {ds.count(field)} predictions (tp {ev.get('tp', 0)}, fp {ev.get('fp', 0)}, fn {int(ds.sum('eval_fn'))})"
    click.echo(line)
    if launch:
        debug = bool(click.get_current_context().find_root().obj.get("debug"))
        launch_app(ds, port=port, quiet=not debug,
                   on_ready=lambda url: click.echo(f"App at {url} (Ctrl-C to stop)"))


@main.command("render")
@click.argument("data", type=click.Path(path_type=Path))
@click.option("--set", "set_name", help="With DATA a build folder: the output set to draw.")
@click.option("--images-root", type=click.Path(path_type=Path), help="Image folder (not needed for a built set).")
@click.option("--results", type=click.Path(path_type=Path), help="COCO results to draw, coloured by their match.")
@click.option("--where", multiple=True, help="Keep images whose attribute matches, e.g. source=visdrone, altitude_m>30.")
@click.option("--sort", type=click.Choice(["id", "errors", "persons"]), default="id", show_default=True,
              help="errors: most false positives + missed persons first (needs --results).")
@click.option("-n", "n", type=click.IntRange(min=1), help="At most N images (default all; 48 with --grid).")
@click.option("--grid", "as_grid", is_flag=True, help="One contact sheet OUT/grid.png instead of one PNG per image.")
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(path_type=Path), help="Output folder.")
@_ALLOW_OTHER_SET
def render_cmd(data, set_name, images_root, results, where, sort, n, as_grid, out_dir, allow_other_set):
    """Overlays: boxes, skeletons, don't-care regions and predictions drawn on the images, as PNG."""
    from .overlay import render_set

    target = _data_arg(data, set_name)
    target = target.file if hasattr(target, "file") else target
    said: list[str] = []
    written = render_set(target, out_dir, images_root=images_root, results=results, where=list(where), sort=sort,
                         n=n, as_grid=as_grid, progress=sys.stderr.isatty(), allow_other_set=allow_other_set,
                         warnings=said)
    _warn(said)
    click.echo(f"wrote {len(written)} PNG file(s) to {out_dir}")


@main.command("report")
@click.argument("data", type=click.Path(path_type=Path))
@click.option("--set", "set_name", help="With DATA a build folder: the output set.")
@click.option("--images-root", type=click.Path(path_type=Path), help="Image folder for thumbnails (not needed for a built set).")
@click.option("--findings", type=click.Path(path_type=Path), help="A 'validate --json' output.")
@click.option("--eval", "eval_json", type=click.Path(path_type=Path), help="An 'eval --json' output.")
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path), help="The HTML file to write.")
@_ALLOW_OTHER_SET
def report_cmd(data, set_name, images_root, findings, eval_json, output, allow_other_set):
    """One self-contained HTML page: counts, per-source table, plots, visibility, findings, scores."""
    from .io import check_outputs
    from .report import write_report

    target = _data_arg(data, set_name)
    target = target.file if hasattr(target, "file") else target
    check_outputs({"-o": output}, {"DATA": target, "--findings": findings, "--eval": eval_json})
    said: list[str] = []
    written = write_report(target, output, images_root=images_root, findings=findings, eval_json=eval_json,
                           allow_other_set=allow_other_set, warnings=said)
    _warn(said)
    click.echo(f"wrote {written}")


@main.group("train")
def train_group() -> None:
    """Train the paper's models on built sets (needs the [train] extra: torch, transformers)."""


def _train(kind: str, config: Path, resume: bool, eval_only: bool) -> None:
    from .train import require_train_extra

    require_train_extra()
    if kind == "detector":
        from .train.detector import train_detector as run
    else:
        from .train.pose import train_pose as run
    res = run(config, resume=resume, progress=sys.stderr.isatty(), eval_only=eval_only)
    if os.environ.get("RANK", "0") != "0":
        return  # under torchrun / accelerate launch the main process says what was done
    if eval_only:
        click.echo(f"scored the starting model; log {res.log}")
    elif res.steps_this_run != res.steps:
        click.echo(f"trained {res.steps_this_run} steps (the run is at step {res.steps}, {res.epochs} epoch(s) "
                   f"complete); log {res.log}")
    else:
        click.echo(f"trained {res.steps} steps, {res.epochs} epoch(s) complete; log {res.log}")
    for t in res.tables:
        click.echo(f"table {t}")
    if res.best_score is not None and not eval_only:
        click.echo(f"best weighted AP {res.best_score:.4f}: {res.output / 'checkpoints' / 'best'}")


_RESUME = click.option("--resume", is_flag=True, help="Continue the run in the config's output folder from checkpoints/last.")
_EVAL_ONLY = click.option("--eval-only", is_flag=True,
                          help="Evaluate the starting model (model.checkpoint) on the eval sets; no training.")


@train_group.command("detector")
@click.argument("config", type=click.Path(path_type=Path))
@_RESUME
@_EVAL_ONLY
def train_detector_cmd(config, resume, eval_only):
    """RT-DETRv2 (GIoU or NWD loss) on a build's train set, evaluated per epoch on its test sets."""
    _train("detector", config, resume, eval_only)


@train_group.command("pose")
@click.argument("config", type=click.Path(path_type=Path))
@_RESUME
@_EVAL_ONLY
def train_pose_cmd(config, resume, eval_only):
    """ViTPose top-down on a build's pose set, evaluated per epoch on GT (and detected) boxes."""
    _train("pose", config, resume, eval_only)


@main.group("export")
def export_group() -> None:
    """A built set in the formats other trainers read."""


@export_group.command("yolo")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--images-root", type=click.Path(path_type=Path), help="Not needed for a built set's file.")
@click.option("--dont-care", type=click.Choice(["fill", "list"]), default="fill", show_default=True,
              help="fill: don't-care regions filled in copies of their images; list: listed in dont_care.json.")
@click.option("--copy", is_flag=True, help="Copy the images instead of linking them.")
@click.option("--val", "val_set", type=click.Path(path_type=Path), help="A set to validate on: val.txt, data.yaml's val.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True)
def export_yolo_cmd(dataset, images_root, dont_care, copy, val_set, output):
    """images/ (links), labels/ (class 0, normalised cx cy w h), images.txt, val.txt, data.yaml."""
    from .export import export_yolo
    from .io import check_outputs

    check_outputs({"-o": output}, {"DATASET": dataset, "--val": val_set})
    click.echo(export_yolo(dataset, output, images_root=images_root, dont_care=dont_care, copy=copy, val=val_set,
                           val_images_root=images_root).summary())


def _config_export(name: str, what: str, help_text: str):
    """`export rtdetr-config` and `export mmpose-config`: TRAIN_SET [--val SET] -o DIR."""
    def command(train_set, val_set, output):
        from . import export

        click.echo(f"wrote {getattr(export, name)(train_set, output, val=val_set)}")

    command.__doc__ = help_text
    command = click.option("-o", "--output", type=click.Path(path_type=Path), required=True)(command)
    command = click.option("--val", "val_set", type=click.Path(path_type=Path), help=f"A built {what} to validate on.")(command)
    command = click.argument("train_set", type=click.Path(path_type=Path))(command)
    return command


export_group.command("rtdetr-config")(_config_export(
    "export_rtdetr_config", "set", "The official RT-DETRv2 repository's dataset yaml over built sets (num_classes 1)."))
export_group.command("mmpose-config")(_config_export(
    "export_mmpose_config", "pose set", "An mmpose 1.x top-down dataset config (Python) over built pose sets."))


@export_group.command("onnx")
@click.argument("checkpoint", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True)
@click.option("--input-size", type=int, help="Detector input side, a multiple of 32 (default 1280, the released "
                                             "model's); not for a pose checkpoint (256x192).")
def export_onnx_cmd(checkpoint, output, input_size):
    """A detector or pose checkpoint as ONNX with the released FlyPose models' contract, checked with onnxruntime."""
    from .train import require_train_extra

    require_train_extra()
    from .train.onnx_export import export_onnx

    res = export_onnx(checkpoint, output, input_size=input_size)
    click.echo(f"wrote {res['output']} ({res['kind']}; onnxruntime vs PyTorch max difference "
               + ", ".join(f"{d:.1e}" for d in res["max_abs_diff"]) + ")")


@main.command("predict")
@click.argument("source")
@click.option("--detector", "detector_path", type=click.Path(path_type=Path), help="A detector checkpoint folder or .onnx.")
@click.option("--pose", "pose_path", type=click.Path(path_type=Path), help="A pose checkpoint folder or .onnx.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="COCO results .json.")
@click.option("--render", "render_out", type=click.Path(path_type=Path), help="Overlays: a folder of PNGs, or a video file for a video source.")
@click.option("--images-root", type=click.Path(path_type=Path), help="For a COCO file that is not a built set.")
@click.option("--det-threshold", type=click.FloatRange(0, 1), default=0.7, show_default=True)
@click.option("--nms", "nms_iou", type=click.FloatRange(0, 1), default=0.3, show_default=True,
              help="IoU of the NMS after the detector.")
@click.option("--kpt-threshold", type=click.FloatRange(0, 1), default=0.2, show_default=True)
@click.option("--det-size", type=click.IntRange(min=32), help="Input side of a detector checkpoint (default: the "
                                                            "size it was trained at).")
@click.option("--padding", type=click.FloatRange(min=0, min_open=True),
              help="Pose crop padding (default: the model's own, saved with it; else 1.1, the released model's).")
@click.option("--convention", type=click.Choice(["udp", "flypose-reference"]),
              help="Crop, decode and box post-processing: 'udp' (models trained here, the default) or "
                   "'flypose-reference' (the authors' inference code, for their released ONNX files).")
@click.option("--flip-test", is_flag=True, help="Average each crop with its mirror (slower).")
@click.option("--batch", type=click.IntRange(min=1), default=64, show_default=True, help="Most person crops per pose call.")
@click.option("--max-frames", type=click.IntRange(min=1), help="Stop after N frames (streams run until Ctrl-C otherwise).")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
def predict_cmd(source, detector_path, pose_path, output, render_out, images_root, det_threshold, nms_iou,
                kpt_threshold, det_size, padding, convention, flip_test, batch, max_frames, device):
    """Detector then pose on SOURCE: an image, a folder, a COCO file or built set, a video, or a stream URL."""
    import hashlib

    from .io import atomic_write_bytes, check_outputs, check_outside, dumps_json, write_json
    from .predict.models import load_detector, load_pose
    from .predict.pipeline import is_stream, predict

    frames_path = output.with_name(output.stem + ".frames.json")
    check_outputs({"-o": output, "its frames file": frames_path},
                  {"--detector": detector_path, "--pose": pose_path, **({} if is_stream(source) else {"SOURCE": source})})
    check_outside({"-o": output}, {"--detector": detector_path, "--pose": pose_path})
    if pose_path:
        from .predict.models import resolve_setting

        convention, said = resolve_setting(pose_path, "convention", convention, "udp", "--convention")
        _warn([w for w in (resolve_setting(pose_path, "padding", padding, None, "--padding")[1], said) if w])
    convention = convention or "udp"
    detector = load_detector(detector_path, det_size, device) if detector_path else None
    pose = load_pose(pose_path, device, padding=padding, flip_test=flip_test, batch=batch,
                     convention=convention) if pose_path else None
    res = predict(source, detector, pose, images_root=images_root, det_threshold=det_threshold, nms_iou=nms_iou,
                  kpt_threshold=kpt_threshold, max_frames=max_frames, render=render_out, convention=convention)
    _warn([f"frame {f['id']} not predicted: {f['error']}" for f in res.frames if "error" in f])
    # The two files belong together: the previous run's frames file goes first, so a kill between
    # the writes never leaves it beside these results, and the new one records the results' hash.
    frames_path.unlink(missing_ok=True)
    results_bytes = dumps_json(res.results)
    atomic_write_bytes(output, results_bytes)
    # res.meta: a COCO source's set identity (core.identity), so consumers can tell which set these are about
    write_json(frames_path, {"source": source, "frames": res.frames, "dropped_frames": res.dropped_frames,
                             "results_sha256": hashlib.sha256(results_bytes).hexdigest(), **res.meta}, indent=True)
    done = sum(1 for f in res.frames if "error" not in f)
    fps = done / res.seconds if res.seconds else 0.0
    behind = f", {res.dropped_frames} stream frame(s) dropped while behind" if res.dropped_frames else ""
    unread = f" ({len(res.frames) - done} not readable, listed in the frames file)" if done < len(res.frames) else ""
    click.echo(f"{done} frame(s){unread}, {len(res.results)} {res.kind} result(s) in {res.seconds:.1f} s "
               f"({fps:.1f} frames/s{behind}); wrote {output} and {frames_path}")


@main.group("release")
def release_group() -> None:
    """Build, verify and diff FlyPose-104 releases."""


@release_group.command("build")
@click.argument("release_yaml", type=click.Path(path_type=Path))
@click.option("--annotations", required=True, type=click.Path(path_type=Path), help="The hand annotations (COCO).")
@click.option("--images", "images_dir", type=click.Path(path_type=Path),
              help="Folder of the images (not needed when --annotations is a built set's file).")
@click.option("-o", "--output", "dist", required=True, type=click.Path(path_type=Path), help="dist/ folder.")
def release_build_cmd(release_yaml, annotations, images_dir, dist):
    """Validate, normalise and package a release: folder, datasheet, Croissant, SHA256SUMS, zip."""
    from .release import build_release

    built = build_release(release_yaml, annotations, images_dir, dist)
    _warn(built.warnings)
    s = built.stats
    left = len(built.released.findings) if built.released is not None else len(built.report.findings)
    fixed = (f"; the input had {len(built.report.findings)}, the build repaired "
             + ", ".join(f"{code} x{n}" for code, n in sorted(built.fixed.items()))) if built.fixed else ""
    click.echo(f"{built.folder}: {s['images']} images, {s['persons']} persons, altitude "
               f"{s['altitude_m']['min']:g}-{s['altitude_m']['max']:g} m "
               f"({left} validation warning(s) in the released file{fixed})")
    click.echo(f"zip {built.zip_path}")


@release_group.command("verify")
@click.argument("path", type=click.Path(path_type=Path))
def release_verify_cmd(path):
    """Check a release folder or zip: checksums, schema, validator, Croissant."""
    from .release import verify_release

    v = verify_release(path)
    for p in v.problems:
        click.echo(f"  problem: {p}")
    for n in v.notes:
        click.echo(f"  note: {n}")
    click.echo(f"{path}: {'OK' if v.ok else 'FAILED'} ({v.files} files checked)")
    sys.exit(0 if v.ok else 1)


@release_group.command("diff")
@click.argument("old", type=click.Path(path_type=Path))
@click.argument("new", type=click.Path(path_type=Path))
@click.option("--json", "json_path", type=click.Path(path_type=Path), help="Write the full diff as JSON.")
def release_diff_cmd(old, new, json_path):
    """Images and annotations added, removed and changed between two releases."""
    from .io import write_json
    from .release import diff_releases, format_diff

    d = diff_releases(old, new)
    click.echo(format_diff(d))
    if json_path:
        write_json(json_path, d, indent=True)


@main.group("annotate")
def annotate_group() -> None:
    """Pre-labels into Label Studio (or CVAT), corrections back: the annotation round trip."""


_TOKEN_FILE = click.option("--token-file", type=click.Path(path_type=Path),
                           help="A file holding the Label Studio token (else LABEL_STUDIO_API_KEY or "
                                "LABEL_STUDIO_TOKEN_FILE); never the token itself on the command line.")
_URL = click.option("--url", default="http://127.0.0.1:8080", show_default=True, help="The Label Studio server.")
_DOC_ROOT = click.option("--document-root", type=click.Path(path_type=Path),
                         help="The folder Label Studio serves local files from (default: "
                              "$LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT, as the server has it).")


@annotate_group.command("config")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="The labeling config XML.")
def annotate_config_cmd(output):
    """The Label Studio labeling config: person and dont_care boxes, 17 keypoints, visibility."""
    from .annotate.labelstudio import label_config
    from .io import atomic_write_bytes

    atomic_write_bytes(output, label_config().encode())
    click.echo(f"wrote {output}")


@annotate_group.command("tasks")
@click.argument("data", type=click.Path(path_type=Path))
@click.option("--set", "set_name", help="With DATA a build folder: the output set.")
@click.option("--images-root", type=click.Path(path_type=Path), help="Image folder (not needed for a built set).")
@click.option("--results", type=click.Path(path_type=Path), help="COCO results (e.g. from predict) as the pre-labels.")
@click.option("--detector", "detector_path", type=click.Path(path_type=Path), help="Run this detector for the pre-labels.")
@click.option("--pose", "pose_path", type=click.Path(path_type=Path), help="Run this pose model for the pre-labels.")
@click.option("--det-threshold", type=float, default=0.3, show_default=True, help="With --detector: the lowest box score kept.")
@click.option("--findings", type=click.Path(path_type=Path), help="A 'validate --json' output, for --priority findings.")
@click.option("--priority", type=click.Choice(["findings", "errors", "uncertainty", "order"]), default="order",
              show_default=True, help="Which tasks come first.")
@click.option("-n", "limit", type=click.IntRange(min=1), help="Only the first N tasks of the queue.")
@click.option("--kpt-threshold", type=float, default=0.2, show_default=True, help="Points above it become pre-labels.")
@_DOC_ROOT
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Label Studio tasks .json.")
@_ALLOW_OTHER_SET
def annotate_tasks_cmd(data, set_name, images_root, results, detector_path, pose_path, det_threshold, findings,
                       priority, limit, kpt_threshold, document_root, output, allow_other_set):
    """Label Studio tasks for DATA's images: model pre-labels as predictions, or its own annotations to correct."""
    from .annotate.roundtrip import make_review_tasks, predict_prelabels
    from .io import check_outputs, write_json

    if results and (detector_path or pose_path):
        raise click.UsageError("give --results or --detector/--pose, not both")
    source = _data_arg(data, set_name)
    check_outputs({"-o": output}, {"DATA": data if set_name is None else None, "--results": results,
                                   "--findings": findings})
    prelabels = None
    if detector_path or pose_path:
        prelabels = predict_prelabels(source, detector_path, pose_path, images_root, det_threshold=det_threshold,
                                      kpt_threshold=kpt_threshold, with_flip_spread=priority == "uncertainty")
    said: list[str] = []
    tasks = make_review_tasks(source, images_root=images_root, root=document_root, results=results,
                              prelabels=prelabels, findings=findings, priority=priority, limit=limit,
                              kpt_threshold=kpt_threshold, allow_other_set=allow_other_set, warnings=said)
    _warn(said)
    write_json(output, tasks, indent=True)
    what = "predictions" if (results or prelabels) else "pre-filled annotations"
    worst = tasks[0]["data"] if tasks else None
    head = f"; first: {worst['flypose_file_name']} ({worst['flypose_reason']})" if worst and worst["flypose_reason"] else ""
    click.echo(f"{len(tasks)} task(s) with {what}, ordered by {priority}{head}; wrote {output}")


@annotate_group.command("push")
@click.argument("tasks", type=click.Path(path_type=Path))
@_URL
@click.option("--project", "project_name", required=True, help="The project's title (created when missing).")
@_DOC_ROOT
@_TOKEN_FILE
def annotate_push_cmd(tasks, url, project_name, document_root, token_file):
    """Create the project (with the labeling config) and import TASKS; images are served from local files."""
    from .annotate.client import connect, push, read_token
    from .annotate.roundtrip import document_root as resolve_root
    from .io import read_json

    items = read_json(tasks)
    if not isinstance(items, list):
        raise FlyposeError(f"{tasks}: not a list of tasks ('flypose-data annotate tasks' writes them)")
    root = resolve_root(document_root)
    server = connect(url, read_token(token_file))
    r = push(server, items, project_name, root)
    click.echo(f"project {project_name!r} (id {r.project_id}{', created' if r.created else ''}): imported "
               f"{r.imported} task(s)" + (f", {r.already_there} already there" if r.already_there else "")
               + f"; images from local storage {', '.join(r.storages)}")
    click.echo(f"open {server.url}/projects/{r.project_id}/data")


def _correction_options(base_help: str):
    """--base, -o, --changes, --margin: every command that reads corrections back."""
    def wrap(fn):
        for opt in reversed((
            click.option("--base", type=click.Path(path_type=Path), required=True, help=base_help),
            click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="The corrected COCO set."),
            click.option("--changes", type=click.Path(path_type=Path), help="The change log (default OUT.changes.json)."),
            click.option("--margin", default=0.1, show_default=True,
                         help="How far (of the box) a keypoint may lie outside its box."))):
            fn = opt(fn)
        return fn
    return wrap


def _read_back(read, base: Path, output: Path, changes: Path | None, source: Path | None = None,
               keep_export: Path | None = None) -> None:
    """Refuse outputs over inputs first, then read, write the change log and the set, and say what changed."""
    from .annotate.corrections import format_change_log
    from .annotate.roundtrip import check_correction_outputs, write_corrections

    changes = check_correction_outputs(output, base, changes, source, keep_export)
    corrected, log = read()
    write_corrections(corrected, log, output, changes)
    click.echo(format_change_log(log))
    click.echo(f"wrote {output} ({len(corrected.persons)} images, {len(corrected.persons.annotation_records)} "
               f"annotations) and the change log {changes}")


@annotate_group.command("pull")
@_URL
@click.option("--project", "project_name", required=True, help="The project's title.")
@_correction_options("The set the tasks were made from.")
@click.option("--export", "export_copy", type=click.Path(path_type=Path), help="Also keep the raw export here.")
@_TOKEN_FILE
def annotate_pull_cmd(url, project_name, base, output, changes, margin, export_copy, token_file):
    """Export the project and write the corrected set and its change log."""
    from .annotate.client import connect, export_tasks, read_token
    from .annotate.roundtrip import import_corrections
    from .io import write_json

    def read():
        server = connect(url, read_token(token_file))
        tasks, annotators = export_tasks(server, project_name)
        got = import_corrections(tasks, base, f"{server.url} project {project_name!r}", annotators=annotators,
                                 margin=margin)
        if export_copy:
            write_json(export_copy, tasks, indent=True)
        return got

    _read_back(read, base, output, changes, keep_export=export_copy)


@annotate_group.command("import")
@click.argument("export", type=click.Path(path_type=Path))
@_correction_options("The set the tasks were made from.")
def annotate_import_cmd(export, base, output, changes, margin):
    """A Label Studio JSON export saved from the UI, read back as 'pull' does."""
    from .annotate.labelstudio import read_export
    from .annotate.roundtrip import import_corrections

    _read_back(lambda: import_corrections(read_export(export), base, str(export), margin=margin),
               base, output, changes, export)


@annotate_group.command("serve")
@click.option("--detector", "detector_path", type=click.Path(path_type=Path), required=True,
              help="A detector checkpoint folder or .onnx.")
@click.option("--pose", "pose_path", type=click.Path(path_type=Path), help="A pose checkpoint folder or .onnx.")
@click.option("--port", default=9090, show_default=True, help="Port on 127.0.0.1.")
@click.option("--det-threshold", type=float, default=0.3, show_default=True)
@click.option("--kpt-threshold", type=float, default=0.2, show_default=True)
@_DOC_ROOT
def annotate_serve_cmd(detector_path, pose_path, port, det_threshold, kpt_threshold, document_root):
    """Label Studio's ML backend on 127.0.0.1: pre-labels from the models as a task opens."""
    from .annotate.backend import Backend, make_server
    from .annotate.roundtrip import document_root as resolve_root
    from .predict.models import load_detector, load_pose

    root = resolve_root(document_root)
    version = "flypose-data " + " + ".join(p.name for p in (detector_path, pose_path) if p)
    backend = Backend(load_detector(detector_path), load_pose(pose_path) if pose_path else None, root,
                      model_version=version, det_threshold=det_threshold, kpt_threshold=kpt_threshold)
    server, _ = make_server(backend, port)
    click.echo(f"ML backend {version} on http://127.0.0.1:{port} (images from {root}); in Label Studio: "
               f"Settings > Model > Connect model, URL http://127.0.0.1:{port}. Ctrl-C stops.")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


@annotate_group.command("agreement")
@click.argument("export", type=click.Path(path_type=Path))
@click.option("--base", type=click.Path(path_type=Path), required=True, help="The set the tasks were made from.")
@click.option("--sigmas", type=click.Path(path_type=Path), help="Reference sigmas for the agreement (default COCO's).")
@click.option("--min-pairs", default=5, show_default=True, help="Fewer pairs keep the reference sigma.")
@click.option("--json", "json_path", type=click.Path(path_type=Path), help="Write the whole report as JSON.")
@click.option("--sigmas-out", type=click.Path(path_type=Path), help="Write {keypoint: sigma}, for 'eval --sigmas'.")
def annotate_agreement_cmd(export, base, sigmas, min_pairs, json_path, sigmas_out):
    """Per-keypoint agreement of tasks annotated twice, and the OKS sigmas it implies."""
    from .annotate.agreement import agreement, format_agreement
    from .annotate.labelstudio import read_export
    from .core import PersonSet
    from .evaluate import parse_sigmas
    from .io import check_outputs, write_json

    check_outputs({"--json": json_path, "--sigmas-out": sigmas_out}, {"EXPORT": export, "--base": base,
                                                                       "--sigmas": sigmas})
    ref = parse_sigmas(str(sigmas), 17) if sigmas else None
    report = agreement(read_export(export), PersonSet.from_coco(base), str(export), sigmas=ref, min_pairs=min_pairs)
    click.echo(format_agreement(report))
    if json_path:
        write_json(json_path, report, indent=True)
    if sigmas_out:
        write_json(sigmas_out, report["sigmas"], indent=True)
        click.echo(f"wrote {sigmas_out} (use it with 'flypose-data eval ... --type keypoints --sigmas {sigmas_out}')")


@annotate_group.command("cvat-export")
@click.argument("data", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="The CVAT XML to write.")
def annotate_cvat_export_cmd(data, output):
    """DATA as 'CVAT for images 1.1' XML (boxes, skeletons grouped with them, visibility flags)."""
    from .annotate.cvat import write_cvat_xml
    from .core import PersonSet
    from .io import check_outputs

    check_outputs({"-o": output}, {"DATA": data})
    persons = PersonSet.from_coco(data)
    write_cvat_xml(persons, output)
    click.echo(f"wrote {output} ({len(persons)} images, {len(persons.annotation_records)} annotations)")


@annotate_group.command("cvat-import")
@click.argument("xml", type=click.Path(path_type=Path))
@_correction_options("The set the CVAT task was made from.")
def annotate_cvat_import_cmd(xml, base, output, changes, margin):
    """A 'CVAT for images 1.1' export read back onto its base set, with the change log."""
    from .annotate.roundtrip import import_cvat

    _read_back(lambda: import_cvat(xml, base, margin), base, output, changes, xml)


if __name__ == "__main__":  # pragma: no cover
    main()
