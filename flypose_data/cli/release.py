"""release build|verify|diff: FlyPose-104 releases."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from .output import warn


@click.group("release")
def release_group() -> None:
    """Build, verify and diff FlyPose-104 releases."""


@release_group.command("build")
@click.argument("release_yaml", type=click.Path(path_type=Path))
@click.option("--annotations", required=True, type=click.Path(path_type=Path), help="The hand annotations (COCO).")
@click.option("--images", "images_dir", type=click.Path(path_type=Path),
              help="Folder of the images (not needed when --annotations is a built set's file).")
@click.option("-o", "--output", "dist", required=True, type=click.Path(path_type=Path), help="dist/ folder.")
@click.option("--hub", is_flag=True, help="Also write the release as a Hugging Face Hub dataset folder "
              "(Parquet rows and a dataset card, beside the release: NAME-vX.Y.Z-hub/).")
def release_build_cmd(release_yaml, annotations, images_dir, dist, hub):
    """Validate, normalise and package a release: folder, datasheet, Croissant, SHA256SUMS, zip."""
    from ..release.build import build_release

    built = build_release(release_yaml, annotations, images_dir, dist, hub=hub)
    warn(built.warnings)
    s = built.stats
    left = len(built.released.findings) if built.released is not None else len(built.report.findings)
    fixed = (f"; the input had {len(built.report.findings)}, the build repaired "
             + ", ".join(f"{code} x{n}" for code, n in sorted(built.fixed.items()))) if built.fixed else ""
    alt = s["altitude_m"]
    altitude = f"altitude {alt['min']:g}-{alt['max']:g} m" if alt["min"] is not None else "no altitudes"
    click.echo(f"{built.folder}: {s['images']} images, {s['persons']} persons, {altitude} "
               f"({left} validation warning(s) in the released file{fixed})")
    click.echo(f"zip {built.zip_path}")
    if built.hub_folder is not None:
        click.echo(f"Hub dataset folder {built.hub_folder} (datasets.load_dataset reads it; push it with "
                   "'hf upload OWNER/NAME FOLDER . --repo-type dataset')")


@release_group.command("verify")
@click.argument("path", type=click.Path(path_type=Path))
def release_verify_cmd(path):
    """Check a release folder, zip or Hub folder: checksums, schema, validator, Croissant or the card."""
    from ..release.verify import verify_release

    v = verify_release(path)
    for p in v.problems:
        click.echo(f"  problem: {p}")
    for n in v.notes:
        click.echo(f"  note: {n}")
    click.echo(f"  checked: {'; '.join(v.checks)}")
    for n in v.not_run:
        click.echo(f"  not checked: {n}")
    verdict = "FAILED" if v.problems else "NOT FULLY CHECKED" if v.not_run else "OK"
    click.echo(f"{path}: {verdict} ({len(v.checks)} check(s) ran{f', {len(v.not_run)} did not' if v.not_run else ''})")
    sys.exit(0 if v.ok else 1)


@release_group.command("diff")
@click.argument("old", type=click.Path(path_type=Path))
@click.argument("new", type=click.Path(path_type=Path))
@click.option("--json", "json_path", type=click.Path(path_type=Path), help="Write the full diff as JSON.")
def release_diff_cmd(old, new, json_path):
    """Images and annotations added, removed and changed between two releases."""
    from ..utils.io import write_json
    from ..release.diff import diff_releases, format_diff

    d = diff_releases(old, new)
    click.echo(format_diff(d))
    if json_path:
        write_json(json_path, d, indent=True)
