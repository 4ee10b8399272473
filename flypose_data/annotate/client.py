"""A live Label Studio server through `label-studio-sdk`: push tasks into a project, pull its export.

The token is a personal access token (a JWT refresh token: the SDK refreshes its access token by
itself) read from `LABEL_STUDIO_API_KEY` or from a file (`--token-file`, or
`LABEL_STUDIO_TOKEN_FILE`): never a command-line argument, which `ps` shows to every user.

Images are served by Label Studio's local-files storage: the tasks name
`/data/local-files/?d=<path under the document root>`, and `push` adds one local storage entry
per top folder under the root that the tasks use (Label Studio serves a file only through such an
entry, and refuses the root itself). Nothing is uploaded or copied. The entries are not synced:
a sync would add a task per file found.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence
from urllib.parse import parse_qs, urlparse, urlsplit, urlunsplit

from ..utils.errors import FlyposeError, extra_hint
from .labelstudio import label_config, user_key, user_name

TOKEN_ENV, TOKEN_FILE_ENV = "LABEL_STUDIO_API_KEY", "LABEL_STUDIO_TOKEN_FILE"
IMPORT_BATCH = 500  # tasks per import request (Label Studio's own limit is 250k or 200 MB)


def read_token(token_file: str | os.PathLike | None = None) -> str:
    path = token_file or os.environ.get(TOKEN_FILE_ENV)
    if path:
        try:
            token = Path(path).read_text().strip()
        except OSError as exc:
            raise FlyposeError(f"{path}: cannot read the Label Studio token ({exc.strerror})") from None
        if not token:
            raise FlyposeError(f"{path}: the Label Studio token file is empty")
        return token
    token = os.environ.get(TOKEN_ENV, "").strip()
    if not token:
        raise FlyposeError(f"no Label Studio token: set {TOKEN_ENV}, or {TOKEN_FILE_ENV} / --token-file to a file "
                           "holding it (Account & Settings > Personal Access Token in Label Studio)")
    return token


def redacted(url: str) -> str:
    """`url` as messages show it: a password in it (`user:password@host`) is not printed back."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    host = parts.netloc.rsplit("@", 1)[1]
    return urlunsplit(parts._replace(netloc=f"{parts.username}:***@{host}"))


def _answer(body: Any) -> str:
    """What a server's error body says, in one short line: its `detail`, or that it was a web page."""
    if isinstance(body, dict) and isinstance(body.get("detail"), str):
        errors = body.get("validation_errors")
        if isinstance(errors, dict) and errors:  # which field and why: "title: Ensure this field has ..."
            return (body["detail"] + ": " + "; ".join(f"{k}: {' '.join(map(str, v)) if isinstance(v, list) else v}"
                                                     for k, v in errors.items()))[:300]
        return body["detail"][:300]
    text = body.decode("utf-8", "replace") if isinstance(body, bytes) else str(body if body is not None else "")
    if text.lstrip()[:1] == "<":
        return "an HTML page, not Label Studio's API (is the URL a Label Studio server, not a proxy's page?)"
    return " ".join(text.split())[:300]


@dataclass
class Server:
    url: str  # as messages show it (redacted)
    client: Any

    def call(self, what: str, fn: Callable[[], Any]) -> Any:
        """One SDK call with its failure said for people."""
        from label_studio_sdk.core.api_error import ApiError

        try:
            return fn()
        except ApiError as exc:
            if exc.status_code == 401:
                raise FlyposeError(f"{self.url}: the token was refused (HTTP 401: {_answer(exc.body) or 'no reason given'}) "
                                   f"while trying to {what}; give the user's current personal access token "
                                   "(Account & Settings > Personal Access Token; legacy tokens are off by default)") from None
            raise FlyposeError(f"{self.url}: could not {what}: HTTP {exc.status_code} {_answer(exc.body)}".rstrip()) from None
        except OSError as exc:
            raise FlyposeError(f"{self.url}: could not {what}: {exc}") from None
        except json.JSONDecodeError:
            raise FlyposeError(f"{self.url}: could not {what}: the answer is not JSON (is the URL a Label Studio "
                               "server, not a proxy's page?)") from None
        except Exception as exc:  # httpx's transport errors are not OSErrors
            if type(exc).__module__.startswith("httpx"):
                raise FlyposeError(f"{self.url}: cannot reach Label Studio ({exc}); is it running? "
                                   "('bash scripts/label-studio.sh start --root DIR')") from None
            raise


def connect(url: str, token: str) -> Server:
    """A client for `url`, with the server's health and the token checked at once."""
    try:
        from label_studio_sdk import LabelStudio
    except ImportError:
        raise FlyposeError(f"annotate push/pull need label-studio-sdk: {extra_hint('annotate')} "
                           "(Label Studio itself runs in its own venv: scripts/label-studio.sh)") from None
    import httpx

    base = url.rstrip("/")
    shown_url = redacted(base)
    try:
        r = httpx.get(base + "/health", timeout=10)
    except httpx.HTTPError as exc:
        raise FlyposeError(f"{shown_url}: cannot reach Label Studio ({exc}); is it running? "
                           "('bash scripts/label-studio.sh start --root DIR')") from None
    except ValueError as exc:  # httpx's own: not a URL it can request
        raise FlyposeError(f"{shown_url}: not a URL Label Studio can be reached at ({exc}); give --url "
                           "http://HOST:PORT") from None
    if r.status_code >= 400:
        raise FlyposeError(f"{shown_url}: not a Label Studio server (/health answered HTTP {r.status_code})")
    server = Server(shown_url, None)
    # the SDK reads the token as the client is made: an expired one is refused there
    server.client = server.call("read the token", lambda: LabelStudio(base_url=base, api_key=token, timeout=300))
    server.call("check the token", server.client.users.whoami)
    return server


def every_item(pager: Any) -> list:
    """Every item of one of the SDK's paged lists, without asking for the page after the last:
    the SDK asks until a page comes back empty, which Label Studio answers with a 404 "Invalid
    page" and a traceback in its log. The last page is the one whose `next` is null (projects)
    or after which the items reach `total` (tasks)."""
    items: list = []
    page = pager
    while page is not None:
        items += page.items or []
        response = page.response
        total = getattr(response, "total", None)
        last = (getattr(response, "next", "unknown") is None or (total is not None and len(items) >= total)
                or not page.items)
        if last:
            break
        page = page.next_page()
    return items


def _normalised(config: str) -> str:
    return "".join(config.split())


def find_project(server: Server, title: str) -> Any | None:
    found = [p for p in server.call("list projects", lambda: every_item(server.client.projects.list(page_size=100)))
             if p.title == title]
    if len(found) > 1:
        raise FlyposeError(f"{server.url}: {len(found)} projects are named {title!r}; rename all but one")
    return found[0] if found else None


def project(server: Server, title: str) -> Any:
    """The project named `title`, refused when its labeling config is not flypose-data's."""
    p = find_project(server, title)
    if p is None:
        raise FlyposeError(f"{server.url}: no project named {title!r} ('flypose-data annotate push' creates it)")
    p = server.call("read the project", lambda: server.client.projects.get(p.id))
    if _normalised(p.label_config or "") != _normalised(label_config()):
        raise FlyposeError(f"{server.url}: project {title!r} has another labeling config than flypose-data's; "
                           "use another project name (push creates it with the right one)")
    return p


def storage_folders(tasks: Sequence[dict], root: Path) -> list[Path]:
    """The top folders under the document root that the tasks' images lie in."""
    tops = set()
    for t in tasks:
        url = str(t.get("data", {}).get("image", ""))
        d = parse_qs(urlparse(url).query).get("d")
        if not url.startswith("/data/local-files/") or not d:
            raise FlyposeError(f"task of image {t.get('data', {}).get('flypose_file_name')}: image {url!r} is not a "
                               "Label Studio local file; make the tasks with 'flypose-data annotate tasks'")
        tops.add(d[0].split("/")[0])
    return [root / t for t in sorted(tops)]


@dataclass
class PushResult:
    project_id: int
    created: bool
    imported: int
    already_there: int
    storages: list[str]
    model_version: str = ""
    annotators: int = 1


def task_key(data: dict) -> Any:
    """What makes a task itself: its image, and for a per-person task its person or window."""
    crop = data.get("flypose_crop")
    if crop is None:
        return data.get("flypose_image_id")
    return (data.get("flypose_image_id"), data.get("flypose_person_id"), json.dumps(crop, sort_keys=True))


def project_settings(tasks: Sequence[dict], annotators: int) -> dict[str, Any]:
    """The project as flypose-data's tasks need it: annotators see the predictions, start from the
    tasks' first one (its `model_version`), get tasks in the order they were imported (the review
    queue's: Sequential sampling serves the data manager's order, task id), and each task is
    done after `annotators` annotations (the open-source server's overlap)."""
    versions = [t["predictions"][0]["model_version"] for t in tasks if t.get("predictions")]
    out: dict[str, Any] = {"show_collab_predictions": True, "sampling": "Sequential sampling",
                           "maximum_annotations": int(annotators), "show_skip_button": True}
    if versions:
        out["model_version"] = versions[0]
    return out


def push(server: Server, tasks: Sequence[dict], title: str, root: Path, annotators: int = 1) -> PushResult:
    """Create (or reuse) the project, its local storage entries, its settings
    (`project_settings`), and import the tasks it does not have yet, in the order given."""
    if annotators < 1:
        raise FlyposeError(f"--annotators {annotators}: a task needs at least one annotator")
    folders = storage_folders(tasks, root)
    existing = find_project(server, title)
    created = existing is None
    if created:
        p = server.call("create the project", lambda: server.client.projects.create(
            title=title, label_config=label_config(), description="flypose-data annotate: persons and 17 keypoints"))
        have: set = set()
    else:
        p = project(server, title)
        there = server.call("list the project's tasks",
                            lambda: every_item(server.client.tasks.list(project=p.id, page_size=100)))
        have = {task_key(t.data) for t in there}
        theirs = {t.data.get("flypose_base_images_sha256") for t in there} - {None}
        ours = {t["data"].get("flypose_base_images_sha256") for t in tasks}
        if theirs and theirs != ours:
            raise FlyposeError(f"{server.url}: project {title!r} holds tasks of another set (images sha256 "
                               f"{sorted(theirs)[0][:12]}, these are {sorted(ours)[0][:12]}); use another project name")
    storages = server.call("list storages", lambda: list(server.client.import_storage.local.list(project=p.id)))
    paths = {str(Path(s.path)) for s in storages}
    for f in folders:
        if str(f) not in paths:
            server.call(f"add the local storage {f}", lambda f=f: server.client.import_storage.local.create(
                project=p.id, path=str(f), use_blob_urls=True, title=f"flypose-data {f.name}"))
    new = [t for t in tasks if task_key(t["data"]) not in have]
    for i in range(0, len(new), IMPORT_BATCH):
        chunk = list(new[i:i + IMPORT_BATCH])
        server.call("import tasks", lambda chunk=chunk: server.client.projects.import_tasks(p.id, request=chunk))
    settings = project_settings(tasks, annotators)
    server.call("set up the project", lambda: server.client.projects.update(p.id, **settings))
    return PushResult(p.id, created, len(new), len(tasks) - len(new), [str(f) for f in folders],
                      settings.get("model_version", ""), annotators)


def export_tasks(server: Server, title: str) -> tuple[list[dict], Callable[[Any], str]]:
    """The project's JSON export (every task) and a map of user ids to their e-mails."""
    import orjson

    p = project(server, title)
    raw = server.call("export the project", lambda: b"".join(server.client.projects.exports.download_sync(
        p.id, export_type="JSON", download_all_tasks=True)))
    users = {u.id: u.email for u in server.call("list users", lambda: list(server.client.users.list()))}

    def annotator(user: Any) -> str:
        return users.get(user_key(user), user_name(user))

    return orjson.loads(raw), annotator
