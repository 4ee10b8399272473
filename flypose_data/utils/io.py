"""Atomic, deterministic file output and fast JSON/YAML input."""

from __future__ import annotations

import functools
import gc
import hashlib
import os
import re
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

import orjson

from .errors import FlyposeError

if TYPE_CHECKING:  # yaml is imported where YAML is read, not on every JSON read
    import yaml


@contextmanager
def gc_paused() -> Iterator[None]:
    """Pause the cyclic GC around a bulk load that makes millions of small dicts: it would rescan
    them all many times (measured: half the time of a 1.5M-annotation build), and they hold no
    cycles. Scoped: the GC is enabled again on leaving, error or not, if it was on before (nested
    uses leave it to the outermost). The GC switch is process-wide, so this is not thread-safe:
    another thread's pause may end inside this one.

    On leaving, what the pause made goes straight to the oldest generation (gc.freeze, then
    gc.unfreeze, which moves the frozen objects there unscanned): left young, the first
    collection after the pause would scan every one of them at once (30 ms for a VisDrone split's
    conversion, a tenth of its time). Garbage cycles among them are collected by the next full
    collection instead of the next young one."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.freeze()
            gc.unfreeze()
            gc.enable()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write to a temp file in the target folder, then rename: never half a file.

    The temp file is created with mode 0666 so the kernel applies the process umask, as for any
    new file (the umask is never read: reading it means setting it, which is process-wide).
    """
    return atomic_write_files({Path(path): data})[0]


def atomic_write_files(files: dict[Path, bytes]) -> list[Path]:
    """Several files that go together (a set and its change log): every temp file is written
    first, and only when all were written are they renamed over their targets. A write that
    fails (a full disk, a file size limit) leaves every target as it was."""
    temps: list[tuple[Path, Path]] = []
    try:
        for path, data in files.items():
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = _new_temp(path)
            temps.append((tmp, path))
            try:
                with open(tmp, "wb") as fh:
                    fh.write(data)
            except OSError as exc:  # name the file, leave nothing behind
                raise FlyposeError(f"{path}: could not write it ({exc.strerror or exc}); nothing was written"
                                   + (" there" if len(files) == 1 else f" ({', '.join(map(str, files))} are as they were)")
                                   + " (free some space, or raise the file size limit, and run again)") from None
        for tmp, path in temps:
            os.replace(tmp, path)
            fault_point()
    except BaseException:
        for tmp, _ in temps:
            _remove_quietly(tmp)
        raise
    return [path for _, path in temps]


def _new_temp(path: Path) -> Path:
    """An empty temp file beside `path`, created with mode 0666 (the umask applies)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666))
            return tmp
        except FileExistsError:
            continue
    raise FlyposeError(f"{path.parent}: could not create a temporary file to write {path.name}")


def _remove_quietly(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


TEMP_NAME = re.compile(r"^\..+\.[0-9a-f]{12}\.tmp$")  # atomic_write_bytes' temp files


def remove_stray_temp_files(folder: str | os.PathLike) -> int:
    """Delete the temp files a killed writer left in `folder` and below (links not followed);
    how many. Only names of atomic_write_bytes' pattern are touched."""
    removed = 0
    for dirpath, _dirs, files in os.walk(folder):
        for name in files:
            if TEMP_NAME.match(name):
                _remove_quietly(Path(dirpath, name))
                removed += 1
    return removed


FAULT_ENV = "FLYPOSE_DATA_FAULT_AFTER_WRITES"
_writes_done = 0


def fault_point() -> None:
    """A test hook for crash safety: with FLYPOSE_DATA_FAULT_AFTER_WRITES=N in the environment the
    process ends at once (exit 70, no cleanup, as a kill would leave it) right after its Nth file
    write or rename. Unset, it does nothing."""
    global _writes_done
    limit = os.environ.get(FAULT_ENV)
    if not limit:
        return
    _writes_done += 1
    if _writes_done >= int(limit):
        os._exit(70)


def thread_map(fn: Any, items: list, progress: bool = False, desc: str = "", workers: int | None = None) -> list:
    """`fn` over `items` on a thread per core (at most 8), results in input order, with a progress
    bar when asked. For work that releases the GIL: hashing, OpenCV's decode, draw and encode."""
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    n = workers or max(1, min(8, os.cpu_count() or 1))
    with ThreadPoolExecutor(n) as pool:
        return list(tqdm(pool.map(fn, items), total=len(items), desc=desc, unit="", disable=not progress,
                         leave=False))


def check_outputs(outputs: dict[str, Any], inputs: dict[str, Any]) -> None:
    """Refuse, before anything is written, an output that is one of the inputs or another output
    (same resolved path, or the same file through a link): `--json` onto the ground truth, `-o`
    onto the source, `--report` onto `-o`. Keys are the option names the messages use."""
    def key(p: Any) -> tuple:
        path = Path(p)
        try:
            st = path.stat()
            return ("inode", st.st_dev, st.st_ino)
        except OSError:
            return ("path", os.path.realpath(path))

    seen: dict[tuple, str] = {key(p): name for name, p in inputs.items() if p is not None}
    for name, p in outputs.items():
        if p is None:
            continue
        k = key(p)
        if k in seen:
            what = "the input" if seen[k] in inputs else "another output"
            raise FlyposeError(f"{name} {p}: refusing to write over {what}: that is also {seen[k]}. Name another file")
        seen[k] = name


def check_outside(outputs: dict[str, Any], folders: dict[str, Any]) -> None:
    """Refuse an output that lies inside an input folder (a checkpoint folder given as a model:
    `-o CKPT/model.safetensors` would replace its weights). Keys are the option names."""
    for name, p in outputs.items():
        if p is None:
            continue
        target = os.path.realpath(p)
        for folder_name, folder in folders.items():
            if folder is None or not os.path.isdir(folder):
                continue
            root = os.path.realpath(folder)
            if target == root or target.startswith(root.rstrip(os.sep) + os.sep):
                raise FlyposeError(f"{name} {p}: refusing to write inside {folder_name} {folder}, an input; "
                                   "name a file outside it")


def dumps_json(obj: Any, indent: bool = False) -> bytes:
    """Sorted keys so the same data always gives the same bytes."""
    opts = orjson.OPT_SORT_KEYS | orjson.OPT_SERIALIZE_NUMPY
    if indent:  # the newline by orjson itself: adding it after would copy the whole text
        opts |= orjson.OPT_INDENT_2 | orjson.OPT_APPEND_NEWLINE
    return orjson.dumps(obj, option=opts)


def write_json(path: str | os.PathLike, obj: Any, indent: bool = False) -> Path:
    return atomic_write_bytes(path, json_for(path, obj, indent))


def json_for(path: str | os.PathLike, obj: Any, indent: bool = False) -> bytes:
    """`obj` as the JSON bytes `write_json` writes to `path` (an error names the file)."""
    try:
        return dumps_json(obj, indent=indent)
    except TypeError as exc:  # orjson writes at most 254 levels of nesting (it reads 1024)
        if "Recursion" not in str(exc):
            raise
        raise FlyposeError(f"{path}: not written: a value in it is nested deeper than JSON writers allow; "
                           "fix that record in the input first") from None


READ_FLAGS = os.O_RDONLY | getattr(os, "O_BINARY", 0)  # binary on Windows; computed once, files are read by the thousand


def read_bytes(path: str | os.PathLike) -> bytes:
    """A file's bytes; a missing file is one line naming it."""
    try:
        fd = os.open(path, READ_FLAGS)
    except FileNotFoundError:
        raise FlyposeError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise FlyposeError(f"{path}: is a folder, not a file; give the file in it") from None
    except OSError as exc:
        raise FlyposeError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    try:
        # os.read, not a file object: for thousands of small label files the object is most of
        # the cost. A small file is one read (and the empty one that says it ended); a larger
        # one is read again from its start in one read of the size fstat gives, then until the
        # end (it may grow): one buffer, where joining the first read to the rest copied the
        # whole file (the dense eval scene's 17 MB and 26 MB files: 26 ms -> 2.6 ms for both)
        chunks = [os.read(fd, _FIRST_READ)]
        if len(chunks[0]) == _FIRST_READ and (size := os.fstat(fd).st_size) > _FIRST_READ:
            os.lseek(fd, 0, os.SEEK_SET)
            chunks = [os.read(fd, size)]
        while more := os.read(fd, 1 << 20):
            chunks.append(more)
    except IsADirectoryError:  # Linux opens a folder read-only; reading it is the error
        raise FlyposeError(f"{path}: is a folder, not a file; give the file in it") from None
    except OSError as exc:
        raise FlyposeError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    return chunks[0] if len(chunks) == 1 else b"".join(chunks)


_FIRST_READ = 1 << 16  # under malloc's mmap threshold: no map and unmap per small file


def read_json(path: str | os.PathLike) -> Any:
    return loads_json(read_bytes(path), path)


def loads_json(raw: bytes, source: str | os.PathLike) -> Any:
    """Parse JSON bytes (a UTF-8 BOM is allowed); an error names `source`."""
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        if len(raw) > 2 * ARRAY_PIECE_BYTES:
            pieces = _array_in_pieces(raw)
            if pieces is not None:
                return pieces
        return orjson.loads(raw)
    except orjson.JSONDecodeError as exc:
        bad = _non_finite_token(raw, getattr(exc, "pos", 0))
        if bad is not None:
            token, line, col = bad
            raise FlyposeError(f"{source} line {line} column {col}: {token} is not a JSON number (Python's json.dump "
                               "writes it for a float that is not finite); write finite numbers, or "
                               "json.dump(..., allow_nan=False) to find where they come from") from None
        raise FlyposeError(f"{source}: not valid JSON ({exc}); fix the file or re-export it") from None


ARRAY_PIECE_BYTES = 8 << 20
_OBJECT_GAP = re.compile(rb"\}\s*,\s*\{")


def _array_in_pieces(raw: bytes) -> list | None:
    """A top-level JSON array of objects (a results file) parsed in pieces of about
    ARRAY_PIECE_BYTES: orjson builds a working copy of about twice its input before it makes any
    Python object, and for a 100 MB results file that copy is the evaluation's peak memory.

    The pieces are cut at '}, {' gaps. A cut inside a string leaves the piece before it with an
    unterminated string, and one inside a nested value leaves it unbalanced, so a wrong cut never
    parses: then (or when the text is not an array) this returns None and the caller parses the
    whole, which gives the same list or the same error."""
    first = len(raw) - len(raw.lstrip())
    last = len(raw.rstrip()) - 1
    if raw[first:first + 1] != b"[" or raw[last:last + 1] != b"]":
        return None
    out: list = []
    pos = first + 1
    while True:
        gap = _OBJECT_GAP.search(raw, pos + ARRAY_PIECE_BYTES, last)
        cut = gap.start() + 1 if gap else last
        try:
            piece = orjson.loads(b"".join((b"[", memoryview(raw)[pos:cut], b"]")))  # one copy of the piece, not three
        except orjson.JSONDecodeError:
            return None
        out.extend(piece)
        if gap is None:
            return out
        pos = gap.end() - 1


def _non_finite_token(raw: bytes, pos: int) -> tuple[str, int, int] | None:
    """NaN / Infinity / -Infinity where the parser stopped: (token, line, column), 1-based."""
    for token in (b"NaN", b"-Infinity", b"Infinity"):
        for start in (pos, pos - 1):
            if start >= 0 and raw.startswith(token, start):
                line = raw.count(b"\n", 0, start) + 1
                col = start - (raw.rfind(b"\n", 0, start) + 1) + 1
                return token.decode(), line, col
    return None


# '"annotation' covers both 'annotations' and HIT-UAV's 'annotation'; two byte counts in all
COCO_TOP_LEVEL_KEYS = (b'"images"', b'"annotation')


def duplicate_top_level_key(raw: bytes, keys: tuple[bytes, ...] = COCO_TOP_LEVEL_KEYS) -> str | None:
    """A key that the top-level JSON object holds twice (a parser keeps only the last one, so
    the first list's records would vanish in silence), or None. A byte count rules most files
    out at C speed; only a file where a key's text occurs twice is parsed again, slowly."""
    if all(raw.count(k) < 2 for k in keys):
        return None
    import json

    seen: list[list[tuple[str, Any]]] = []

    def hook(pairs: list[tuple[str, Any]]) -> dict:
        seen.append(pairs)
        return dict(pairs)

    text = raw[3:] if raw.startswith(b"\xef\xbb\xbf") else raw
    try:
        json.loads(text, object_pairs_hook=hook)
    except ValueError:
        return None
    top = [k for k, _ in seen[-1]] if seen else []  # the outermost object closes last
    twice = [k for k in dict.fromkeys(top) if top.count(k) > 1]
    return twice[0] if twice else None


def read_coco_json(path: str | os.PathLike) -> Any:
    """A COCO file parsed; a top-level key given twice is an error (the parser keeps the last)."""
    raw = read_bytes(path)
    data = loads_json(raw, path)
    twice = duplicate_top_level_key(raw)
    if twice is not None:
        raise FlyposeError(f"{path}: the key {twice!r} appears twice at the top level; a JSON reader keeps only "
                           "the last one, so the records of the first would be lost. Merge them into one list")
    return data


def read_mapping_file(path: str | os.PathLike) -> Any:
    """A .json file as JSON, anything else as YAML (YAML 1.1 reads JSON's 1e10 as a string)."""
    return read_json(path) if str(path).lower().endswith(".json") else read_yaml(path)


YAML_MAX_DEPTH = 64           # nesting no recipe, card or suite needs
YAML_MAX_NODES = 100_000      # nodes after expanding aliases: a 9x9 alias bomb is 9^9


@functools.cache
def _limited_loader():
    """The YAML loader class, made on first use: PyYAML's import (25 ms) is paid by the commands
    that read YAML, not by every import of this module (eval reads none)."""
    import yaml

    class LimitedLoader(yaml.SafeLoader):
        """SafeLoader that refuses documents nested deeper than YAML_MAX_DEPTH or whose aliases
        expand beyond YAML_MAX_NODES nodes, before anything is built from them (an alias bomb
        costs nothing to parse and everything to walk)."""

        def compose_document(self):
            node = super().compose_document()
            _check_node_budget(node, self.name)
            return node

        def construct_mapping(self, node, deep=False):
            """A key given twice in one mapping is an error (YAML keeps the last in silence)."""
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.setdefault(key, key_node)
                except TypeError:
                    continue  # an unhashable key: the base class says so
                if first is not key_node:
                    raise FlyposeError(f"{self.name} line {key_node.start_mark.line + 1}: the key {key!r} is given twice "
                                       f"(first on line {first.start_mark.line + 1}); YAML would keep only the last")
            return super().construct_mapping(node, deep=deep)

    return LimitedLoader


def _check_node_budget(root: yaml.Node | None, source: str) -> None:
    import yaml

    sizes: dict[int, int] = {}  # id(node) -> expanded node count (an alias counts in full each time)

    def size(node: yaml.Node, depth: int) -> int:
        if depth > YAML_MAX_DEPTH:
            raise FlyposeError(f"{source} line {node.start_mark.line + 1}: nested deeper than {YAML_MAX_DEPTH} levels; "
                               "refused")
        if id(node) in sizes:
            return sizes[id(node)]
        n = 1
        if isinstance(node, yaml.SequenceNode):
            n += sum(size(child, depth + 1) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            n += sum(size(k, depth + 1) + size(v, depth + 1) for k, v in node.value)
        if n > YAML_MAX_NODES:
            raise FlyposeError(f"{source} line {node.start_mark.line + 1}: aliases expand to more than "
                               f"{YAML_MAX_NODES:,} nodes (an alias bomb?); refused")
        sizes[id(node)] = n
        return n

    if root is not None:
        size(root, 0)


def read_yaml(path: str | os.PathLike) -> Any:
    """A YAML file (safe_load), read as text by read_text, with depth and alias limits."""
    path = Path(path)
    text = read_text(path, lenient=False)
    import yaml

    loader = _limited_loader()(text)
    loader.name = str(path)
    try:
        return loader.get_single_data()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise FlyposeError(f"{path}{where}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
    except RecursionError:
        raise FlyposeError(f"{path}: nested too deeply to read; refused") from None
    finally:
        loader.dispose()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def yaml_line(path: str | os.PathLike, keys: list) -> int | None:
    """1-based line of the YAML node at `keys` (mapping keys / sequence indices), or its parent."""
    import yaml

    try:
        node = yaml.compose(read_text(path, lenient=False), Loader=_limited_loader())
    except (yaml.YAMLError, OSError, FlyposeError, RecursionError):
        return None
    line = node.start_mark.line + 1 if node is not None else None
    for key in keys:
        if isinstance(node, yaml.MappingNode):
            nxt = next((v for k, v in node.value if k.value == str(key)), None)
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) and key < len(node.value):
            nxt = node.value[key]
        else:
            nxt = None
        if nxt is None:
            break
        node = nxt
        line = node.start_mark.line + 1
    return line


def read_text(path: str | os.PathLike, lenient: bool = True) -> str:
    """The one text reader: UTF-8 with or without BOM; CRLF and lone CR become LF.

    `lenient=False` (recipes, cards, suites, CSV, SHA256SUMS, lists): bytes that are not UTF-8 are
    an error naming the line and byte offset. `lenient=True` (annotation lines, whose readers
    record a line they cannot parse): such bytes become U+FFFD.
    """
    raw = read_bytes(path)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        if not lenient:
            line = raw.count(b"\n", 0, exc.start) + 1
            raise FlyposeError(f"{path} line {line}: byte 0x{raw[exc.start]:02x} at offset {exc.start} is not UTF-8; "
                               "save the file as UTF-8") from None
        text = raw.decode("utf-8-sig", errors="replace")
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text
