"""The tree's data flow on the real simulator: what each leaf writes, when it runs, and a view
(live, recorded, replayed) that shows this tick's statuses only."""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np
import py_trees
import pytest
from py_trees.common import Status
from rich.console import Console

from follower.app import FollowerApp
from follower.behaviors import keys
from follower.behaviors.search import SearchLimits, SearchPlanner, Sighting
from follower.config import load_profile
from follower.control.base import Controller
from follower.control.proportional import ProportionalController
from follower.record import Recorder, load_recording
from follower.tree import build_tree, leaves
from follower.types import RobotState
from follower.view import LiveView, render_text, snapshot

CORRIDOR = {
    "name": "straight",
    "corridors": [{"path": [[-2, 0], [12, 0]], "width": 3.0}],
    "robot": {"x": 0, "y": 0, "theta": 0},
    "target": {"behaviour": "static", "start": [1.4, 0.0], "yaw": math.pi},
}
ORACLE = ["perception=oracle", "controller.kind=proportional", "sim.touch_responder=false"]


def make_app(overrides=(), scenario=CORRIDOR) -> FollowerApp:
    app = FollowerApp(load_profile("sim", [*ORACLE, *overrides]), scenario=scenario, seed=0)
    app.setup()
    return app


def ran(app) -> dict[str, Status]:
    return {n: s for n, s in app.leaf_statuses().items() if s != Status.INVALID}


def step(app, seconds, each=None) -> list[dict[str, Status]]:
    out = []
    for _ in range(round(seconds * app.profile.control_rate_hz)):
        app.tick()
        for cb in app.on_tick:  # what app.run does after each tick: views, recorder
            cb(app)
        out.append(ran(app))
        if each is not None:
            each(app)
        app.robot.advance(app.profile.dt)
    return out


class UpdateLog:
    """Which leaves' update() really ran, per tick: the truth the view is checked against."""

    def __init__(self, app) -> None:
        self.ticks: list[set[str]] = []
        self.current: set[str] = set()
        for leaf in leaves(app.tree):
            orig = leaf.update

            def update(_orig=orig, _name=leaf.name):
                self.current.add(_name)
                return _orig()

            leaf.update = update

    def __call__(self, app) -> None:  # on_tick, after the tick
        self.ticks.append(self.current)
        self.current = set()


def test_view_after_seen_lost_seen_shows_only_this_ticks_statuses(tmp_path):
    """Seen, lost for 1 s (HoldOn looks where it was), seen again: from then on HoldOn and its leaf
    show no status and no feedback, in the live snapshot, the recording and the replayed panel.
    The hold that stands still (no GoToLastSeen) ends each tick in SUCCESS, the status py_trees
    keeps on a leaf not ticked again: the case the view must not copy."""
    app = make_app(["recovery.go_to_last_seen=false"])
    try:
        world, tid = app.world, app.world.target_id
        rec = Recorder(tmp_path / "rec", app.profile).attach(app)
        truth = UpdateLog(app)
        live = LiveView(Console(file=io.StringIO(), width=100), refresh_hz=1e6, keep_text=True)
        snaps: list[dict] = []
        app.on_tick += [truth, live, lambda a: snaps.append(dict(snapshot(a)))]
        with live:
            step(app, 1.0)
            world.remove_person(tid)
            held = step(app, 1.0)  # < lost_timeout_s (3 s)
            world.set_present(tid, True)
            back = step(app, 1.0)
        rec.close()
        assert held[-1].get("LookWhereLastSeen") == Status.SUCCESS and "PolicyStep" not in held[-1]
        assert back[-1].get("PolicyStep") == Status.SUCCESS
        n_hold = len(held)
        lost_ticks = range(15, 15 + n_hold)
        resumed = [i for i in range(15 + n_hold, len(snaps)) if "PolicyStep" in truth.ticks[i]]
        assert len(resumed) >= 10
        # every tick: a leaf has a status exactly when its update() ran, feedback only then
        for i, s in enumerate(snaps):
            for leaf in leaves(app.tree):
                assert (s["status"][leaf.name] != "INVALID") == (leaf.name in truth.ticks[i]), (i, leaf.name)
                assert (leaf.name in s["feedback"]) <= (leaf.name in truth.ticks[i]), (i, leaf.name)
        for i in resumed:
            s = snaps[i]
            assert s["status"]["HoldOn"] != "SUCCESS" and s["status"]["LookWhereLastSeen"] == "INVALID"
            assert "LookWhereLastSeen" not in s["feedback"] and "HoldOn" not in s["visited"]
            assert s["distance_m"] is not None
        py_trees_stale = next(n for n in app.tree.root.iterate() if n.name == "LookWhereLastSeen").status
        assert py_trees_stale == Status.SUCCESS  # what the old view copied: py_trees keeps it
        # while lost: no frozen distance, pose, observation or action
        for i in lost_ticks:
            s = snaps[i]
            assert s["pose"] is None and s["distance_m"] is None and s["obs"] is None and s["action"] is None, i
        # the recording holds the same truthful ticks, and the replayed panel draws them
        r = load_recording(tmp_path / "rec")
        assert [s["status"] for s in r.ticks] == [s["status"] for s in snaps]
        tree = build_tree(r.profile)
        last = r.ticks[resumed[-1]]
        text = render_text(last, tree, width=100)
        assert text == live.texts[last["i"]]
        hold_line = next(line for line in text.splitlines() if "LookWhereLastSeen" in line)
        assert "✓" not in hold_line and "base stopped" not in hold_line
        assert "PolicyStep [✓]" in text
        held_text = render_text(r.ticks[lost_ticks[-1]], tree, width=100)
        assert "LookWhereLastSeen [✓]" in held_text and "PolicyStep [✓]" not in held_text
    finally:
        app.shutdown()


def test_each_app_starts_from_a_clean_blackboard():
    first = make_app(["recovery.lost_timeout_s=0.3"])
    try:
        world = first.world
        step(first, 0.5)
        world.remove_person(world.target_id)
        step(first, 1.0)  # searched: search_phase and sighting written
        assert first.blackboard(keys.SEARCH_PHASE) is not None and first.blackboard(keys.SIGHTING) is not None
    finally:
        first.shutdown()
    stored = py_trees.blackboard.Blackboard.storage
    assert any(k.startswith(keys.NAMESPACE + "/") for k in stored)
    second = FollowerApp(load_profile("sim", ORACLE), scenario=CORRIDOR, seed=0)
    assert not [k for k in stored if k.startswith(keys.NAMESPACE + "/")]
    try:
        second.setup()
        second.tick()
        assert second.blackboard(keys.SEARCH_PHASE) is None  # nothing of the first app's search
        assert second.blackboard(keys.TICK) == 0
        assert second.blackboard(keys.TARGET_ID) == second.world.target_id
    finally:
        second.shutdown()


class CountingController(Controller):
    name = "counting"

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1
        self.inner.reset()

    def act(self, obs):
        return self.inner.act(obs)


def test_controller_is_reset_when_following_starts_not_every_tick():
    app = make_app()
    try:
        inner = app.components.controller
        assert isinstance(inner, ProportionalController)
        counting = app.components.controller = CountingController(inner)
        world, tid = app.world, app.world.target_id
        follow = step(app, 1.0)
        assert sum(r.get("PolicyStep") == Status.SUCCESS for r in follow) == 15
        assert counting.resets == 1
        world.remove_person(tid)
        assert all("PolicyStep" not in r for r in step(app, 0.5))
        world.set_present(tid, True)
        follow = step(app, 1.0)
        assert sum(r.get("PolicyStep") == Status.SUCCESS for r in follow) >= 12
        assert counting.resets == 2
    finally:
        app.shutdown()


class LooksAway(Controller):
    """Base still, the head turned a further 0.15 rad left on every step, whatever it sees."""

    name = "looks-away"

    def act(self, obs):
        return np.array([0.0, 0.0, 0.0, float(obs[6]) + 0.15, float(obs[7])])


@pytest.mark.parametrize("frac", [0.5, 0.8])
def test_the_head_keeps_the_person_in_view_whatever_the_controller_asks(frac):
    """A controller that turns the head away from a person standing 1.4 m ahead: the person stays
    within ``controller.keep_in_view`` of the half image width of the centre (rule keep_in_view,
    named), and the person is followed on every tick. 1000: the policy held the head 0.5 rad off a
    person walking back toward the base, who left the image at 1 m and was lost."""
    app = make_app([f"controller.keep_in_view={frac}"])
    try:
        app.components.controller = LooksAway()
        ran, cxs, rules = [], [], set()
        for _ in range(int(3.0 * app.profile.control_rate_hz)):
            app.tick()
            ran.append(app.leaf_statuses().get("PolicyStep"))
            obs = app.blackboard(keys.OBSERVATION)
            cxs.append(float(obs[0]))
            rules |= set(app.blackboard(keys.SAFETY_RULES) or ())
            app.robot.advance(app.profile.dt)
        assert all(s == Status.SUCCESS for s in ran)
        assert "keep_in_view" in rules
        assert max(abs(c) for c in cxs) <= frac + 0.08  # a tick's lag of head motion on top
        assert max(abs(c) for c in cxs[-15:]) >= frac - 0.1  # it did push the person to the limit
    finally:
        app.shutdown()


def test_track_places_the_others_and_note_sighting_runs_as_a_leaf():
    scenario = {**CORRIDOR, "people": [{"behaviour": "static", "start": [2.0, 0.7], "yaw": math.pi}]}
    app = make_app(scenario=scenario)
    try:
        world = app.world
        r = step(app, 0.4)
        assert r[-1].get("NoteSighting") == Status.SUCCESS and r[-1].get("PolicyStep") == Status.SUCCESS
        tracks = app.blackboard(keys.TRACKS)
        assert len(tracks) == 2 and all(tr.xy is not None for tr in tracks)
        other = next(p for p in world.people if p.person_id != world.target_id)
        x, y, _ = world.robot_pose()
        true = np.array(other.xy) - np.array([x, y])
        (ox, oy), = app.blackboard(keys.OTHERS)  # base frame; the robot has barely turned
        np.testing.assert_allclose([ox, oy], true, atol=0.25)
        s0 = app.blackboard(keys.SIGHTING)
        world.remove_person(world.target_id)
        r = step(app, 0.5)
        assert all("NoteSighting" not in x for x in r)
        assert app.blackboard(keys.SIGHTING) == s0  # nothing notes a sighting while NoteSighting is not ticked
    finally:
        app.shutdown()


def _standing_target_app() -> FollowerApp:
    """The corridor with its target standing 1.8 m ahead, facing the robot; set up."""
    scenario = {**CORRIDOR, "target": {"behaviour": "static", "start": [1.8, 0.3], "yaw": math.pi}}
    prof = load_profile("sim", ["controller.kind=proportional", "sim.touch_responder=false"])
    app = FollowerApp(prof, scenario=scenario, seed=0)
    app.setup()
    return app


def test_camera_perception_gives_each_detection_its_odometry_position():
    app = _standing_target_app()
    try:
        step(app, 0.2)
        dets = app.blackboard(keys.DETECTIONS)
        assert dets, "the detector found nobody: the test tests nothing"
        person = np.array(app.world.person(app.world.target_id).xy)
        placed = [d for d in dets if d.xy is not None]
        assert placed
        assert min(np.linalg.norm(np.array(d.xy) - person) for d in placed) < 0.35  # front surface vs centre
    finally:
        app.shutdown()


def test_someone_just_stepped_into_view_counts_for_the_safety_layer_at_once():
    """The first frame a person is seen they are only a detection (a tentative track), yet the
    safety layer gets their place: a crosser stepping in front of the base must not wait for
    the tracker to confirm them."""
    app = _standing_target_app()
    try:
        step(app, 0.5)
        assert app.blackboard(keys.TARGET) is not None and app.blackboard(keys.OTHERS) == []
        pid = app.world.spawn_person(1.3, -0.5, math.pi, 1.75)
        step(app, 2 / app.profile.control_rate_hz)  # the first frame rendered after the spawn, and one more
        new = np.array(app.world.person(pid).xy)
        tracked = [tr for tr in app.blackboard(keys.TRACKS) if tr.track_id != app.blackboard(keys.TARGET_ID)]
        assert tracked == []  # not a confirmed track yet
        x, y, _ = app.world.robot_pose()
        others = app.blackboard(keys.OTHERS)
        assert others and min(np.hypot(ox - (new[0] - x), oy - (new[1] - y)) for ox, oy in others) < 0.35
    finally:
        app.shutdown()


@dataclass(frozen=True)
class Ambiguity:
    candidates: int
    since_t: float
    reason: str


class AmbiguousTracker:
    """The tracker protocol over the oracle, reporting an ambiguity while ``since`` is set and the
    target is lost (what the real tracker does when 2+ look-alikes match the lost target)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.since: float | None = None
        self.asked = False

    @property
    def target_id(self):
        return self.inner.target_id

    def update(self, detections, image, t, ego=None):
        return self.inner.update(detections, image, t, ego)

    def target(self):
        return self.inner.target()

    def lock(self, track_id):
        self.inner.lock(track_id)

    def lock_most_central(self):
        return self.inner.lock_most_central()

    def release(self):
        self.inner.release()

    def target_lost_for(self, t):
        return self.inner.target_lost_for(t)

    def target_last_seen(self):
        return self.inner.target_last_seen()

    def ambiguity(self):
        if self.since is None or self.inner.target() is not None:
            return None
        return Ambiguity(2, self.since, "2 candidates, cannot tell")

    def looked_around(self):
        self.inner.looked_around()

    def asked_for_help(self):
        self.asked = True
        self.inner.asked_for_help()

    def chosen_candidate(self):
        return self.inner.chosen_candidate()

    def poorly_seen(self):
        return self.inner.poorly_seen()


@pytest.mark.parametrize("ambiguous", [True, False])
def test_ambiguity_holds_then_asks_without_searching(ambiguous):
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.ambiguity_timeout_s=1.5", "recovery.search_timeout_s=10"])
    try:
        tracker = app.components.tracker = AmbiguousTracker(app.components.tracker)
        world = app.world
        step(app, 0.6)
        world.remove_person(world.target_id)
        if ambiguous:
            tracker.since = app.robot.now()
        feedback: list[dict] = []
        cmds: list = []
        r = step(app, 2.5, each=lambda a: (feedback.append(snapshot(a)["feedback"]), cmds.append(a.blackboard(keys.COMMAND))))
        hold = [k for k, x in enumerate(r) if x.get("LookWhereLastSeen") == Status.SUCCESS]
        if not ambiguous:  # the plain loss: hold 0.5 s, then search
            assert any(x.get("RotateSearch") == Status.RUNNING for x in r)
            assert all("Speak" not in x for x in r)
            return
        assert all("RotateSearch" not in x for x in r)  # the search is skipped
        assert len(hold) >= 15  # held well past lost_timeout_s while ambiguous
        assert all(not cmds[k].moving for k in hold)  # base stopped while holding
        assert feedback[hold[-1]]["LookWhereLastSeen"].startswith("2 candidates, cannot tell: holding")
        spoke = [k for k, x in enumerate(r) if x.get("Speak") == Status.SUCCESS]
        assert len(spoke) == 1 and spoke[0] > hold[-1]
        assert "2 candidates, cannot tell: asking" in feedback[spoke[0]]["Speak"]
        assert r[-1].get("WaitForHeadTouch") == Status.RUNNING
        assert world.spoken == [app.profile.recovery.speech_text]
        assert tracker.asked  # Speak told the tracker, which keeps the people apart till the touch
    finally:
        app.shutdown()


def test_search_planner_alone():
    lim = SearchLimits(speed=0.6, timeout_s=3.0, head_first=True, drive_to_last_seen=False, desired_m=1.0,
                       max_vx=0.5, head_yaw_min=-2.0, head_yaw_max=2.0)
    plan = SearchPlanner(lim)
    st = RobotState(t=0.0, theta=0.5)
    plan.start(st, Sighting(t=0.0, bearing=0.9, rate=0.3, offset=0.2), now=0.0)
    first = plan.step(st, 0.1)
    assert first.phase == "look" and first.command.head_yaw > 0.3 and plan.direction == 1.0  # left, where it went
    dwell = plan.step(st, 0.2, people=[-0.4])
    assert dwell.phase == "dwell" and dwell.command.head_yaw == pytest.approx(-0.9)  # a newcomer, centred
    assert plan.step(st, 0.3, people=[-0.4]).phase == "dwell"  # the same one, not re-counted
    assert plan.step(st, 1.3, people=[-0.4]).phase == "look"  # dwell over, back to the plan
    failed = plan.step(st, 3.2)
    assert failed.outcome == "failed" and not failed.command.moving


def test_search_planner_takes_a_closer_look_then_goes_on():
    """study(): turn to someone seen only cut by the border, follow their box as it comes whole into
    view, hold it STUDY_S once centred, then resume the plan."""
    lim = SearchLimits(speed=0.6, timeout_s=30.0, head_first=True, drive_to_last_seen=False, desired_m=1.0,
                       max_vx=0.5, head_yaw_min=-2.0, head_yaw_max=2.0)
    plan = SearchPlanner(lim)
    plan.start(RobotState(t=0.0), Sighting(t=0.0, bearing=0.9, rate=0.0, offset=0.2), now=0.0)
    plan.step(RobotState(t=0.0), 0.1)
    plan.study(1.2, now=0.2)
    st = RobotState(t=0.2, head_yaw=0.3)
    s = plan.step(st, 0.2)
    assert s.phase == "study" and s.command.head_yaw == pytest.approx(1.2) and "closer look" in s.text
    # the person's box is seen at 1.0 rad (the cut view's position was off): the head follows the box
    s = plan.step(RobotState(t=0.4, head_yaw=0.8), 0.4, people=[1.0])
    assert s.phase == "study" and s.command.head_yaw == pytest.approx(1.0)
    centred = RobotState(t=0.5, head_yaw=1.0)
    assert plan.step(centred, 0.5, people=[1.0]).phase == "study"  # centred from now on
    assert plan.step(centred, 1.4, people=[1.0]).phase == "study"  # not yet STUDY_S
    s = plan.step(centred, 1.6, people=[1.0])
    assert s.phase != "study"  # held long enough: the plan goes on
    # never while turning to the person chosen
    plan.look_at(0.5)
    plan.study(1.2, now=2.0)
    assert plan.step(centred, 2.0).phase == "hold"
