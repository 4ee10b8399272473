"""The README and docs/ are a test: every bash block, in order (the README's, then each page of
docs/ in the order of the README's numbered list of them), in a fresh copy of the checkout, on the bundled
sample, and every Python block as written (consecutive Python blocks of one page share one
interpreter, as cells of one notebook do).

A block is left out only with a marker line right above it that gives the reason:
    <!-- readme-test: skip (why) -->
A block whose last command serves until Ctrl-C names the URL that must answer:
    <!-- readme-test: server URL (why) -->
that command is started in the background, must answer at URL, and is then stopped.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOC_LINK = re.compile(r"^\d+\. \[[^]]+\]\((docs/[\w-]+\.md)\)", re.M)  # the numbered list of pages
MARKER = re.compile(r"^<!-- readme-test: (skip|server)\s*(.*?)\s*-->$")
FENCE = re.compile(r"^```(\w*)\s*$")


@dataclass(frozen=True)
class Block:
    lang: str
    code: str
    line: int                # README line of the opening fence
    mark: str = ""           # "", "skip" or "server"
    note: str = ""           # the marker's text: the reason, or the server's URL and why
    page: str = "README.md"  # the file, relative to the checkout

    @property
    def where(self) -> str:
        return f"{self.page}:{self.line}"


def readme_blocks(text: str, page: str = "README.md") -> list[Block]:
    lines = text.splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m or not m.group(1):
            i += 1
            continue
        start, lang = i, m.group(1)
        end = start + 1
        while end < len(lines) and lines[end].strip() != "```":
            end += 1
        assert end < len(lines), f"{page}:{start + 1}: a code block that never closes"
        prev = start - 1
        while prev >= 0 and not lines[prev].strip():
            prev -= 1
        mm = MARKER.match(lines[prev].strip()) if prev >= 0 else None
        blocks.append(Block(lang, "\n".join(lines[start + 1:end]) + "\n", start + 1,
                            mm.group(1) if mm else "", mm.group(2) if mm else "", page))
        i = end + 1
    return blocks


def doc_pages(readme: str) -> list[str]:
    """README.md, then the docs/ pages in the order of the README's numbered list of them."""
    pages = ["README.md"]
    for page in DOC_LINK.findall(readme):
        if page not in pages:
            pages.append(page)
    return pages


PAGES = doc_pages(README.read_text(encoding="utf-8"))
BLOCKS = [b for page in PAGES for b in readme_blocks((ROOT / page).read_text(encoding="utf-8"), page)]
RUNNABLE = [b for b in BLOCKS if b.lang in ("bash", "python") and b.mark != "skip"]


def test_every_docs_page_is_linked_from_the_readme_and_runs():
    pages = {f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md")}
    assert pages - set(PAGES) == set(), f"docs pages the README does not link (so no test runs them): {pages - set(PAGES)}"
    assert all((ROOT / p).is_file() for p in PAGES), [p for p in PAGES if not (ROOT / p).is_file()]
    # the README is a front door
    assert len(README.read_text(encoding="utf-8").splitlines()) < 250


def test_every_block_is_run_or_says_why_not():
    for b in BLOCKS:
        if b.mark == "skip":
            assert re.fullmatch(r"\(.{10,}\)", b.note), f"{b.where}: a skip marker needs a reason in ()"
            assert b.lang in ("bash", "python"), f"{b.where}: only bash and python blocks are run"
        if b.mark == "server":
            assert b.lang == "bash" and re.match(r"http://127\.0\.0\.1:\d+/", b.note), \
                f"{b.where}: a server marker names a 127.0.0.1 URL"
    # the README's own promise: the commands run as written; the skipped ones are few
    bash = [b for b in RUNNABLE if b.lang == "bash"]
    python = [b for b in RUNNABLE if b.lang == "python"]
    assert len(bash) >= 15 and len(python) >= 5, (len(bash), len(python))
    assert sum(b.mark == "skip" for b in BLOCKS) <= 8
    # every command of the table at the top appears in a block that runs
    ran = "".join(b.code for b in RUNNABLE)
    for cmd in ("convert", "build", "stats", "eval", "eval-table", "augment-preview", "validate", "inspect",
                "render", "report", "train detector", "train pose", "export onnx", "predict", "annotate tasks",
                "annotate push", "annotate pull", "annotate serve", "release build", "release verify",
                "release diff"):
        assert f"flypose-data {cmd} " in ran, f"no block of the README or docs/ that runs runs 'flypose-data {cmd}'"


def test_marker_parser_reads_markers_and_fences():
    text = ("intro\n\n<!-- readme-test: skip (needs the real download) -->\n```bash\nfalse\n```\n"
            "```python\nx = 1\n```\n```\nplain\n```\n<!-- readme-test: server http://127.0.0.1:1/ (x) -->\n"
            "```bash\nsleep 1\n```\n")
    blocks = readme_blocks(text)
    assert [(b.lang, b.mark, b.line) for b in blocks] == [("bash", "skip", 4), ("python", "", 7),
                                                          ("bash", "server", 14)]
    assert blocks[0].note == "(needs the real download)" and blocks[1].code == "x = 1\n"


_PROLOGUE = r"""
set -euo pipefail
wait_for_url() {  # URL LOG PID: until URL answers (up to 240 s), or the server stops
  python - "$1" "$3" <<'PY' || { echo "README server did not answer at $1; its log:"; cat "$2"; return 1; }
import os, sys, time, urllib.request
url, pid = sys.argv[1], int(sys.argv[2])
for _ in range(480):
    try:
        urllib.request.urlopen(url, timeout=5).read(64)
        sys.exit(0)
    except Exception:
        try:
            os.kill(pid, 0)
        except OSError:
            sys.exit(1)
        time.sleep(0.5)
sys.exit(1)
PY
}
"""


def _script(blocks: list[Block], workdir: Path) -> str:
    """One bash script of the README, so that `export` and `cd` carry over as in a terminal."""
    parts = [_PROLOGUE]
    i = 0
    while i < len(blocks):
        b = blocks[i]
        if b.lang == "python":
            group = [b]
            while i + 1 < len(blocks) and blocks[i + 1].lang == "python" and blocks[i + 1].page == b.page:
                i += 1
                group.append(blocks[i])
            source = "".join(f"# {g.where}\n{g.code}" for g in group)
            path = workdir / f"readme-{b.page.replace('/', '-')}-{b.line}.py"
            path.write_text(source, encoding="utf-8")
            parts.append(f'echo "::{b.where} (python) at ${{SECONDS}} s"\npython {path}\n')
        elif b.mark == "server":
            lines = b.code.rstrip("\n").split("\n")
            url = b.note.split()[0]
            log = workdir / f"server-{b.page.replace('/', '-')}-{b.line}.log"
            parts.append(f'echo "::{b.where} (bash, the last command serves) at ${{SECONDS}} s"\n'
                         + "\n".join(lines[:-1])
                         # a group, so that a comment ending the line does not swallow the redirect
                         + f"\n{{\n{lines[-1]}\n}} > {log} 2>&1 &\nsrv=$!\nwait_for_url {url} {log} $srv\n"
                         f'echo "README server answered at {url}"\n'
                         'kill -TERM $(pgrep -P $srv) $srv 2>/dev/null || true; wait $srv || true\n')
        else:
            parts.append(f'echo "::{b.where} (bash) at ${{SECONDS}} s"\n{b.code}')
        i += 1
    return "\n".join(parts)


def _fresh_checkout(dest: Path) -> None:
    """The checkout's files as a clone has them (tracked, plus new files git does not ignore)."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _label_studio_venv() -> Path:
    return Path(os.environ.get("FLYPOSE_LS_VENV", ROOT / ".label-studio/venv"))


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="needs the git checkout (the README is run in a copy of it)")
def test_the_readme_runs_as_written(tmp_path):
    if not (_label_studio_venv() / "bin/label-studio").exists():
        pytest.fail("Label Studio is not installed: run 'bash scripts/label-studio.sh install' (scripts/test.sh does)")
    work = tmp_path / "flypose-data"
    scripts = tmp_path / "readme-scripts"
    work.mkdir()
    scripts.mkdir()
    _fresh_checkout(work)
    script = scripts / "readme.sh"
    script.write_text(_script(RUNNABLE, scripts), encoding="utf-8")
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["FLYPOSE_LS_VENV"] = str(_label_studio_venv())
    env.pop("LABEL_STUDIO_API_KEY", None)
    env.pop("LABEL_STUDIO_TOKEN_FILE", None)
    proc = subprocess.Popen(["bash", str(script)], cwd=work, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=1500)
    finally:
        # whatever the README started (Label Studio, FiftyOne's App) stops with it
        subprocess.run(["bash", "scripts/label-studio.sh", "stop", "--data", "ls-data"], cwd=work, env=env,
                       capture_output=True)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    text = out.decode(errors="replace")
    print("\n".join(line for line in text.splitlines() if line.startswith("::")))  # where the time went
    where = [line for line in text.splitlines() if line.startswith("::")]
    assert proc.returncode == 0, (f"the README failed in the block at {where[-1] if where else '?'}:\n"
                                  + text[-6000:])
    # every block ran, and what the README says each command makes is there
    assert len(where) == len(RUNNABLE) - sum(1 for a, b in zip(RUNNABLE, RUNNABLE[1:])
                                             if a.lang == b.lang == "python" and a.page == b.page)
    assert "Traceback" not in text, text[-6000:]
    for made in ("build/sample/train.json", "visdrone-val.json", "copy.json", "scores.json", "pr.png", "grid.png",
                 "box-sizes.png", "findings.json", "report.html", "sheet/grid.png", "dist/FlyPose-104-example-v1.0.0.zip",
                 "runs/sample-detector/checkpoints/best/model.safetensors", "det.onnx", "results.frames.json",
                 "tasks.json", "model-tasks.json", "corrected.json", "dist-corrected/FlyPose-104-example-v1.0.1",
                 "thermal-high-swaps.json", "build/split-source/train.json", "dist-aerial/aerial-sample-v1.0.0.zip"):
        assert (work / made).exists(), f"the README's commands did not make {made}"
    assert "README server answered at http://127.0.0.1:5151/" in text
    assert "README server answered at http://127.0.0.1:9090/health" in text
    # release diff of the example's two versions: the one correction make_release_example.py made
    assert "annotations: 0 added, 0 removed, 1 changed" in text
    assert "dist-aerial/aerial-sample-v1.0.0: OK (5 check(s) ran)" in text  # a release of any set
    assert "000000000503.jpg: annotation 5 (input 5): box w 20.61 -> 21.11; keypoints moved: nose 1.00 px" in text
    # the pull with nobody's corrections gives the base set back
    base = json.loads((work / "example/annotations.json").read_text())
    corrected = json.loads((work / "corrected.json").read_text())
    assert corrected["annotations"] == base["annotations"]
    assert len(json.loads((work / "tasks.json").read_text())) == len(base["images"])
