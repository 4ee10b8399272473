"""Where the images of a COCO file lie: a plain folder, or a build output read through its manifest.

Both answer the same two questions, so every command that reads images takes either:
`path(file_name)` (None for a name that is absolute, climbs out with '..' or holds a NUL byte) and `allows(path)`
(the file, symlinks resolved, lies inside a root the user or the manifest named).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Protocol

from ..utils.errors import FlyposeError
from ..utils.images import RootGuard, decode_image, safe_relative
from ..utils.io import read_json
from .person_set import PersonSet

MANIFEST = "manifest.json"
# written by `build` just before it moves its new sets into place, removed just after: while it
# exists the folder may hold new sets beside the old manifest, and the next build finishes the move
BUILD_JOURNAL = ".build-journal.json"


def refuse_interrupted_build(out_dir: Path) -> None:
    if (out_dir / BUILD_JOURNAL).exists():
        raise FlyposeError(f"{out_dir}: a build was killed while it moved its new sets into place; run the same "
                           "'flypose-data build' again to finish it (nothing is lost)")


class ImageLocator(Protocol):
    def path(self, file_name: str) -> Path | None: ...

    def allows(self, path: Path) -> bool: ...

    def describe(self) -> str: ...


def split_merged_name(file_name: str) -> tuple[str, str]:
    """'source/split/rel/path.jpg' -> ('source/split', 'rel/path.jpg')."""
    parts = file_name.split("/", 2)
    if len(parts) != 3:
        raise FlyposeError(f"image {file_name!r} is not named '<source>/<split>/<file>' as a built set's are")
    return f"{parts[0]}/{parts[1]}", parts[2]


def merged_image_path(roots: dict[str, Path], file_name: str) -> str:
    """The real path of a merged set's image, from its prefix -> images root table (the one rule
    for a built set's image paths: the build and `BuiltSet` both use it)."""
    prefix, rel = split_merged_name(file_name)
    return os.path.join(str(roots[prefix]), rel)


def _manifest_roots(manifest: dict) -> list[Path]:
    return [Path(r) for out in manifest.get("outputs", {}).values() for r in out.get("image_roots", {}).values()]


class ImageFolder:
    """Images named relative to one folder. When the folder is a build's `images/` tree
    (`build --link` or `--copy`), a symlink in it may resolve into any image root its manifest
    names; a link that leaves those roots is refused, as any link out of the folder is."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        manifest = self.root.parent / MANIFEST
        also: list[Path] = []
        if manifest.is_file():
            data = read_json(manifest)
            if isinstance(data, dict) and data.get("images_dir") == self.root.name:
                also = _manifest_roots(data)
        self.guard = RootGuard(self.root, *also)

    def path(self, file_name: str) -> Path | None:
        rel = safe_relative(file_name)
        return None if rel is None else self.root / rel

    def allows(self, path: Path) -> bool:
        return self.guard.allows(path)

    def describe(self) -> str:
        return f"the images root {self.root}"


class _ManifestImages:
    """Images named `<source>/<split>/<file>` under a build's image roots (prefix -> root)."""

    out_dir: Path
    roots: dict[str, Path]
    guard: RootGuard | None

    def _no_root(self, file_name: str, prefix: str) -> str:
        raise NotImplementedError

    def path(self, file_name: str) -> Path | None:
        rel = safe_relative(file_name)
        if rel is None or rel != file_name:
            return None
        prefix, _ = split_merged_name(file_name)
        if prefix not in self.roots:
            raise FlyposeError(self._no_root(file_name, prefix))
        return Path(merged_image_path(self.roots, file_name))

    def allows(self, path: Path) -> bool:
        return self.guard is not None and self.guard.allows(path)

    def describe(self) -> str:
        return f"the image roots of {self.out_dir / MANIFEST}"


class BuildImages(_ManifestImages):
    """The images of every output set of one build, through its manifest's image roots: for a set
    made from a built set (an `annotate pull`, a `--fix`ed file) that lies outside the build
    folder, named as the build named them. `--images BUILD_DIR`."""

    def __init__(self, out_dir: str | Path):
        self.out_dir = Path(out_dir)
        refuse_interrupted_build(self.out_dir)
        manifest = read_json(self.out_dir / MANIFEST)
        self.roots = {}
        for out in (manifest.get("outputs", {}) if isinstance(manifest, dict) else {}).values():
            if isinstance(out, dict):
                self.roots.update({k: Path(v) for k, v in out.get("image_roots", {}).items()})
        self.guard = RootGuard(*self.roots.values()) if self.roots else None

    def _no_root(self, file_name: str, prefix: str) -> str:
        return (f"image {file_name!r}: no output set of {self.out_dir / MANIFEST} has the image root {prefix!r} "
                f"(its roots: {', '.join(sorted(self.roots)) or 'none'}); is this the build the set was made from?")


class BuiltSet(_ManifestImages):
    """One output set of a build (`OUT_DIR` and a set name), with the real path of every image
    through the manifest's image roots, whether it was built plain, `--link` or `--copy`."""

    def __init__(self, out_dir: str | Path, name: str):
        self.out_dir = Path(out_dir)
        self.name = name
        manifest_path = self.out_dir / MANIFEST
        refuse_interrupted_build(self.out_dir)
        if not manifest_path.is_file():
            raise FlyposeError(f"{self.out_dir}: no {MANIFEST}; not a build output folder "
                               "(run 'flypose-data build RECIPE -o OUT_DIR')")
        self.manifest: dict[str, Any] = read_json(manifest_path)
        outputs = self.manifest.get("outputs", {})
        if name not in outputs:
            raise FlyposeError(f"{manifest_path}: no output set {name!r}; the sets are {', '.join(sorted(outputs))}")
        self.entry: dict[str, Any] = outputs[name]
        self.roots: dict[str, Path] = {k: Path(v) for k, v in self.entry.get("image_roots", {}).items()}
        self.guard = RootGuard(*self.roots.values()) if self.roots else None

    @classmethod
    def find(cls, path: str | Path) -> "BuiltSet | None":
        """The built set whose file `path` is (a manifest beside it lists it), or None."""
        path = Path(path)
        manifest = path.parent / MANIFEST
        if not manifest.is_file():
            return None
        data = read_json(manifest)
        if not isinstance(data, dict):
            return None
        for name, out in data.get("outputs", {}).items():
            if isinstance(out, dict) and out.get("file") == path.name:
                return cls(path.parent, name)
        return None

    @classmethod
    def open(cls, path: str | Path, name: str | None = None) -> "BuiltSet":
        """`open('build/sample', 'train')` or `open('build/sample/train.json')`."""
        path = Path(path)
        if name is not None:
            return cls(path, name)
        found = cls.find(path)
        if found is None:
            raise FlyposeError(f"{path}: not an output set of a build (no {MANIFEST} beside it lists it)")
        return found

    @property
    def file(self) -> Path:
        return self.out_dir / self.entry["file"]

    @property
    def role(self) -> str:
        return self.entry.get("role", "train")

    @property
    def images_dir(self) -> Path | None:
        """OUT/images when the build made a `--link` or `--copy` tree."""
        d = self.manifest.get("images_dir")
        return self.out_dir / d if d else None

    def load(self, strict: bool = True) -> PersonSet:
        return PersonSet.from_coco(self.file, strict=strict)

    def _no_root(self, file_name: str, prefix: str) -> str:
        return f"{self.file}: image {file_name!r} has no image root in {self.out_dir / MANIFEST}"

    def image_paths(self, persons: PersonSet | None = None) -> list[Path | None]:
        """The real path of every image of the set (or of `persons`), in image order."""
        ps = persons if persons is not None else self.load()
        return [self.path(n) for n in ps.file_names]


def read_image(images: ImageLocator, file_name: str):
    """The BGR image of `file_name` (OpenCV), checked against the locator's roots first: a name
    that climbs out, or a symlink that leaves the roots, is refused, never read."""
    return decode_image(image_path(images, file_name))


def image_path(images: ImageLocator, file_name: str) -> Path:
    """The checked path of `file_name` (read_image's checks: inside the roots, on disk)."""
    path = images.path(file_name)
    if path is None:
        raise FlyposeError(f"image {file_name!r} is absolute, climbs out of {images.describe()} or holds a NUL byte; refused")
    if path.exists() and not images.allows(path):
        raise FlyposeError(f"{path} resolves outside {images.describe()}; refused")
    if not path.exists():
        raise FlyposeError(f"{path}: image not found (check --images-root, or the build's image roots)")
    return path


def missing_images(persons: PersonSet, images: ImageLocator, what: str, consequence: str) -> None:
    """Refuse a set any of whose images is not on disk (a stat each, no decode), naming how many
    and the first; a name that is absolute or climbs out is refused as `read_image` refuses it.
    `what` names the set in the message, `consequence` says what did not happen."""
    missing = []
    for im in persons.image_records:
        path = images.path(im["file_name"])
        if path is None:
            raise FlyposeError(f"image {im['file_name']!r} is absolute, climbs out of {images.describe()} or holds a "
                               "NUL byte; refused")
        if not path.is_file():
            missing.append(str(path))
    if missing:
        raise FlyposeError(f"{what}: {len(missing)} image(s) missing, the first {missing[0]}; {consequence}")


def locate_images(dataset: str | Path | None, images_root: str | Path | None) -> ImageLocator | None:
    """The images of `dataset`: under `images_root` when one is given (a build's folder: through
    its manifest's image roots), else through the manifest when `dataset` is a built set's file,
    else None."""
    if images_root is not None:
        if (Path(images_root) / MANIFEST).is_file():
            return BuildImages(images_root)
        return ImageFolder(images_root)
    if isinstance(dataset, (str, Path)):
        return BuiltSet.find(dataset)
    return None


def require_images(dataset: Any, images_root: str | Path | None, option: str = "--images-root") -> ImageLocator:
    """locate_images, or one line saying how to name the images."""
    images = locate_images(dataset, images_root)
    if images is None:
        name = dataset if isinstance(dataset, (str, Path)) else "the set"
        raise FlyposeError(f"{name}: where are its images? pass {option} DIR: their folder, or the build folder "
                           "whose manifest names their roots (a built set's own file finds them by itself)")
    return images


def load_with_images(data: "PersonSet | BuiltSet | str | Path",
                     images_root: str | Path | None = None) -> tuple[PersonSet, ImageLocator]:
    """A set (a COCO file, a PersonSet or a BuiltSet) and where its images lie."""
    if isinstance(data, BuiltSet):
        return data.load(), data
    persons = PersonSet.from_coco(data)
    return persons, require_images(data, images_root)
