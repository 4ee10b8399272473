"""The annotation round trip through a real Label Studio 1.23.2 on 127.0.0.1 (scripts/label-studio.sh
installs it into a venv of its own and starts it), and its labeling page in a real headless Chromium.

The test acts as an annotator would, through Label Studio's own API: it moves a box, deletes a
person, adds one, changes a keypoint's visibility, marks a don't-care region and skips a task,
then pulls and compares the corrected set with what was done, field by field.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from flypose_data.cli import main
from flypose_data.core import PersonSet
from flypose_data.core.keypoints import KEYPOINT_NAMES

from .conftest import headless_chromium

REPO = Path(__file__).resolve().parents[1]

import label_studio_sdk  # noqa: F401  (a test dependency: a missing one fails, never skips)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("ls-root")
    subprocess.run([sys.executable, str(REPO / "scripts/make_release_example.py"), str(root / "example")],
                   check=True, capture_output=True)
    data = tmp_path_factory.mktemp("ls-data")
    port = _free_port()
    out = subprocess.run(["bash", str(REPO / "scripts/label-studio.sh"), "start", "--root", str(root), "--data",
                          str(data), "--port", str(port), "--email", "ann@flypose.local"],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    info = dict(line.split(" ", 1) for line in out.stdout.strip().splitlines())
    info.update(root=root, example=root / "example", password=(data / "password").read_text(),
                log=data / "server.log")
    try:
        yield info
    finally:
        subprocess.run(["bash", str(REPO / "scripts/label-studio.sh"), "stop", "--data", str(data)], timeout=60)


@pytest.fixture
def env(server, monkeypatch):
    monkeypatch.setenv("LABEL_STUDIO_TOKEN_FILE", server["token_file"])
    monkeypatch.setenv("LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT", str(server["root"]))
    monkeypatch.delenv("LABEL_STUDIO_API_KEY", raising=False)
    return server


def _sdk(server):
    from label_studio_sdk import LabelStudio

    return LabelStudio(base_url=server["url"], api_key=Path(server["token_file"]).read_text())


def _invoke(args):
    res = CliRunner().invoke(main, args)
    return res


def _results(base: PersonSet) -> list[dict]:
    """Model-like results: the ground truth with confident points, scores 0.9 down."""
    out = []
    for k, a in enumerate(base.annotation_records):
        kp = np.asarray(a["keypoints"], np.float64).reshape(17, 3)
        kp[:, 2] = np.where(kp[:, 2] > 0, 0.9, 0.05)
        out.append({"image_id": a["image_id"], "category_id": 1, "bbox": a["bbox"], "score": 0.9 - 0.01 * k,
                    "keypoints": kp.ravel().tolist()})
    return out


def _push_predictions(env, tmp_path, project: str, *extra: str):
    """Tasks with model-like predictions for the example, pushed into `project`: (base, push's result)."""
    example = env["example"]
    base = PersonSet.from_coco(example / "annotations.json")
    (tmp_path / "r.json").write_text(json.dumps(_results(base)))
    res = _invoke(["annotate", "tasks", str(example / "annotations.json"), "--images-root", str(example / "images"),
                   "--results", str(tmp_path / "r.json"), *extra, "-o", str(tmp_path / "tasks.json")])
    assert res.exit_code == 0, res.output
    res = _invoke(["annotate", "push", str(tmp_path / "tasks.json"), "--url", env["url"], "--project", project])
    assert res.exit_code == 0, res.output
    return base, res


def test_round_trip_through_a_live_server(env, tmp_path):
    example = env["example"]
    base_path = example / "annotations.json"
    base, res = _push_predictions(env, tmp_path, "round-trip", "--priority", "uncertainty")
    assert "imported 6 task(s)" in res.output
    res = _invoke(["annotate", "push", str(tmp_path / "tasks.json"), "--url", env["url"], "--project", "round-trip"])
    assert res.exit_code == 0 and "imported 0 task(s), 6 already there" in res.output, res.output

    ls = _sdk(env)
    proj = [p for p in ls.projects.list() if p.title == "round-trip"][0]
    tasks = {t.data["flypose_image_id"]: t for t in ls.tasks.list(project=proj.id)}
    assert len(tasks) == 6
    # the image is served to a logged-in client through the local storage entry
    import httpx
    access = httpx.post(env["url"] + "/api/token/refresh/", json={"refresh": Path(env["token_file"]).read_text()}).json()["access"]
    first = next(iter(tasks.values()))
    r = httpx.get(env["url"] + first.data["image"], headers={"Authorization": f"Bearer {access}"})
    assert r.status_code == 200 and cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR) is not None

    by_image = base.by_image()
    sizes = {im["id"]: (im["width"], im["height"]) for im in base.image_records}
    multi = [i for i, rows in by_image.items() if len(rows) >= 2]
    ids = sorted(tasks)
    # the widest person with points: a 1.5 px move keeps its points within validate's margin of the box
    widest = max((a for a in base.annotation_records if a["num_keypoints"]), key=lambda a: a["bbox"][2])
    img_move = widest["image_id"]
    img_delete = [i for i in multi if i != img_move][0]
    img_dc, img_skip = [i for i in ids if i not in (img_move, img_delete)][:2]

    def prediction(image_id):  # the model's (the set's own persons are the other prediction)
        preds = [p for p in ls.predictions.list(task=tasks[image_id].id) if p.model_version.startswith("flypose-data results")]
        return json.loads(json.dumps(preds[0].result))

    # 1. move a box by +1.5 px in x, and mark its first keypoint occluded
    result = prediction(img_move)
    w, h = sizes[img_move]
    rank = [a["id"] for a in base.annotation_records if a["image_id"] == img_move].index(widest["id"])
    box = next(r for r in result if r["id"] == f"p{rank}")
    box["value"]["x"] += 1.5 / w * 100
    first = int(np.flatnonzero(np.reshape(widest["keypoints"], (17, 3))[:, 2] == 2)[0])  # a visible point
    vis = next(r for r in result if r["from_name"] == "visibility" and r["id"] == f"p{rank}_{KEYPOINT_NAMES[first]}")
    vis["value"]["choices"] = ["occluded"]
    ls.annotations.create(id=tasks[img_move].id, result=result, lead_time=12.5)
    # 2. delete the first person (its box, points and choices), add a new person with two points
    result = prediction(img_delete)
    w, h = sizes[img_delete]
    gone = next(r for r in result if r["from_name"] == "box")["id"]
    result = [r for r in result if r["id"] != gone and not r["id"].startswith(gone + "_")]
    geom = {"to_name": "image", "original_width": w, "original_height": h, "image_rotation": 0}
    result.append({"id": "new1", "from_name": "box", "type": "rectanglelabels", **geom,
                   "value": {"x": 1.0, "y": 2.0, "width": 10.0, "height": 20.0, "rotation": 0,
                             "rectanglelabels": ["person"]}})
    for rid, name, x, y, choice in (("new1_n", "nose", 5.0, 4.0, "visible"), ("new1_la", "left_ankle", 6.0, 20.0, "occluded")):
        result.append({"id": rid, "parentID": "new1", "from_name": "kp", "type": "keypointlabels", **geom,
                       "value": {"x": x, "y": y, "width": 0.5, "keypointlabels": [name]}})
        result.append({"id": rid, "from_name": "visibility", "type": "choices", **geom,
                       "value": {"x": x, "y": y, "width": 0.5, "choices": [choice]}})
    ls.annotations.create(id=tasks[img_delete].id, result=result, lead_time=30.0)
    # 3. accept the pre-labels and mark a don't-care region
    result = prediction(img_dc)
    w, h = sizes[img_dc]
    result.append({"id": "dc1", "from_name": "box", "type": "rectanglelabels", "to_name": "image",
                   "original_width": w, "original_height": h, "image_rotation": 0,
                   "value": {"x": 50.0, "y": 50.0, "width": 25.0, "height": 25.0, "rotation": 0,
                             "rectanglelabels": ["dont_care"]}})
    ls.annotations.create(id=tasks[img_dc].id, result=result, lead_time=8.0)
    # 4. skip one
    ls.annotations.create(id=tasks[img_skip].id, result=[], was_cancelled=True, lead_time=1.0)

    out = tmp_path / "corrected.json"
    res = _invoke(["annotate", "pull", "--url", env["url"], "--project", "round-trip", "--base", str(base_path),
                   "-o", str(out), "--export", str(tmp_path / "export.json")])
    assert res.exit_code == 0, res.output
    assert "6 tasks: 3 annotated, 1 skipped, 0 unfinished, 2 not annotated" in res.output, res.output
    got = PersonSet.from_coco(out)
    log = json.loads((tmp_path / "corrected.changes.json").read_text())
    assert got.image_records == base.image_records  # ids, names, attributes from the base

    def anns(ps, image_id):
        return [ps.annotation_records[r] for r in ps.by_image().get(image_id, np.zeros(0, int)).tolist()]

    # untouched tasks: the base annotations, bit for bit
    for image_id in ids:
        if image_id not in (img_move, img_delete, img_dc):
            assert anns(got, image_id) == anns(base, image_id)
    # 1. the moved box: +1.5 px in x, the rest within 1e-3 px, first keypoint v=1, the others as they were
    moved = anns(got, img_move)
    old = anns(base, img_move)
    assert len(moved) == len(old)
    k = int(box["id"][1:])  # prediction regions are p<rank>: results were sorted by score, as the base is
    moved, old = moved[k:], old[k:]
    assert moved[0]["bbox"][0] == pytest.approx(old[0]["bbox"][0] + 1.5, abs=1e-3)
    assert moved[0]["bbox"][1:] == pytest.approx(old[0]["bbox"][1:], abs=1e-3)
    k_new, k_old = np.reshape(moved[0]["keypoints"], (17, 3)), np.reshape(old[0]["keypoints"], (17, 3))
    assert k_new[first, 2] == 1
    # the model's points are pre-labelled 'visible' (a model does not know occlusion): v=2 where labelled
    assert np.array_equal(np.delete(k_new[:, 2], first), np.delete(np.where(k_old[:, 2] > 0, 2, 0), first))
    assert np.abs(k_new[:, :2] - k_old[:, :2]).max() < 1e-3
    prov = moved[0]["attributes"]["annotation"]
    assert prov["annotator"] == "ann@flypose.local" and prov["lead_time_s"] == 12.5
    assert prov["task_id"] == tasks[img_move].id and prov["created_at"] and prov["updated_at"]
    # 2. one person fewer, one new with exactly its two points
    after = anns(got, img_delete)
    assert len(after) == len(anns(base, img_delete))  # one deleted, one added
    new = [a for a in after if a["bbox"][0] == pytest.approx(sizes[img_delete][0] * 0.01, abs=1e-3)]
    assert len(new) == 1 and new[0]["num_keypoints"] == 2
    kn = np.reshape(new[0]["keypoints"], (17, 3))
    nose, ankle = KEYPOINT_NAMES.index("nose"), KEYPOINT_NAMES.index("left_ankle")
    assert kn[nose, 2] == 2 and kn[ankle, 2] == 1 and (kn[:, 2] > 0).sum() == 2
    assert kn[nose, 0] == pytest.approx(sizes[img_delete][0] * 0.05, abs=1e-3)
    # 3. the don't-care region
    dc = [a for a in anns(got, img_dc) if a["iscrowd"] == 1]
    assert len(dc) == 1 and dc[0]["bbox"][2] == pytest.approx(sizes[img_dc][0] * 0.25, abs=1e-3)
    # the change log says the same
    s = log["summary"]
    assert (s["added"], s["removed"], s["box_moved"]) == (2, 1, 1), s
    expected_vis = 0  # persons whose flags differ: accepted 'visible' pre-labels, and the one made occluded
    for image_id in (img_move, img_delete, img_dc):
        for a in anns(base, image_id):
            if image_id == img_delete and a is anns(base, img_delete)[0]:
                continue  # deleted
            v = np.reshape(a["keypoints"], (17, 3))[:, 2]
            nv = np.where(v > 0, 2, 0)
            if a["id"] == widest["id"]:
                nv[first] = 1
            expected_vis += int((nv != v).any())
    assert s["visibility_changed"] == expected_vis and log["tasks"]["skipped"] == 1
    entry = next(c for im in log["images"] if im["image_id"] == img_move for c in im["changes"]
                 if c["kind"] == "visibility_changed" and c["old_id"] == widest["id"])
    assert f"{KEYPOINT_NAMES[first]} v=2 -> 1" in entry["detail"]
    assert log["by_annotator"]["ann@flypose.local"]["tasks"] == 3
    # validate and release build take the corrected set as any set
    res = _invoke(["validate", str(out)])
    assert res.exit_code in (0, 1), res.output
    meta = example / "meta/release.yaml"
    res = _invoke(["release", "build", str(meta), "--annotations", str(out), "--images", str(example / "images"),
                   "-o", str(tmp_path / "dist")])
    assert res.exit_code == 0 or "expected" in res.output, res.output


def test_prefilled_ground_truth_round_trip_is_lossless(env, tmp_path):
    example = env["example"]
    base_path = example / "annotations.json"
    base = PersonSet.from_coco(base_path)
    res = _invoke(["annotate", "tasks", str(base_path), "--images-root", str(example / "images"),
                   "-o", str(tmp_path / "t.json")])
    assert res.exit_code == 0, res.output
    res = _invoke(["annotate", "push", str(tmp_path / "t.json"), "--url", env["url"], "--project", "prefilled"])
    assert res.exit_code == 0, res.output
    ls = _sdk(env)
    proj = [p for p in ls.projects.list() if p.title == "prefilled"][0]
    task = next(t for t in ls.tasks.list(project=proj.id) if len(base.by_image()[t.data["flypose_image_id"]]) >= 2)
    assert not ls.annotations.list(id=task.id)  # the set's persons came as a prediction: nothing done yet
    result = json.loads(json.dumps(ls.predictions.list(task=task.id)[0].result))
    point = next(r for r in result if r["from_name"] == "kp")
    point["value"]["y"] += 1.0
    for r in result:  # the choice repeats its point's geometry
        if r["from_name"] == "visibility" and r["id"] == point["id"]:
            r["value"]["y"] = point["value"]["y"]
    ls.annotations.create(id=task.id, result=result, lead_time=5.0)  # what Submit saves
    out = tmp_path / "c.json"
    res = _invoke(["annotate", "pull", "--url", env["url"], "--project", "prefilled", "--base", str(base_path),
                   "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "1 annotated" in res.output and "5 not annotated" in res.output, res.output
    got = PersonSet.from_coco(out)
    changed_id = int(point["parentID"][1:])
    for a, b in zip(base.annotation_records, got.annotation_records):
        assert a["id"] == b["id"]
        if a["id"] == changed_id:
            assert b["bbox"] == a["bbox"] or np.allclose(b["bbox"], a["bbox"], atol=1e-3)
            assert b["attributes"]["annotation"]["task_id"] == task.id
            assert {k: v for k, v in b["attributes"].items() if k != "annotation"} == a.get("attributes", {})
        else:
            assert a == b  # untouched: the record itself
    log = json.loads((tmp_path / "c.changes.json").read_text())
    assert log["summary"]["keypoints_moved"] == 1 and log["summary"]["added"] == 0


def test_bad_server_input_is_one_line(env, tmp_path, monkeypatch):
    example = env["example"]
    base = example / "annotations.json"
    out = tmp_path / "c.json"
    # unreachable
    res = _invoke(["annotate", "pull", "--url", f"http://127.0.0.1:{_free_port()}", "--project", "x", "--base",
                   str(base), "-o", str(out)])
    assert res.exit_code == 2 and "cannot reach Label Studio" in res.output, res.output
    # wrong token
    bad = tmp_path / "token"
    bad.write_text("not-a-token")
    res = _invoke(["annotate", "pull", "--url", env["url"], "--project", "x", "--base", str(base), "-o", str(out),
                   "--token-file", str(bad)])
    assert res.exit_code == 2 and "token was refused" in res.output, res.output
    # a project with another labeling config
    ls = _sdk(env)
    ls.projects.create(title="other-config", label_config='<View><Image name="image" value="$image"/>'
                       '<RectangleLabels name="box" toName="image"><Label value="car"/></RectangleLabels></View>')
    res = _invoke(["annotate", "pull", "--url", env["url"], "--project", "other-config", "--base", str(base),
                   "-o", str(out)])
    assert res.exit_code == 2 and "another labeling config" in res.output, res.output
    # pull never writes over its base
    res = _invoke(["annotate", "pull", "--url", env["url"], "--project", "x", "--base", str(base), "-o", str(base)])
    assert res.exit_code == 2 and "refusing to write over" in res.output
    assert not out.exists()


def test_labeling_page_draws_the_prelabels(env, tmp_path):
    base, _ = _push_predictions(env, tmp_path, "browser", "-n", "1")
    ls = _sdk(env)
    proj = [p for p in ls.projects.list() if p.title == "browser"][0]
    task = list(ls.tasks.list(project=proj.id))[0]
    n_persons = len(base.by_image()[task.data["flypose_image_id"]])

    driver = headless_chromium(tmp_path, 1400, 1000)
    shot = Path(os.environ.get("FLYPOSE_LS_SCREENSHOT", tmp_path / "labeling.png"))
    try:
        driver.set_page_load_timeout(120)
        driver.get(env["url"] + "/user/login/")
        driver.find_element("name", "email").send_keys("ann@flypose.local")
        driver.find_element("name", "password").send_keys(env["password"])
        driver.find_element("css selector", "button[type=submit], input[type=submit]").click()
        time.sleep(2)
        driver.get(f"{env['url']}/projects/{proj.id}/data?task={task.id}")
        deadline = time.time() + 90
        regions = 0
        while time.time() < deadline:
            drawn = driver.execute_script(
                "const c = Array.from(document.querySelectorAll('canvas'));"
                "const imgs = Array.from(document.images).filter(i => i.complete && i.naturalWidth > 0"
                " && i.src.includes('local-files'));"
                "return [c.length, imgs.length];")
            regions = len(driver.find_elements("css selector", "[class*='region-item'], [class*='RegionItem'],"
                                               " [class*='outliner-item'], [class*='treeNode'], [class*='tree-node']"))
            if drawn[0] > 0 and drawn[1] > 0 and regions >= n_persons:
                break
            time.sleep(1)
        time.sleep(2)
        text = driver.find_element("tag name", "body").text
        assert driver.save_screenshot(str(shot))
    finally:
        driver.quit()
    assert drawn[0] > 0 and drawn[1] > 0, drawn  # the canvas and the served image
    assert regions >= n_persons, (regions, text[:2000])
    img = cv2.imread(str(shot))
    assert img is not None and img.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 100


def test_label_studio_asks_the_ml_backend_for_prelabels(env, tiny_models, tmp_path):
    """`annotate serve` connected to a project as Label Studio's UI connects a model; the data
    manager's 'Retrieve predictions' action makes the server call /predict and store the answer."""
    example = env["example"]
    res = _invoke(["annotate", "tasks", str(example / "annotations.json"), "--images-root", str(example / "images"),
                   "-n", "2", "-o", str(tmp_path / "t.json")])
    assert res.exit_code == 0, res.output
    # tasks without pre-labels: the backend gives them
    (tmp_path / "t.json").write_text(json.dumps([{"data": t["data"]} for t in json.loads((tmp_path / "t.json").read_text())]))
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "flypose_data.cli", "annotate", "serve", "--detector",
                             str(tiny_models["det_onnx"]), "--pose", str(tiny_models["pose_onnx"]), "--port", str(port),
                             "--det-threshold", "0", "--document-root", str(env["root"])],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        import httpx
        deadline = time.time() + 60
        while time.time() < deadline:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.5)
        ls = _sdk(env)
        proj = ls.projects.create(title="ml-backend", label_config=__import__(
            "flypose_data.annotate.labelstudio", fromlist=["label_config"]).label_config())
        ls.import_storage.local.create(project=proj.id, path=str(example), use_blob_urls=True)
        ls.projects.import_tasks(proj.id, request=json.loads((tmp_path / "t.json").read_text()))
        backend = ls.ml.create(project=proj.id, url=f"http://127.0.0.1:{port}", title="flypose")
        assert backend.state in ("CO", "CONNECTED", None) or str(backend.state).endswith("CO"), backend.state
        ls.actions.create(id="retrieve_tasks_predictions", project=proj.id, selected_items={"all": True, "excluded": []})
        tasks = list(ls.tasks.list(project=proj.id))
        preds = [ls.predictions.list(task=t.id) for t in tasks]
    finally:
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
    assert all(len(p) == 1 for p in preds), (preds, out)
    result = preds[0][0].result
    assert preds[0][0].model_version.startswith("flypose-data det.onnx + pose.onnx")
    boxes = {r["id"] for r in result if r["from_name"] == "box"}
    assert boxes and all(r["parentID"] in boxes for r in result if r["from_name"] == "kp")


def test_label_studio_serves_each_odd_file_name_as_that_file(env, tmp_path):
    """The percent-encoded URLs of `annotate tasks` (issue 32) in their consumer: the live server's
    local-files view, logged in as the annotator, answers each task's image with that file's bytes
    (`e%41.jpg` is not `eA.jpg`, `a&b.jpg` not `a`)."""
    import http.cookiejar
    import re
    import urllib.parse
    import urllib.request

    example = env["example"]
    images = env["root"] / "odd" / "images"
    images.mkdir(parents=True)
    names = ["a&b.jpg", "c+d.jpg", "e%41.jpg", "f#g.jpg", "h i.jpg", "k%.jpg"]
    src = sorted((example / "images").iterdir())[0].read_bytes()
    doc = json.loads((example / "annotations.json").read_text())
    doc["images"] = [{**doc["images"][0], "id": i + 1, "file_name": n} for i, n in enumerate(names)]
    doc["annotations"] = []
    for i, n in enumerate(names + ["eA.jpg"]):  # every file its own bytes: a wrong one is seen
        (images / n).write_bytes(src + bytes([i]))
    base = env["root"] / "odd" / "odd.json"
    base.write_text(json.dumps(doc))
    res = _invoke(["annotate", "tasks", str(base), "--images-root", str(images), "-o", str(tmp_path / "t.json")])
    assert res.exit_code == 0, res.output
    res = _invoke(["annotate", "push", str(tmp_path / "t.json"), "--url", env["url"], "--project", "odd-names"])
    assert res.exit_code == 0, res.output
    # logged in as a person is (the local-files view takes the session, as the labeling page does)
    jar = http.cookiejar.CookieJar()
    opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(jar))
    login = f"{env['url']}/user/login/"
    csrf = re.search(r'name="csrfmiddlewaretoken" value="([^"]+)"', opener.open(login, timeout=30).read().decode()).group(1)
    form = urllib.parse.urlencode({"email": env["email"], "password": env["password"], "csrfmiddlewaretoken": csrf})
    opener.open(urllib.request.Request(login, data=form.encode(), headers={"Referer": login}), timeout=30)
    ls = _sdk(env)
    proj = [p for p in ls.projects.list() if p.title == "odd-names"][0]
    served = {}
    for t in ls.tasks.list(project=proj.id):
        with opener.open(env["url"] + t.data["image"], timeout=30) as r:
            assert r.status == 200, (t.data["image"], r.status)
            served[t.data["flypose_file_name"]] = r.read()
    assert served == {n: (images / n).read_bytes() for n in names}


# ------------------------------------------------------------------ an annotator in the browser


class _Annotator:
    """A person in headless Chromium: logs in, opens a project's labeling stream ("Label All
    Tasks"), selects regions in the Regions panel, drags points on the canvas, presses buttons.
    Nothing goes through the API."""

    def __init__(self, env, tmp_path):
        self.env, self.shots = env, Path(os.environ.get("FLYPOSE_LS_SCREENSHOTS", tmp_path))
        self.shots.mkdir(parents=True, exist_ok=True)
        self.d = headless_chromium(tmp_path, 1400, 1000, logs=True)
        self.d.set_page_load_timeout(120)

    def log_in(self):
        d = self.d
        d.get(self.env["url"] + "/user/login/")
        d.find_element("name", "email").send_keys(self.env["email"])
        d.find_element("name", "password").send_keys(self.env["password"])
        d.find_element("css selector", "button[type=submit], input[type=submit]").click()
        time.sleep(2)

    def _wait(self, what, fn, timeout=90):
        from selenium.common.exceptions import StaleElementReferenceException

        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                got = fn()
            except StaleElementReferenceException:  # the page re-rendered between finding and reading: look again
                got = None
            if got:
                return got
            time.sleep(0.5)
        self.d.save_screenshot(str(self.shots / "timeout.png"))
        raise AssertionError(f"the labeling page never showed {what}: {self.body()[:1500]}")

    def body(self) -> str:
        return self.d.find_element("tag name", "body").text

    def buttons(self, text: str):
        return [b for b in self.d.find_elements("css selector", "button") if b.text.strip() == text and b.is_displayed()]

    def label_all_tasks(self, project_id: int):
        self.d.get(f"{self.env['url']}/projects/{project_id}/data")
        self._wait("'Label All Tasks'", lambda: self.buttons("Label All Tasks"))[0].click()
        return self.task_shown()

    def task_shown(self) -> str:
        """The task id the labeling stream shows ('#7'), once its image and Submit are there."""
        import re

        def ready():
            img = self.image_rect()
            lines = self.body().splitlines()
            # the task id stands above "1 of 6" at the foot of the labeling view (its '#' is CSS)
            m = [lines[i - 1] for i in range(1, len(lines)) if re.fullmatch(r"\d+ of \d+", lines[i])
                 and lines[i - 1].lstrip("#").isdigit()]
            return m and img and self.buttons("Submit") and "#" + m[0].lstrip("#")
        return self._wait("a task", ready)

    def image_rect(self):
        return self.d.execute_script(
            "const i = Array.from(document.images).filter(i => i.src.startsWith('blob:') && i.complete"
            " && i.naturalWidth > 0)[0]; if (!i) return null;"
            "const r = i.getBoundingClientRect(); return [r.left, r.top, r.width, r.height];")

    def select_region(self, name: str):
        """Click a region in the Regions panel (on a small person a click on the canvas grabs the box)."""
        items = [e for e in self.d.find_elements("xpath", f"//*[normalize-space(text())='{name}']") if e.is_displayed()]
        items[-1].click()
        self._wait(f"{name} selected", lambda: "ID " in self.body() or name in self.info())

    def info(self) -> str:
        text = self.body()
        return text.split("History", 1)[1].split("Regions", 1)[0] if "History" in text else ""

    def drag(self, x_pct: float, y_pct: float, dx_screen: int) -> float:
        """Drag from (x %, y %) of the image by dx_screen px, in small steps as a hand does; the image's
        width on the screen."""
        from selenium.webdriver.common.actions.action_builder import ActionBuilder

        left, top, width, height = self.image_rect()
        x, y = round(left + x_pct / 100 * width), round(top + y_pct / 100 * height)
        ab = ActionBuilder(self.d)
        ab.pointer_action.move_to_location(x, y)
        ab.pointer_action.pointer_down()
        for s in range(1, 11):
            ab.pointer_action.move_to_location(x + round(dx_screen * s / 10), y)
        ab.pointer_action.pointer_up()
        ab.perform()
        time.sleep(1)
        return width

    def choose(self, choice: str):
        """Click a choice of the selected region (shown under the image: scrolled to first, as a
        person scrolls the labeling view's panel)."""
        e = self._wait(f"the choice {choice}", lambda: [e for e in self.d.find_elements(
            "xpath", f"//*[normalize-space(text())='{choice}']") if e.is_displayed()])[0]
        self.d.execute_script("arguments[0].scrollIntoView({block: 'center'});", e)
        time.sleep(0.5)
        e.click()
        time.sleep(0.5)

    def submit(self, shot: str):
        self.d.save_screenshot(str(self.shots / shot))
        before = self.task_shown()
        self.buttons("Submit")[0].click()
        self._wait("the next task", lambda: not self.buttons("Submit") or self.task_shown() != before, 60)
        time.sleep(2)

    def requests(self) -> list[str]:
        urls = []
        for entry in self.d.get_log("performance"):
            msg = json.loads(entry["message"])["message"]
            if msg.get("method") == "Network.requestWillBeSent":
                urls.append(msg["params"]["request"]["url"])
        return urls


def test_an_annotator_works_the_queue_in_the_browser(env, tmp_path):
    """Issue 31: a person, in the browser only. Push the set's persons as predictions (nothing is
    done on arrival), Label All Tasks, accept the first task's pre-labels with Submit, on the next
    drag one keypoint and change one visibility, Submit; then in a per-person project move a point
    in the zoomed crop. Pull both: the change log holds exactly those edits (the crop's mapped to
    the frame), every other record is the base's; the browser asked nothing of any host but
    127.0.0.1."""
    example = env["example"]
    base_path = example / "annotations.json"
    base = PersonSet.from_coco(base_path)
    ls = _sdk(env)

    res = _invoke(["annotate", "tasks", str(base_path), "--images-root", str(example / "images"), "-o",
                   str(tmp_path / "full.json")])
    assert res.exit_code == 0, res.output
    tasks = json.loads((tmp_path / "full.json").read_text())
    res = _invoke(["annotate", "push", str(tmp_path / "full.json"), "--url", env["url"], "--project", "browser-queue"])
    assert res.exit_code == 0, res.output
    proj = [p for p in ls.projects.list() if p.title == "browser-queue"][0]
    proj = ls.projects.get(proj.id)
    assert proj.show_collab_predictions and proj.sampling == "Sequential sampling"
    assert proj.model_version == tasks[0]["predictions"][0]["model_version"]
    there = list(ls.tasks.list(project=proj.id))
    assert len(there) == 6 and not any(t.is_labeled for t in there)  # nothing done on arrival

    res = _invoke(["annotate", "tasks", str(base_path), "--images-root", str(example / "images"), "--per-person",
                   "-o", str(tmp_path / "pp.json")])
    assert res.exit_code == 0, res.output
    pp = json.loads((tmp_path / "pp.json").read_text())
    crop_task = next(t for t in pp if sum(r["from_name"] == "kp" for r in t["predictions"][0]["result"]) >= 5)
    (tmp_path / "pp1.json").write_text(json.dumps([crop_task]))
    res = _invoke(["annotate", "push", str(tmp_path / "pp1.json"), "--url", env["url"], "--project", "browser-crops"])
    assert res.exit_code == 0, res.output
    proj_pp = [p for p in ls.projects.list() if p.title == "browser-crops"][0]

    second = tasks[1]
    kps = [r for r in second["predictions"][0]["result"] if r["from_name"] == "kp"]
    dragged, flipped = kps[0], kps[1]
    flipped_choice = next(r for r in second["predictions"][0]["result"] if r["from_name"] == "visibility"
                          and r["id"] == flipped["id"])["value"]["choices"][0]
    new_choice = "occluded" if flipped_choice == "visible" else "visible"
    crop_point = next(r for r in crop_task["predictions"][0]["result"] if r["from_name"] == "kp")

    who = _Annotator(env, tmp_path)
    try:
        who.log_in()
        first_id = who.label_all_tasks(proj.id)
        assert first_id == f"#{min(t.id for t in there)}"  # the queue's first task
        who.submit("1-accepted.png")                      # its pre-labels accepted as they are
        assert who.task_shown() == f"#{sorted(t.id for t in there)[1]}"
        who.select_region(dragged["value"]["keypointlabels"][0])
        shown_width = who.drag(dragged["value"]["x"], dragged["value"]["y"], 30)
        who.select_region(flipped["value"]["keypointlabels"][0])
        who.choose(new_choice)
        who.submit("2-corrected-full-frame.png")

        who.label_all_tasks(proj_pp.id)
        who.select_region(crop_point["value"]["keypointlabels"][0])
        crop_width = who.drag(crop_point["value"]["x"], crop_point["value"]["y"], 40)
        who.submit("3-corrected-zoomed-person.png")
        requests = who.requests()
    finally:
        who.d.quit()
    outside = sorted({u.split("/")[2] for u in requests if u.startswith("http") and not u.startswith(env["url"])})
    assert requests and not outside, outside

    # pull: exactly what the person did
    res = _invoke(["annotate", "pull", "--url", env["url"], "--project", "browser-queue", "--base", str(base_path),
                   "-o", str(tmp_path / "c.json"), "--export", str(tmp_path / "export.json")])
    assert res.exit_code == 0, res.output
    assert "6 tasks: 2 annotated, 0 skipped, 0 unfinished, 4 not annotated" in res.output, res.output
    log = json.loads((tmp_path / "c.changes.json").read_text())
    s = log["summary"]
    assert (s["keypoints_moved"], s["visibility_changed"], s["added"], s["removed"], s["box_moved"]) == (1, 1, 0, 0, 0), s
    assert list(log["by_annotator"]) == [env["email"]]
    got = PersonSet.from_coco(tmp_path / "c.json")
    person = int(dragged["parentID"][1:])
    old = {a["id"]: a for a in base.annotation_records}
    new = {a["id"]: a for a in got.annotation_records}
    assert set(old) == set(new)
    for i in old:
        if i != person:
            assert new[i] == old[i]  # the accepted task and every untouched one: the base records
    j, jf = KEYPOINT_NAMES.index(dragged["value"]["keypointlabels"][0]), KEYPOINT_NAMES.index(flipped["value"]["keypointlabels"][0])
    ko, kn = np.reshape(old[person]["keypoints"], (17, 3)), np.reshape(new[person]["keypoints"], (17, 3))
    width = next(im["width"] for im in base.image_records if im["id"] == second["data"]["flypose_image_id"])
    assert kn[j, 0] - ko[j, 0] == pytest.approx(30 * width / shown_width, abs=1.0)  # 30 screen px, in image px
    assert kn[j, 1] == pytest.approx(ko[j, 1], abs=1.0)
    assert kn[jf, 2] == {"visible": 2, "occluded": 1}[new_choice] and kn[jf, :2].tolist() == ko[jf, :2].tolist()
    assert new[person]["bbox"] == old[person]["bbox"] and new[person]["area"] == old[person]["area"]
    prov = new[person]["attributes"]["annotation"]
    assert prov["annotator"] == env["email"] and prov["lead_time_s"] > 0
    # the export's own percentages give the written values (4 decimals)
    exported = json.loads((tmp_path / "export.json").read_text())
    ann = next(t for t in exported if t["data"]["flypose_image_id"] == second["data"]["flypose_image_id"])["annotations"][0]
    point = next(r for r in ann["result"] if r["id"] == dragged["id"] and r["from_name"] == "kp")
    assert kn[j, 0] == pytest.approx(point["value"]["x"] / 100 * width, abs=1e-4)
    assert all(r.get("origin") in ("prediction", "prediction-changed") for r in ann["result"])

    res = _invoke(["annotate", "pull", "--url", env["url"], "--project", "browser-crops", "--base", str(base_path),
                   "-o", str(tmp_path / "cp.json"), "--export", str(tmp_path / "export-pp.json")])
    assert res.exit_code == 0, res.output
    log = json.loads((tmp_path / "cp.changes.json").read_text())
    assert (log["summary"]["keypoints_moved"], log["summary"]["added"], log["summary"]["box_moved"]) == (1, 0, 0), log
    got = {a["id"]: a for a in PersonSet.from_coco(tmp_path / "cp.json").annotation_records}
    person = crop_task["data"]["flypose_person_id"]
    for i in old:
        if i != person:
            assert got[i] == old[i]
    j = KEYPOINT_NAMES.index(crop_point["value"]["keypointlabels"][0])
    ko, kn = np.reshape(old[person]["keypoints"], (17, 3)), np.reshape(got[person]["keypoints"], (17, 3))
    c = crop_task["data"]["flypose_crop"]
    exported = json.loads((tmp_path / "export-pp.json").read_text())[0]["annotations"][0]
    point = next(r for r in exported["result"] if r["id"] == crop_point["id"] and r["from_name"] == "kp")
    assert kn[j, 0] == pytest.approx(c["x"] + point["value"]["x"] / 100 * c["width"], abs=1e-4)  # mapped exactly
    # 40 screen px on a crop shown crop_width px wide: 40 * (crop px per screen px) / scale frame px
    assert kn[j, 0] - ko[j, 0] == pytest.approx(40 * c["width"] / crop_width, abs=0.2)
    assert np.delete(kn, j, 0).tolist() == np.delete(ko, j, 0).tolist()


def test_push_sets_up_two_annotators_per_task_for_agreement(env, tmp_path):
    """The open-source server's overlap is the project's maximum annotations per task: push
    --annotators 2 sets it, and boxes-only tasks give each person no points to anchor on."""
    example = env["example"]
    res = _invoke(["annotate", "tasks", str(example / "annotations.json"), "--images-root", str(example / "images"),
                   "--boxes-only", "-o", str(tmp_path / "a.json")])
    assert res.exit_code == 0, res.output
    res = _invoke(["annotate", "push", str(tmp_path / "a.json"), "--url", env["url"], "--project", "agreement-two",
                   "--annotators", "2"])
    assert res.exit_code == 0 and "2 annotation(s) per task" in res.output, res.output
    ls = _sdk(env)
    proj = ls.projects.get([p for p in ls.projects.list() if p.title == "agreement-two"][0].id)
    assert proj.maximum_annotations == 2 and proj.show_collab_predictions
    preds = [p for t in ls.tasks.list(project=proj.id) for p in ls.predictions.list(task=t.id)]
    assert preds and all(r["from_name"] == "box" for p in preds for r in p.result)


def test_push_and_pull_ask_for_no_page_past_the_last(env, tmp_path):
    """Issue 36: the SDK's lists ask for pages until one comes back empty, and Label Studio logs
    an "Invalid page" traceback for each; push (a new and an existing project) and pull read
    only the pages there are."""
    log = Path(env["log"])
    start = log.stat().st_size
    _push_predictions(env, tmp_path, "no-page-past-the-last")
    res = _invoke(["annotate", "push", str(tmp_path / "tasks.json"), "--url", env["url"],
                   "--project", "no-page-past-the-last"])
    assert res.exit_code == 0 and "6 already there" in res.output, res.output
    res = _invoke(["annotate", "pull", "--url", env["url"], "--project", "no-page-past-the-last",
                   "--base", str(env["example"] / "annotations.json"), "-o", str(tmp_path / "c.json")])
    assert res.exit_code == 0, res.output
    with open(log, "rb") as fh:
        fh.seek(start)
        written = fh.read().decode("utf-8", "replace")
    assert "GET /api/projects/" in written or "/api/projects" in written, written[-2000:]  # its requests are logged
    assert "Invalid page" not in written, written[-3000:]
