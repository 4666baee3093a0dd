"""The profile: one typed model of everything tunable, validated once at the CLI.

Profiles are YAML files in ``profiles/``. ``load_profile("sim")`` finds ``profiles/sim.yaml``;
a path works too. ``--set a.b=value`` overrides one field (the value is parsed as YAML).
Errors name the field, the value given and what is allowed, as a :class:`ConfigError`.
"""

from __future__ import annotations

import math
import os
import types
import typing
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_serializer,
    field_validator,
    model_validator,
)

from follower.errors import ConfigError, warn
from follower.urls import check_robot_url, redact_url

REPO_ROOT = Path(__file__).resolve().parent.parent
ROBOT_URL_ENV = "FOLLOWER_ROBOT_URL"
PROFILES_DIR = REPO_ROOT / "profiles"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DistanceConfig(_Section):
    desired_m: float = Field(1.0, gt=0.0, le=5.0)
    min_m: float = Field(0.5, gt=0.0, le=5.0)
    max_m: float = Field(2.0, gt=0.0, le=10.0)

    @model_validator(mode="after")
    def _ordered(self) -> DistanceConfig:
        if not self.min_m < self.desired_m < self.max_m:
            raise ValueError(
                f"distances must satisfy min_m < desired_m < max_m, got {self.min_m} < {self.desired_m} < {self.max_m}"
            )
        return self


class LimitsConfig(_Section):
    """Velocity/acceleration limits of the base and head (Pepper's defaults)."""

    max_vx: float = Field(0.5, gt=0.0, le=0.55)
    max_vy: float = Field(0.3, ge=0.0, le=0.55)
    max_vtheta: float = Field(1.0, gt=0.0, le=2.0)
    max_acc: float = Field(0.8, gt=0.0, le=5.0)  # m/s^2
    max_acc_theta: float = Field(2.5, gt=0.0, le=10.0)  # rad/s^2
    head_yaw_min: float = Field(-2.0857, ge=-2.0857, le=0.0)
    head_yaw_max: float = Field(2.0857, ge=0.0, le=2.0857)
    head_pitch_min: float = Field(-0.7068, ge=-0.7068, le=0.0)
    head_pitch_max: float = Field(0.4451, ge=0.0, le=0.4451)
    head_speed: float = Field(2.0, gt=0.0, le=8.0)  # rad/s


class CameraConfig(_Section):
    width: int = Field(320, ge=32, le=1280)
    height: int = Field(240, ge=24, le=960)
    rgb_hfov_deg: float = Field(56.3, gt=10.0, lt=170.0)
    rgb_vfov_deg: float = Field(43.7, gt=10.0, lt=170.0)
    depth_hfov_deg: float = Field(58.0, gt=10.0, lt=170.0)
    depth_vfov_deg: float = Field(45.0, gt=10.0, lt=170.0)
    fps: float = Field(30.0, gt=0.0, le=120.0)
    max_frame_age_s: float = Field(0.3, gt=0.0, le=5.0)


class DepthSensorConfig(_Section):
    """Sensor model of the simulated depth camera (and validity limits of the real one)."""

    min_range_m: float = Field(0.4, ge=0.0, le=2.0)
    max_range_m: float = Field(8.0, gt=0.5, le=20.0)
    noise_std_at_1m: float = Field(0.004, ge=0.0, le=0.2)  # std grows with d^2
    edge_dropout: float = Field(0.5, ge=0.0, le=1.0)  # probability a depth-edge pixel is missing
    enabled: bool = True


class DetectorConfig(_Section):
    kind: Literal["cnn", "onnx", "hog"] = "cnn"
    model: str = "models/detector.onnx"
    format: Literal["auto", "center", "yolo_nas", "yolo_nas_flat", "yolo_nas_raw", "ultralytics", "ultralytics_nms"] = "auto"
    score_threshold: float = Field(0.3, ge=0.0, le=1.0)  # F1-best for models/detector.onnx on its validation split
    nms_iou: float = Field(0.5, gt=0.0, le=1.0)
    input_size: int = Field(320, ge=32, le=2048)
    # kind onnx: where the letterbox puts the image ("bottom_right": a super-gradients model trained with
    # DetectionPaddedRescale), and the pixels left between it and the input (None: 4 for YOLO-NAS, as
    # super-gradients' COCO processing rescales to 636 inside 640; 0 for Ultralytics)
    padding: Literal["center", "bottom_right"] = "center"
    fit_margin: int | None = Field(None, ge=0, le=512)
    threads: int = Field(1, ge=1, le=64)  # onnxruntime intra-op threads (bench/detector.py: 1 vs 2)
    # detection in a worker thread, the tracker predicting between results (follower/perception/async_detector.py)
    async_: bool = Field(False, alias="async")
    # the NAOqi backend refuses a model trained only on the simulator unless this is true
    allow_simulator_model: bool = False

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class TrackerConfig(_Section):
    embedder: Literal["cnn", "cnn+colour", "histogram"] = "cnn"
    colour_weight: float = Field(0.5, ge=0.0, le=1.0)  # cnn+colour: share of the part colour histograms
    reid_model: str = "models/reid.onnx"
    # what the re-id graph expects (follower/perception/reid.py OnnxEmbedder): "follower" for the project's
    # model; "torchreid" for an OSNet-style torchreid export (PIL resize, ImageNet mean/std)
    reid_preprocess: Literal["follower", "torchreid"] = "follower"
    max_age_frames: int = Field(45, ge=1, le=10000)
    n_init: int = Field(3, ge=1, le=100)
    appearance_weight: float = Field(0.9, ge=0.0, le=1.0)  # lambda: 1 = appearance only
    max_appearance_distance: float = Field(0.35, gt=0.0, le=2.0)
    max_iou_distance: float = Field(0.7, gt=0.0, le=1.0)
    ema_alpha: float = Field(0.9, ge=0.0, lt=1.0)
    gallery_size: int = Field(100, ge=1, le=10000)
    reacquire_distance: float = Field(0.25, gt=0.0, le=2.0)  # max gallery distance to re-lock the target
    # identity (tracker.py docstring): where a person can be, margins against look-alikes
    max_human_speed_mps: float = Field(1.5, gt=0.0, le=10.0)  # grows the 3-D gates with time unseen
    xy_gate_m: float = Field(0.4, gt=0.0, le=10.0)  # depth-position gate around a track's prediction
    # ... and along the camera's line of sight, where depth is precise (a box's centre is not): a
    # person 0.3 m nearer the camera than the target, in one box with it, is someone else
    range_gate_m: float = Field(0.2, gt=0.0, le=10.0)
    # how far a person strays from their predicted path in a short gap: 0.5 * a * t^2 (plus a
    # velocity error), not max_human_speed_mps * t (nobody goes from standing to 1.5 m/s at once)
    max_human_accel_mps2: float = Field(3.0, gt=0.0, le=50.0)
    coast_s: float = Field(1.0, ge=0.0, le=10.0)  # longest extrapolation on the odometry-frame velocity
    negative_gallery_size: int = Field(200, ge=1, le=10000)  # features of people seen beside the target
    negative_ratio: float = Field(0.8, gt=0.0, le=1.0)  # re-lock only if d_target <= ratio * d_negative
    candidate_ratio: float = Field(0.8, gt=0.0, le=1.0)  # ... and <= ratio * the second-best candidate's
    reacquire_frames: int = Field(3, ge=1, le=100)  # consecutive frames a re-lock must pass
    # someone first seen later than this after the loss is only noted until the robot has looked
    # around (the search), then the best of everyone noted is chosen or the robot asks for help
    reacquire_continuity_s: float = Field(1.5, ge=0.0, le=60.0)
    look_before_reacquire: bool = True
    # the clothes' dominant colours (follower.perception.clothes) as an identity witness, judged
    # against the target's own view-to-view variation: how many times that variation a candidate
    # must differ by to be told apart (clothes_margin), or to be refused outright (clothes_veto)
    clothes_colour: bool = True
    clothes_margin: float = Field(1.5, gt=0.0, le=100.0)
    clothes_veto: float = Field(4.0, gt=0.0, le=100.0)
    # a look-alike contest's member farther than someone seen, on their bearing, is hidden by them,
    # not parted from them (Contest.hidden_near; measured, not the default: README)
    contest_shadow: bool = False
    # a whole box in the target's look 0.2 m beside it is someone else, a twin (Tracker._twin_beside;
    # measured, not the default: more contests, more asking, README)
    twin_beside: bool = False
    # a second track on the target, where the lost target can be, is a re-acquisition candidate
    # (Tracker._second_at_target; measured, not the default: README)
    second_track_candidates: bool = False
    # while someone once seen clearly apart from the target who would have passed for it (a twin)
    # is out of view, the look around takes nobody after a loss: the one found may be the twin,
    # the robot asks (LossEpisode.twin_out_of_view; generated layout 1014)
    ask_when_twin_seen: bool = True


class PoseConfig(_Section):
    shrink: float = Field(0.8, ge=0.0, lt=1.0)  # fraction trimmed from the box in width and height
    min_valid_pixels: int = Field(5, ge=1, le=100000)
    # RGB->depth pixels; default: calibrated on the simulated robot (`follower calibrate homography`)
    homography: list[list[float]] = Field(
        default_factory=lambda: [[0.947939, -0.000613636, 14.1737], [0.000135871, 0.948753, -4.45971], [1.13638e-06, -3.82384e-06, 1.0]]
    )
    # "nearest_cluster": median of the nearest surface holding >= cluster_min_fraction of the window
    # (a wall seen through a gap cannot pull it); "median": the paper's plain median
    statistic: Literal["nearest_cluster", "median"] = "nearest_cluster"
    cluster_gap_m: float = Field(0.25, gt=0.0, le=5.0)
    cluster_min_fraction: float = Field(0.15, gt=0.0, le=1.0)

    @field_validator("homography")
    @classmethod
    def _h3x3(cls, v: list[list[float]]) -> list[list[float]]:
        if len(v) != 3 or any(len(r) != 3 for r in v):
            raise ValueError("homography must be a 3x3 matrix (three rows of three numbers)")
        if not all(math.isfinite(x) for r in v for x in r):
            raise ValueError("homography entries must be finite numbers")
        return v


class ControllerConfig(_Section):
    kind: Literal["ppo", "proportional"] = "ppo"
    policy: str = "models/policy.onnx"
    # proportional baseline gains
    k_distance: float = Field(1.2, ge=0.0, le=20.0)
    k_bearing: float = Field(1.8, ge=0.0, le=20.0)
    k_head: float = Field(0.6, ge=0.0, le=5.0)
    # below 1: the head's command keeps the target within this fraction of the half image width
    # of the centre, whatever the controller asks; 1 = off (the controller's head command)
    keep_in_view: float = Field(1.0, ge=0.0, le=1.0)
    # where the straight line to the person crosses an obstacle, steer for their trail (FollowTrail)
    follow_trail: bool = True
    # where no trail point is in reach, or only one of the person's walk back past the base, head
    # for the newest point on from the base, grazing walls by 5 cm (measured, not the default: led
    # on where it had waited, the base meets walkers in the lasers' blind gaps; README)
    trail_graze: bool = False


class RecoveryConfig(_Section):
    lost_timeout_s: float = Field(3.0, ge=0.0, le=120.0)
    search_speed: float = Field(0.6, gt=0.0, le=2.0)  # rad/s base rotation during the search
    search_timeout_s: float = Field(15.0, gt=0.0, le=600.0)
    head_first: bool = True
    # while the target is briefly lost, drive to where it was last seen (GoToLastSeen) rather than wait
    go_to_last_seen: bool = True
    give_way: bool = True  # target not seen: back away from whoever walked up against the base (GiveWay)
    drive_to_last_seen: bool = False  # the search's first step: drive to desired_m short of the last sighting
    speech_text: str = "I lost you. Please stand in front of me and touch my head."
    head_touch_timeout_s: float = Field(30.0, gt=0.0, le=3600.0)
    # target lost among look-alikes the tracker cannot tell apart: hold this long, then ask (no search)
    ambiguity_timeout_s: float = Field(2.0, ge=0.0, le=120.0)
    # GoToLastSeen's gaze: 1 m beyond the last sighting along the trail's heading, or where the
    # person walked on to since at their own velocity (measured, not the default: README)
    look_ahead: Literal["heading", "velocity"] = "heading"
    # a search taken away by a hold goes on where it was in the same loss, not from the start
    # (RotateSearch; measured, not the default: it asks for help more and the answers take strangers; README)
    resume_search: bool = False
    # at the head touch, whoever the camera saw walk up and stop, hidden at the touch by someone in
    # front, is waited for (1 s) before anyone else in view is taken (WaitForHeadTouch; measured,
    # not the default: README)
    wait_for_hidden_helper: bool = False


class SafetyConfig(_Section):
    enabled: bool = True
    slow_zone_m: float = Field(0.8, ge=0.0, le=5.0)  # speed cap applies closer than this to anyone
    slow_speed: float = Field(0.15, ge=0.0, le=1.0)
    max_perception_age_s: float = Field(0.3, gt=0.0, le=5.0)
    watchdog_s: float = Field(0.5, gt=0.0, le=10.0)
    # walls and furniture (the base's lasers, sonars, bumpers): the base keeps this gap, braking
    # at limits.max_acc after a reaction time of obstacle_latency_s (scan age plus one tick)
    obstacle_clearance_m: float = Field(0.15, ge=0.0, le=1.0)
    obstacle_latency_s: float = Field(0.15, ge=0.0, le=1.0)
    # a laser echo beside one that just moved is that walker's (EchoSorter; measured, not the default: README)
    walker_echoes: bool = False
    # a walker who went where no range sensor looks may be anywhere there they could have walked to
    # (UnseenWalkers; measured, not the default: README)
    unseen_walkers: bool = False
    # a wall a laser saw run into unseen floor is taken to run on this far (FreeSpace; 0: off)
    wall_continuation_m: float = Field(1.0, ge=0.0, le=3.0)


class SimConfig(_Section):
    scenario: str = "1"
    gui: bool = False
    render_depth: bool = True
    # frame rate of the simulated 3-D sensor (rendered at most once per control tick); below the
    # control rate the pose reads the latest depth frame, as on a robot whose sensors run apart
    depth_fps: float = Field(15.0, gt=0.0, le=100.0)
    # render: a TinyRenderer pass from the 3-D sensor's pose; reproject: the top camera's
    # z-buffer moved into that pose (half the rendering cost; holes beside silhouettes)
    depth_source: Literal["render", "reproject"] = "render"
    distractors: int = Field(0, ge=0, le=20)
    speech_tts: bool = False  # speak aloud through espeak-ng if present
    touch_responder: bool = True  # a scripted person reacts to the robot's request for help


class RobotConfig(_Section):
    """The robot's URL is checked here (so ``check-profile`` and ``run`` agree) and any
    ``user:password@`` in it is left out whenever the profile is dumped (shown or stored)."""

    backend: Literal["sim", "naoqi"] = "sim"
    url: str = "tcp://127.0.0.1:9559"
    credentials_file: str | None = None

    @field_validator("url")
    @classmethod
    def _url(cls, v: str) -> str:
        return check_robot_url(v)

    @field_serializer("url")
    def _url_shown(self, v: str) -> str:
        return redact_url(v)


class Profile(_Section):
    """A whole profile. Each section is documented in ``profiles/sim.yaml``."""

    name: str = "sim"
    control_rate_hz: float = Field(15.0, ge=1.0, le=100.0)
    perception: Literal["oracle", "camera"] = "camera"
    robot: RobotConfig = RobotConfig()
    distances: DistanceConfig = DistanceConfig()
    limits: LimitsConfig = LimitsConfig()
    camera: CameraConfig = CameraConfig()
    depth: DepthSensorConfig = DepthSensorConfig()
    detector: DetectorConfig = DetectorConfig()
    tracker: TrackerConfig = TrackerConfig()
    pose: PoseConfig = PoseConfig()
    controller: ControllerConfig = ControllerConfig()
    recovery: RecoveryConfig = RecoveryConfig()
    safety: SafetyConfig = SafetyConfig()
    sim: SimConfig = SimConfig()

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate_hz

    def resolve(self, path: str) -> Path:
        """A path in the profile, relative to the repository root unless absolute."""
        p = Path(path).expanduser()
        return p if p.is_absolute() else REPO_ROOT / p


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    cur = data
    for part in parts[:-1]:
        nxt = cur.get(part)
        if nxt is None:
            nxt = cur[part] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {key}: '{part}' is not a section")
        cur = nxt
    cur[parts[-1]] = value


def _parse_overrides_raw(items: list[str] | None) -> list[tuple[str, str, Any]]:
    out = []
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value, got '{item}'")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"--set expects key=value, got '{item}'")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
        out.append((key, raw, value))
    return out


def parse_overrides(items: list[str] | None) -> list[tuple[str, Any]]:
    """``--set`` items as (dotted key, value parsed as YAML, then coerced to a text field's type)."""
    return [(key, _coerce_override(key, raw, value)) for key, raw, value in _parse_overrides_raw(items)]


def find_profile(name_or_path: str) -> Path:
    p = Path(name_or_path).expanduser()
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise ConfigError(f"profile file not found: {p}")
        return p
    cand = PROFILES_DIR / f"{name_or_path}.yaml"
    if cand.exists():
        return cand
    known = ", ".join(sorted(f.stem for f in PROFILES_DIR.glob("*.yaml")))
    raise ConfigError(f"unknown profile '{name_or_path}' (known: {known}; or give a path to a .yaml file)")


def format_validation_error(err: ValidationError, source: str, what: str = "profile", fields_hint: str = "see profiles/sim.yaml for all fields") -> str:
    """One line: each failing field, the value given and what is allowed."""
    lines = []
    for e in err.errors():
        loc = ".".join(
            (x if isinstance(x, str) and x.isprintable() and x.strip() == x and x else repr(x)) if not isinstance(x, int) else f"[{x}]"
            for x in e["loc"]
        ).replace(".[", "[")
        loc = loc or "(top level)"
        given = e.get("input")
        given_s = redact_url(repr(given)) if not isinstance(given, dict) else "a mapping"  # no secrets in errors
        if len(given_s) > 60:
            given_s = given_s[:57] + "..."
        msg = e["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if e["type"] == "extra_forbidden":
            msg = f"unknown field (check the spelling; {fields_hint})"
        lines.append(f"{loc}: {msg} (given {given_s})")
    return (f"invalid {what} {source}: " + "; ".join(lines)).replace("\r", "\\r").replace("\n", "\\n")


_format_validation_error = format_validation_error


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, but a key given twice in one mapping is an error (not "last wins")."""

    def construct_mapping(self, node, deep=False):  # type: ignore[override]
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                try:
                    key = self.construct_object(key_node, deep=True)
                    hash(key)
                except Exception:  # unhashable keys: the base class reports them
                    continue
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r} (first at line {seen[key] + 1}; a key may appear once)", key_node.start_mark
                    )
                seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)


def load_yaml(text: str, source: Any, what: str = "profile") -> Any:
    """Parse YAML (duplicate keys refused); any failure is a one-line ``ConfigError``."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = str(getattr(e, "problem", None) or e)
        raise ConfigError(f"{what} {source} is not valid YAML{where}: {' '.join(problem.split())}") from None
    except RecursionError:
        raise ConfigError(f"{what} {source} is not valid YAML: nested too deeply") from None


def profile_from_dict(data: Any, source: str = "<dict>") -> Profile:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"invalid profile {source}: the top level must be a mapping of sections, got {type(data).__name__}")
    try:
        return Profile.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation_error(err, source)) from None


def _field_annotation(model: type[BaseModel], parts: list[str]) -> Any:
    """The annotation of the profile field at ``parts`` (None when there is no such field)."""
    ann: Any = model
    for part in parts:
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return None
        f = ann.model_fields.get(part)
        if f is None:
            return None
        ann = f.annotation
    return ann


def _wants_text(ann: Any) -> bool:
    """A ``str`` field (or ``str | None``): an override's value is taken as the text given."""
    if ann is str:
        return True
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        return args == [str]
    return False


def _coerce_override(key: str, raw: str, value: Any) -> Any:
    """``--set sim.scenario=2`` means the text "2": coerce scalars to the field's own type."""
    if isinstance(value, (bool, int, float)) and _wants_text(_field_annotation(Profile, key.split("."))):
        return raw.strip()
    return value


def _warn_homography(profile: Profile, source: str) -> None:
    """A homography that sends the whole RGB image outside the depth image fails every tick: say so."""
    H = np.asarray(profile.pose.homography, dtype=np.float64)
    w, h = profile.camera.width, profile.camera.height
    xs, ys = np.meshgrid(np.linspace(0, w, 9), np.linspace(0, h, 9))
    pts = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    q = H @ pts
    with np.errstate(all="ignore"):
        u, v = q[0] / q[2], q[1] / q[2]
    inside = (q[2] > 1e-12) & np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    if not inside.any():
        warn(
            f"profile {source}: pose.homography maps every pixel of the {w}x{h} RGB image outside the depth image, "
            "so no distance can be measured (the robot will not follow); calibrate it with `follower calibrate homography`"
        )


def load_profile(name_or_path: str, overrides: list[str] | None = None) -> Profile:
    """Load, override and validate a profile; every failure is a one-line ``ConfigError``."""
    path = find_profile(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read profile {path}: {e}") from None
    data = load_yaml(text, path, "profile")
    if data is None:
        warn(f"profile {path} is empty: every field takes its default (robot.backend: sim)")
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"invalid profile {path}: the top level must be a mapping of sections, got {type(data).__name__}")
    env_url = os.environ.get(ROBOT_URL_ENV)
    if env_url:  # the environment beats the file, --set beats both
        _set_dotted(data, "robot.url", env_url)
    for key, raw, value in _parse_overrides_raw(overrides):
        _set_dotted(data, key, _coerce_override(key, raw, value))
    profile = profile_from_dict(data, str(path))
    _warn_homography(profile, str(path))
    return profile
