"""Rerun and MCAP output of a short simulated run, read back with their own libraries: the README's
entity paths / topics are there, one image message per rendered frame, the robot's clock only
moves forward, boxes lie inside their image, and the tree of a known tick is what the live view showed."""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from rich.console import Console

pytest.importorskip("rerun")
pytest.importorskip("mcap")

from follower.app import FollowerApp  # noqa: E402
from follower.behaviors import keys  # noqa: E402
from follower.config import load_profile  # noqa: E402
from follower.record import Recorder, load_recording  # noqa: E402
from follower.view import LiveView, snapshot  # noqa: E402
from follower.viz import mcap_log, rerun_log  # noqa: E402
from follower.viz.mcap_log import McapLogger, read_mcap  # noqa: E402
from follower.viz.rerun_log import RerunLogger  # noqa: E402
from follower.viz.tree_picture import picture_of_tick, render, to_dot  # noqa: E402

README = Path(__file__).resolve().parent.parent / "README.md"
SCENE = {
    "name": "straight-with-a-sofa",
    "corridors": [{"path": [[-2, 0], [12, 0]], "width": 3.0}],
    "boxes": [{"center": [3.5, 1.1], "size": [0.8, 0.5], "height": 0.8}],
    "robot": {"x": 0, "y": 0, "theta": 0},
    "target": {"behaviour": "static", "start": [1.6, 0.2], "yaw": 0.0},
    "people": [{"behaviour": "static", "start": [2.8, -0.9], "yaw": 0.0}],
}
OVERRIDES = ["perception=camera", "controller.kind=proportional", "sim.touch_responder=false", "recovery.lost_timeout_s=0.5"]
REMOVE_AT = 12  # the target vanishes after this tick: hold on, then search
TICKS = 30


class Witness:
    """After the loggers: which frame each tick used, and the snapshot the views drew from."""

    def __init__(self) -> None:
        self.seqs: list[int | None] = []
        self.snaps: list[dict] = []

    def __call__(self, app) -> None:
        f = app.blackboard(keys.RGB_FRAME)
        self.seqs.append(None if f is None else f.seq)
        self.snaps.append(dict(snapshot(app)))
        if len(self.snaps) == REMOVE_AT:
            app.world.remove_person(app.world.target_id)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("viz")
    prof = load_profile("sim", OVERRIDES)
    app = FollowerApp(prof, scenario=SCENE, seed=0)
    app.setup()
    rec = Recorder(d / "rec", prof, frames_every=4).attach(app)
    rr_log = RerunLogger(save=d / "live.rrd").attach(app)
    mc_log = McapLogger(d / "live.mcap").attach(app)
    live = LiveView(Console(file=io.StringIO(), width=100), refresh_hz=1e6, keep_text=True)
    witness = Witness()
    app.on_tick += [live, witness]
    try:
        with live:
            app.run(TICKS / prof.control_rate_hz, fast=True)
    finally:
        rec.close()
        rr_log.close()
        mc_log.close()
    rrd_from_rec = rerun_log.convert_recording(d / "rec", d / "rec.rrd")
    mcap_from_rec = mcap_log.convert_recording(d / "rec", d / "rec.mcap")
    return {"dir": d, "rec": rec, "live": live, "witness": witness, "rrd_conv": rrd_from_rec, "mcap_conv": mcap_from_rec}


def _readme_section(title: str) -> str:
    text = README.read_text(encoding="utf-8")
    i = text.index(title)
    j = text.find("\n#", i + len(title))
    return text[i : j if j > 0 else None]


def _flat(text: str) -> str:
    """Text without whitespace and panel borders (the live panel wraps long lines inside its box)."""
    return re.sub(r"[\s│╭╮╰╯─]", "", text)


def _shown_in(tree_text: str, panel: str) -> bool:
    return _flat(tree_text) in _flat(panel)


def _rrd(path, index="tick", latest=False):
    from rerun.chunk import RrdReader

    store = RrdReader(str(path)).stream().collect()
    return store.reader(index, fill_latest_at=latest).to_arrow_table().to_pylist()


def _col(rows, entity, component):
    name = f"/{entity}:{component}"
    return [(r["tick"], r["robot_time"], r.get(name)) for r in rows]


def test_rerun_recording_has_the_readme_entities_and_one_image_per_frame(run):
    w = run["witness"]
    assert len(w.snaps) == TICKS
    rows = _rrd(run["dir"] / "live.rrd")
    paths = {c.split(":")[0].lstrip("/") for c in rows[0]}
    documented = re.findall(r"^\| `([a-z_/<>A-Z]+)`", _readme_section("### Rerun entity paths"), re.M)
    assert len(documented) >= 15
    for p in documented:
        p = p.replace("<Name>", "Track")
        if p == "world/robot/laser" and not any(k.startswith("world/robot/laser") for k in paths):
            continue  # only where the backend has lasers (the simulator does; checked below)
        if p == "safety" and not any(sn["safety"] for sn in w.snaps):
            continue  # a line only when a rule fired
        assert any(k == p or k.startswith(p + "/") for k in paths), f"README lists {p}, the .rrd has no such entity"
    for p in (*rerun_log.ENTITIES, *rerun_log.SIM_ENTITIES):  # and the code's list is the README's
        assert f"`{p}`" in README.read_text(encoding="utf-8") or p == "tree/nodes", p
    frames = {s for s in w.seqs if s is not None}
    images = [b for _t, _rt, b in _col(rows, "camera/top", "EncodedImage:blob") if b is not None]
    assert len(images) == len(frames) == TICKS  # the simulator renders one frame per tick
    depth = [b for _t, _rt, b in _col(rows, "camera/depth", "DepthImage:buffer") if b is not None]
    assert len(depth) >= TICKS // 2
    # the robot's clock: one row per tick, robot_time rising with it, matching the snapshots
    ticks = sorted((r["tick"], r["robot_time"]) for r in rows)
    assert [t for t, _ in ticks] == [s["i"] for s in w.snaps]
    times = [rt for _, rt in ticks]
    assert all(b > a for a, b in zip(times, times[1:]))
    np.testing.assert_allclose([t.total_seconds() if hasattr(t, "total_seconds") else t / 1e9 for t in times], [s["t"] for s in w.snaps], atol=1e-6)


def test_rerun_boxes_lie_inside_their_image_and_the_target_is_marked(run):
    rows = _rrd(run["dir"] / "live.rrd", latest=True)
    n_boxes = 0
    targets = 0
    for r in rows:
        blob = r.get("/camera/top:EncodedImage:blob")
        centers, halves = r.get("/camera/top/tracks:Boxes2D:centers"), r.get("/camera/top/tracks:Boxes2D:half_sizes")
        if not blob or not centers:
            continue
        img = cv2.imdecode(np.frombuffer(bytes(blob[0]), np.uint8), cv2.IMREAD_COLOR)
        h, w = img.shape[:2]
        for c, hs in zip(centers, halves):
            x1, y1, x2, y2 = c[0] - hs[0], c[1] - hs[1], c[0] + hs[0], c[1] + hs[1]
            assert -0.5 <= x1 <= x2 <= w + 0.5 and -0.5 <= y1 <= y2 <= h + 0.5, (r["tick"], (x1, y1, x2, y2), (w, h))
            n_boxes += 1
        labels = r.get("/camera/top/tracks:Boxes2D:labels") or []
        targets += sum(lb.startswith("TARGET") for lb in labels)
    assert n_boxes >= REMOVE_AT - 2 and targets >= REMOVE_AT - 2
    # positions in the robot frame: the target about 1.6 m ahead once locked (a track needs a few frames)
    first = min((r for r in rows if r.get("/world/robot/target:Points3D:positions")), key=lambda r: r["tick"])
    assert first["tick"] <= 5
    tgt = first["/world/robot/target:Points3D:positions"][0]
    assert 1.2 < tgt[0] < 2.0 and abs(tgt[1]) < 0.5
    assert first.get("/world/walls:LineStrips3D:strips") and first.get("/world/furniture:Boxes3D:half_sizes")
    assert first.get("/world/robot/laser:Points3D:positions")


def test_rerun_tree_of_a_known_tick_is_what_the_live_view_showed(run):
    live, w = run["live"], run["witness"]
    rows = {r["tick"]: r for r in _rrd(run["dir"] / "live.rrd", latest=True)}
    leaves_seen = set()
    for i in (REMOVE_AT - 2, REMOVE_AT + 3, TICKS - 1):
        doc = rows[i]["/tree:TextDocument:text"][0]
        shown = live.texts[i]
        assert _shown_in(doc, shown), (i, doc, shown)  # the logged tree is the live panel's
        snap = w.snaps[i]
        for name in snap["visited"]:
            level = rows[i][f"/tree/nodes/{name}:TextLog:level"][0]
            assert level == snap["status"][name], (i, name)
            leaves_seen.add((name, level))
    assert {("PolicyStep", "SUCCESS"), ("RotateSearch", "RUNNING")} <= leaves_seen, leaves_seen


def test_mcap_topics_images_clock_boxes_and_tree(run):
    w, live = run["witness"], run["live"]
    msgs = read_mcap(run["dir"] / "live.mcap")
    topics = {t: s for t, s, _lt, _m in msgs}
    documented = re.findall(r"^\| `(/[a-z_/]+)` \| `([a-zA-Z.]+)`", _readme_section("### MCAP topics"), re.M)
    assert len(documented) == len(mcap_log.TOPICS)
    for topic, schema in documented:
        assert topics.get(topic) == schema, topic
    images = [m for t, _s, _lt, m in msgs if t == "/camera/top/image"]
    assert len(images) == len({s for s in w.seqs if s is not None}) == TICKS
    times = [lt for _t, _s, lt, _m in msgs]
    assert all(b >= a for a, b in zip(times, times[1:]))  # written in robot-clock order
    ticks = [m for t, _s, _lt, m in msgs if t == "/follower/tree"]
    tt = [m["t"] for m in ticks]
    assert all(b > a for a, b in zip(tt, tt[1:])) and [m["tick"] for m in ticks] == [s["i"] for s in w.snaps]
    import base64

    anns = [m for t, _s, _lt, m in msgs if t == "/camera/top/annotations"]
    img = cv2.imdecode(np.frombuffer(base64.b64decode(images[0]["data"]), np.uint8), cv2.IMREAD_COLOR)
    h, wd = img.shape[:2]
    n = 0
    for a in anns:
        for p in a["points"]:
            for q in p["points"]:
                assert -0.5 <= q["x"] <= wd + 0.5 and -0.5 <= q["y"] <= h + 0.5
                n += 1
    assert n >= 4 * (REMOVE_AT - 2)
    assert sum(1 for a in anns for tx in a["texts"] if tx["text"].startswith("TARGET")) >= REMOVE_AT - 2
    i = REMOVE_AT + 3
    tree = ticks[i]
    for name in w.snaps[i]["visited"]:
        assert next(nd["status"] for nd in tree["nodes"] if nd["name"] == name) == w.snaps[i]["status"][name]
    assert _shown_in(tree["text"], live.texts[i])
    scene = [m for t, _s, _lt, m in msgs if t == "/scene/static"][0]
    assert {e["id"] for e in scene["entities"]} == {"walls", "furniture"}


def test_a_flight_recording_converts_with_one_image_per_recorded_frame(run):
    rec = load_recording(run["dir"] / "rec")
    n_frames = sum(1 for s in rec.ticks if s.get("frame"))
    assert n_frames == run["rec"].frames == len(range(0, TICKS, 4))
    _p, ticks, images = run["rrd_conv"]
    assert (ticks, images) == (TICKS, n_frames)
    rows = _rrd(run["dir"] / "rec.rrd", latest=True)
    assert sum(1 for r in rows if r.get("/camera/top:EncodedImage:blob") is not None and r["tick"] % 4 == 0) == n_frames
    raw = _rrd(run["dir"] / "rec.rrd")
    assert sum(1 for r in raw if r.get("/camera/top:EncodedImage:blob") is not None) == n_frames
    for r in rows:  # boxes scaled to the recorded (half-size) frames
        if r.get("/camera/top/tracks:Boxes2D:centers"):
            for c, hs in zip(r["/camera/top/tracks:Boxes2D:centers"], r["/camera/top/tracks:Boxes2D:half_sizes"]):
                assert c[0] + hs[0] <= 160.5 and c[1] + hs[1] <= 120.5
    msgs = read_mcap(run["dir"] / "rec.mcap")
    assert sum(1 for t, *_ in msgs if t == "/camera/top/image") == n_frames == run["mcap_conv"][2]
    tree = [m for t, _s, _lt, m in msgs if t == "/follower/tree"]
    live_tree = [m for t, _s, _lt, m in read_mcap(run["dir"] / "live.mcap") if t == "/follower/tree"]
    assert [m["nodes"] for m in tree] == [m["nodes"] for m in live_tree]  # the replay logs what the run logged


def test_tree_pictures(run, tmp_path):
    from follower.tree import build_tree

    prof = load_profile("sim", OVERRIDES)
    dot = to_dot(build_tree(prof))
    assert dot.startswith("digraph") and "RotateSearch" in dot and dot.count("->") == sum(1 for _ in build_tree(prof).root.iterate()) - 1
    i = REMOVE_AT + 3
    s = run["witness"].snaps[i]
    colored = to_dot(build_tree(prof), s)
    assert "[RUNNING]" in colored or "[SUCCESS]" in colored
    for fmt in ("png", "svg"):
        out = render(build_tree(prof), fmt, tmp_path / f"t.{fmt}")
        assert Path(out).stat().st_size > 1000
    txt = picture_of_tick(run["dir"] / "rec", i, "text")
    assert _shown_in(txt, run["live"].texts[i])


def test_cli_tree_format_and_replay_conversion(run, tmp_path):
    from typer.testing import CliRunner

    from follower.cli import app

    r = CliRunner().invoke(app, ["tree", "--format", "dot"])
    assert r.exit_code == 0 and r.output.startswith("digraph")
    r = CliRunner().invoke(app, ["replay", str(run["dir"] / "rec"), "--rerun-save", str(tmp_path / "x.rrd"), "--mcap", str(tmp_path / "x.mcap")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "x.rrd").stat().st_size > 0 and (tmp_path / "x.mcap").stat().st_size > 0
    assert f"({TICKS} ticks, {len(range(0, TICKS, 4))} images)" in r.output


def test_a_writer_process_that_dies_is_reported_once_and_the_run_goes_on(tmp_path, capsys):
    prof = load_profile("sim", OVERRIDES)
    app = FollowerApp(prof, scenario=SCENE, seed=0)
    app.setup()
    lg = RerunLogger(save=tmp_path / "x.rrd").attach(app)
    proc = lg.writer._proc
    assert proc.is_alive() and proc.pid != os.getpid()  # the writer is another process
    ticks = []

    def kill_at_5(app) -> None:
        ticks.append(1)
        if len(ticks) == 5:
            proc.kill()
            proc.join(10)

    app.on_tick.insert(0, kill_at_5)
    m = app.run(15 / prof.control_rate_hz, fast=True)
    lg.close()  # returns (no wait for a dead process)
    err = capsys.readouterr().err
    assert m.ticks == 15 and lg.writer.dead
    assert err.count("warning: RerunWriter:") == 1 and "the run goes on without it" in err


def test_an_unwritable_output_is_one_clear_error_before_the_run(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(rerun_log.VizError, match="cannot write the Rerun recording"):
        RerunLogger(save=blocker / "x.rrd")
    with pytest.raises(rerun_log.VizError, match="cannot write the MCAP file"):
        McapLogger(blocker / "x.mcap")
