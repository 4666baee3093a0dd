"""The ``follower`` command. Loads and validates a profile, builds the app, nothing else."""

from __future__ import annotations

import json
import os
import signal
import sys

# What the process is doing, for the one line an interrupt prints ("... while <phase>").
_PHASE = ["loading Python modules"]


def _early_interrupt(signum, frame):  # noqa: ARG001 - signal handler signature
    """Ctrl-C / SIGTERM while the modules load: one line and 130 / 143, never a traceback."""
    try:
        name = signal.Signals(signum).name
    except ValueError:
        name = f"signal {signum}"
    os.write(2, f"interrupted ({name}) while {_PHASE[0]}: nothing was started\n".encode())
    os._exit(128 + signum)


if __name__ == "__main__" or os.path.basename(sys.argv[0] if sys.argv else "") in ("follower", "cli.py"):
    # the `follower` command (not an import by a test or a tool): no traceback while importing
    signal.signal(signal.SIGINT, _early_interrupt)
    signal.signal(signal.SIGTERM, _early_interrupt)

import logging  # noqa: E402
import math  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Annotated, NoReturn, Optional  # noqa: E402

import typer  # noqa: E402
import yaml  # noqa: E402
from rich.console import Console  # noqa: E402

from follower.config import Profile, load_profile  # noqa: E402
from follower.errors import ConfigError, FollowerError, Interrupted, one_line  # noqa: E402

# Each command imports its own modules inside its function ("# lazy: per command"): `follower --help`
# and `check-profile` start without the whole stack, and `follower run` never loads the training
# modules (torch, gymnasium at their top level).

app = typer.Typer(
    help="Make a Pepper-type robot follow a person: simulate it, train its models, evaluate it, run it.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
train_app = typer.Typer(help="Produce the learned artifacts (deterministic from a seed).", no_args_is_help=True)
eval_app = typer.Typer(help="Run the paper's experiments (and more) and write metrics.json + plots.", no_args_is_help=True)
calibrate_app = typer.Typer(help="Calibrate the robot's sensors.", no_args_is_help=True)
sim_app = typer.Typer(help="Simulator tools.", no_args_is_help=True)
app.add_typer(train_app, name="train")
app.add_typer(eval_app, name="eval")
app.add_typer(calibrate_app, name="calibrate")
app.add_typer(sim_app, name="sim")
models_app = typer.Typer(help="Bring in real-image models (needs the optional extras).", no_args_is_help=True)
app.add_typer(models_app, name="models")

def print_error(message: object) -> None:
    """``error: message`` on one line of stderr: never wrapped (rich wraps at 80 columns off a terminal)."""
    try:
        sys.stderr.write(f"error: {one_line(message)}\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass

ProfileOpt = Annotated[str, typer.Option("--profile", "-p", help="Profile name in profiles/ (sim, pepper) or a path to a YAML file.")]
SetOpt = Annotated[
    Optional[list[str]], typer.Option("--set", help="Override a profile field, e.g. --set recovery.lost_timeout_s=5 (repeatable).")
]
def _seed(value: int) -> int:
    if not 0 <= value <= 2**32 - 1:
        raise typer.BadParameter(f"must be an integer from 0 to 4294967295 (numpy's seed range), got {value}")
    return value


SeedOpt = Annotated[int, typer.Option("--seed", help="Random seed (same seed, same run), 0 to 4294967295.", callback=_seed)]


def _duration(value: Optional[float]) -> Optional[float]:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise typer.BadParameter(f"must be a number of seconds > 0, got {value}")
    return value


def _profile(profile: str, overrides: list[str] | None) -> Profile:
    return load_profile(profile, overrides)


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


@app.command()
def run(
    profile: ProfileOpt = "sim",
    duration: Annotated[
        Optional[float],
        typer.Option(help="Stop after this many seconds of robot time (default: when the scenario's walk ends; Ctrl-C any time).", callback=_duration),
    ] = None,
    scenario: Annotated[Optional[str], typer.Option(help="Simulated scenario: 1, 2, 3 or a path to a scenario YAML.")] = None,
    seed: SeedOpt = 0,
    fast: Annotated[bool, typer.Option("--fast", help="Simulation only: run as fast as possible instead of real time.")] = False,
    live: Annotated[bool, typer.Option("--live/--no-live", help="Live tree panel, or one summary line per second.")] = True,
    gui: Annotated[bool, typer.Option("--gui", help="Simulation only: open pybullet's 3-D window.")] = False,
    controller: Annotated[Optional[str], typer.Option(help="Override controller.kind: ppo or proportional.")] = None,
    metrics_out: Annotated[Optional[Path], typer.Option("--metrics-out", help="Write the run's metrics as JSON here.")] = None,
    record: Annotated[Optional[Path], typer.Option("--record", help="Flight recorder: write every tick (statuses, tracks, pose, command...) to this directory.")] = None,
    record_frames: Annotated[int, typer.Option("--record-frames", help="With --record: also save a downscaled camera frame every N ticks (0 = none).")] = 0,
    rerun: Annotated[bool, typer.Option("--rerun", help="Show the run live in a Rerun viewer (spawned; needs the viz extra).")] = False,
    rerun_save: Annotated[Optional[Path], typer.Option("--rerun-save", help="Write a Rerun recording of the run to this .rrd (no viewer needed).")] = None,
    record_mcap: Annotated[Optional[Path], typer.Option("--record-mcap", help="Write the run as MCAP (Foxglove's schemas) to this .mcap.")] = None,
    set_: SetOpt = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log at INFO level.")] = False,
) -> None:
    """Follow a person: in simulation (--profile sim) or on a real Pepper (--profile pepper)."""
    _PHASE[0] = "loading the run's modules"
    from follower import jsonsafe

    metrics = None  # the run's figures (RunMetrics), once the profile is loaded

    def write(ended: str, **extra: object) -> dict:
        """The figures measured so far, with how the run ended (every exit path Python sees;
        stopped before the profile was loaded, only how it ended)."""
        if metrics is None:
            result: dict = {"ended": ended, **extra}
        else:
            metrics.extra.setdefault("ended", ended)
            for k, v in extra.items():
                metrics.extra.setdefault(k, v)
            result = metrics.as_dict()
        if metrics_out is not None:
            try:
                jsonsafe.write(result, metrics_out)
            except OSError as e:
                print_error(f"cannot write --metrics-out {metrics_out}: {e.strerror or e}")
        return result

    try:
        from follower.app import FollowerApp, RunMetrics  # lazy: per command
        from follower.view import LiveView, LogView  # lazy: per command

        _setup_logging(verbose)
        _PHASE[0] = "loading the profile"
        prof = _profile(profile, set_)
        if controller is not None and controller not in ("ppo", "proportional"):
            raise FollowerError(f"--controller must be ppo or proportional, got '{controller}'")
        metrics = RunMetrics(prof.distances.min_m, prof.distances.max_m, prof.distances.desired_m)
        sim = prof.robot.backend == "sim"
        _PHASE[0] = "starting the simulator" if sim else "connecting to the robot"
        fapp = FollowerApp(prof, scenario=scenario, seed=seed, gui=gui, controller=controller)
        _PHASE[0] = "setting up the simulator and the models" if sim else "connecting to the robot and loading the models"
        fapp.setup()
        rec = None
        if record is not None:
            from follower.record import Recorder  # lazy: per command

            _PHASE[0] = "opening the recording"
            try:
                rec = Recorder(record, prof, frames_every=record_frames, scenario=scenario, seed=seed).attach(fapp)
            except BaseException:
                fapp.shutdown()
                raise
        viz: list = []
        if rerun or rerun_save is not None or record_mcap is not None:
            from follower.viz.hooks import attach_loggers  # lazy: per command

            _PHASE[0] = "opening the Rerun / MCAP outputs"
            try:
                viz = attach_loggers(fapp, rerun=rerun, rerun_save=rerun_save, record_mcap=record_mcap)
            except BaseException:
                fapp.shutdown()
                raise
    except KeyboardInterrupt:
        sig = _SIGNAL[0] or signal.SIGINT
        what = f"stopped by {signal.Signals(sig).name} while {_PHASE[0]}: the run did not start (base stopped)"
        write("signal", signal=signal.Signals(sig).name, error=what)
        raise Interrupted(what, sig) from None
    except BaseException as e:
        write("error", error=one_line(e) or type(e).__name__)
        raise
    _PHASE[0] = "running"
    console = Console(highlight=False, soft_wrap=True)
    try:
        if live and console.is_terminal:
            view = LiveView(console)
            fapp.on_tick.append(view)
            with view:
                fapp.run(duration, fast=fast, metrics=metrics)
        else:
            fapp.on_tick.append(LogView(console))
            fapp.run(duration, fast=fast, metrics=metrics)
    except BaseException as e:
        write("error", error=one_line(e) or type(e).__name__)
        raise
    finally:
        if rec is not None:
            rec.close()
        if viz:
            from follower.viz.hooks import close_all  # lazy: per command

            close_all(viz)
    result = write("ok")
    mean = result["mean_abs_distance_error_m"]
    console.print(
        f"done: {result['ticks']} ticks, {result['sim_time_s']:.1f} s robot time in {result['wall_time_s']:.1f} s, "
        f"in range {result['in_range_fraction']:.1%}, mean |d - {prof.distances.desired_m:g} m| = {mean} m"
    )
    if result.get("ended") == "signal":
        name = str(result.get("signal") or "SIGINT")
        sig = getattr(signal, name, signal.SIGINT)
        raise Interrupted(f"stopped by {name} after {result['ticks']} ticks: the run was cut short (base stopped)", sig)


@app.command()
def replay(
    directory: Annotated[Path, typer.Argument(help="A directory written by `follower run --record DIR`.")],
    speed: Annotated[float, typer.Option(help="Playback speed relative to the recorded robot time.")] = 1.0,
    fast: Annotated[bool, typer.Option("--fast", help="As fast as possible.")] = False,
    live: Annotated[bool, typer.Option("--live/--no-live", help="Live tree panel, or one summary line per second.")] = True,
    video: Annotated[Optional[Path], typer.Option("--video", help="Render the recorded camera view with boxes, ids and the tree's state to this .mp4 instead.")] = None,
    rerun_save: Annotated[Optional[Path], typer.Option("--rerun-save", help="Convert the recording to a Rerun .rrd instead (viz extra).")] = None,
    mcap: Annotated[Optional[Path], typer.Option("--mcap", help="Convert the recording to MCAP for Foxglove instead (viz extra).")] = None,
    tree_picture: Annotated[Optional[Path], typer.Option("--tree-picture", help="Draw the tree of tick --tick, coloured by its statuses, to this .png / .svg / .dot / .txt instead.")] = None,
    tick: Annotated[int, typer.Option("--tick", help="With --tree-picture: the tick (its index in the recording).")] = 0,
) -> None:
    """Play a flight recording back in the terminal view (or render it to a video)."""
    if rerun_save is not None or mcap is not None or tree_picture is not None:
        from follower.viz.hooks import convert  # lazy: per command

        for line in convert(directory, rerun_save=rerun_save, mcap=mcap):
            print(line)
        if tree_picture is not None:
            from follower.viz.tree_picture import picture_of_tick  # lazy: per command

            fmt = {".txt": "text", ".dot": "dot", ".png": "png", ".svg": "svg"}.get(tree_picture.suffix.lower())
            if fmt is None:
                raise ConfigError(f"--tree-picture must end in .png, .svg, .dot or .txt, got {tree_picture}")
            picture_of_tick(directory, tick, fmt, tree_picture)
            print(f"wrote {tree_picture} (tick {tick})")
        return
    from follower.replay import replay as do_replay  # lazy: per command

    do_replay(directory, live=live, speed=speed, fast=fast, video=video)


@app.command()
def perceive(
    source: Annotated[Path, typer.Argument(help="A video file, a folder of images (NAME_depth.png beside NAME.png adds depth) or a `follower run --record` directory.")],
    out: Annotated[Path, typer.Option("--out", help="Output directory: perception.json, frames.jsonl, perception.mp4 or frames/*.png.")],
    profile: ProfileOpt = "sim",
    set_: SetOpt = None,
    width: Annotated[Optional[int], typer.Option(help="Rescale each frame to this width first (320: Pepper's top camera).", min=32, max=4096)] = None,
    every: Annotated[int, typer.Option(help="Use every N-th frame.", min=1)] = 1,
    max_frames: Annotated[Optional[int], typer.Option("--max-frames", help="Stop after this many frames.", min=1)] = None,
    fps: Annotated[float, typer.Option(help="Frame rate of an image folder (videos and recordings carry their own).", min=0.1, max=1000)] = 15.0,
    frames: Annotated[str, typer.Option("--frames", help="Annotated output: auto (a video for a video, PNGs otherwise), video, png or none.")] = "auto",
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bar.")] = True,
) -> None:
    """Run the detector, tracker (and pose, with depth) on footage; annotated frames + perception.json."""
    from follower.perceive import perceive as do_perceive  # lazy: per command

    prof = _profile(profile, set_)
    s = do_perceive(prof, source, out, fps=fps, every=every, max_frames=max_frames, width=width, write_frames=frames, progress=progress)
    _print_metrics(s, ("frames", "mean_boxes_per_frame", "detector_ms_p50", "detector_ms_p95", "tracker_ms_p50",
                       "distinct_track_ids", "target_id", "abstained_frames"), out / "perception.json")


@app.command()
def tree(
    profile: ProfileOpt = "sim",
    set_: SetOpt = None,
    format_: Annotated[str, typer.Option("--format", help="text, dot (Graphviz source), png or svg (drawn with matplotlib).")] = "text",
    out: Annotated[Optional[Path], typer.Option("--out", help="Write here (needed for png / svg; text and dot print without it).")] = None,
) -> None:
    """Print (or draw) the behaviour tree that `run` would tick, without starting anything."""
    from follower.tree import build_tree, render  # lazy: per command

    prof = _profile(profile, set_)
    if format_ == "text" and out is None:
        print(render(build_tree(prof), status=False))
        return
    from follower.viz.tree_picture import render as picture  # lazy: per command

    result = picture(build_tree(prof), format_, out)
    if isinstance(result, str) and out is None:
        print(result, end="")
    else:
        print(f"wrote {result if not isinstance(result, str) else out}")


OutDir = Annotated[Path, typer.Option("--out", help="Output directory (metrics.json and plots).")]
TraceOpt = Annotated[bool, typer.Option("--trace", help="Also write each run's trace.jsonl: truth, whom the followed box covers, leaves, "
                                        "command, tracker events per tick (read it with `follower eval trace`).")]


def _print_metrics(metrics: dict, keys: tuple[str, ...], out: Path) -> None:
    console = Console(highlight=False)
    shown = ", ".join(f"{k}={metrics[k]:.4g}" if isinstance(metrics.get(k), float) else f"{k}={metrics.get(k)}" for k in keys if k in metrics)
    console.print(f"{shown}\nwritten to {out}")


# ---------------------------------------------------------------- train
@train_app.command("detector")
def train_detector_cmd(
    images: Annotated[int, typer.Option(help="Training images to render.")] = 4000,
    epochs: Annotated[int, typer.Option(help="Training epochs.")] = 16,
    seed: SeedOpt = 0,
    out: Annotated[Path, typer.Option("--out", help="Where to write the ONNX model (+ .json metrics).")] = Path("models/detector.onnx"),
    init: Annotated[Optional[Path], typer.Option(help="Fine-tune this exported model instead of starting from random weights.")] = None,
    lr: Annotated[float, typer.Option(help="Peak learning rate (one-cycle schedule).", min=1e-6, max=1.0)] = 3e-3,
    domain_random: Annotated[bool, typer.Option(
        "--domain-random/--no-domain-random",
        help="Repaint the renders: real photographs behind people (scikit-image's data, --backgrounds), textures, colours, light, blur, noise, JPEG.")] = True,
    backgrounds: Annotated[Optional[Path], typer.Option(help="A folder of extra background photographs (no people in them) for --domain-random.")] = None,
    domain_random_share: Annotated[float, typer.Option(help="With --domain-random: the share of images repainted (the rest keep the simulator's look).", min=0.0, max=1.0)] = 0.75,
) -> None:
    """Render a data set in the simulator and train the project's CNN person detector."""
    from follower.training.detector_net import train_detector  # lazy: per command

    m = train_detector(images=images, epochs=epochs, seed=seed, out=out, init=init, lr=lr,
                       domain_random=domain_random, backgrounds=backgrounds, domain_random_share=domain_random_share)
    _print_metrics(m, tuple(k for k in m if isinstance(m[k], (int, float)))[:8], out)


@train_app.command("reid")
def train_reid_cmd(
    seed: SeedOpt = 0,
    out: Annotated[Path, typer.Option("--out", help="Where to write the ONNX embedder (+ .json metrics).")] = Path("models/reid.onnx"),
    identities: Annotated[int, typer.Option(help="Simulated identities (clothing) to train on.")] = 240,
    iterations: Annotated[int, typer.Option(help="Optimiser iterations.")] = 1500,
) -> None:
    """Train the re-identification embedder on person crops rendered by the simulator."""
    from follower.training.reid import train_reid  # lazy: per command

    m = train_reid(out=out, seed=seed, n_ids=identities, iterations=iterations)
    _print_metrics(m.get("cnn", m), ("rank1", "same_distance", "different_distance"), out)


@train_app.command("policy")
def train_policy_cmd(
    steps: Annotated[Optional[int], typer.Option(help="Environment steps (default: the tuned budget).")] = None,
    seed: SeedOpt = 0,
    out: Annotated[Path, typer.Option("--out", help="Where to write the ONNX policy (+ .pt, curve PNG, .json).")] = Path("models/policy.onnx"),
    design: Annotated[Optional[str], typer.Option(help="Env / action design (follower.training.policy.DESIGNS): facing = the base's yaw on a heading law towards the person, no sideways speed, visible-box observation; gaze (the committed policy) = facing with the head's yaw on the proportional's law too. Default: the paper's MDP.")] = None,
) -> None:
    """Train the PPO following policy on the batched kinematic simulation."""
    from follower.training.policy import train_policy  # lazy: per command

    m = train_policy(steps, seed, out, design=design)
    _print_metrics(m, ("mean_return", "wall_time_s", "steps"), out)


# ---------------------------------------------------------------- eval
@eval_app.command("detector")
def eval_detector_cmd(
    images: Annotated[int, typer.Option(help="Held-out images to render.")] = 500,
    seed: SeedOpt = 0,
    out: OutDir = Path("out/eval/detector"),
    model: Annotated[Path, typer.Option(help="ONNX model to evaluate.")] = Path("models/detector.onnx"),
    real: Annotated[Optional[Path], typer.Option(help="A hand-labelled real image folder (labels.json + images/, e.g. tests/data/real_eval) instead of renders.")] = None,
    kind: Annotated[str, typer.Option(help="With --real: cnn (the project's CNN, --model), onnx (a YOLO / YOLO-NAS export, --model), hog (OpenCV's HOG as the profile runs it, windows shrunk to the person; hog-person: the same, its former name).")] = "cnn",
) -> None:
    """AP50, precision, recall and speed of the detector on held-out simulator renders (or --real images)."""
    if real is not None:
        from follower.eval.detector import eval_detector_real  # lazy: per command

        m = eval_detector_real(real, out=out, model=model, kind=kind)
        _print_metrics(m, ("AP50", "AP50_visible30", "precision", "recall", "recall_cut_by_border", "n_images", "n_people"), out)
        return
    from follower.eval.detector import eval_detector  # lazy: per command

    m = eval_detector(images=images, seed=seed, out=out, model=model)
    _print_metrics(m, ("AP50", "precision", "recall", "recall_border_close", "ms_per_image"), out)


@eval_app.command("tracking")
def eval_tracking_cmd(
    sequences: Annotated[int, typer.Option(help="Synthetic multi-person sequences.")] = 50,
    seed: SeedOpt = 0,
    out: OutDir = Path("out/eval/tracking"),
    profile: ProfileOpt = "sim",
    set_: SetOpt = None,
    boxes: Annotated[
        str, typer.Option(help="Where boxes come from: 'detector' (the profile's detector) or 'noisy-truth' (segmentation boxes with noise).")
    ] = "detector",
    lookalike_fraction: Annotated[
        float, typer.Option("--lookalike-fraction", help="Fraction of the crossers dressed like the target (CIE76 dE < 15, same height), 0-1.", min=0.0, max=1.0)
    ] = 0.0,
    depth: Annotated[
        bool, typer.Option("--depth/--no-depth", help="Detections carry odometry-frame positions as the depth pose gives them (truth + 3 cm noise, 5 % missing); --no-depth: image only.")
    ] = True,
) -> None:
    """HOTA, MOTA, IDF1, ID switches, target_kept_rate and identity by truth (hijacks) on scripted crossings and occlusions."""
    from follower.eval.tracking import eval_tracking  # lazy: per command

    prof = _profile(profile, set_)
    if boxes not in ("detector", "noisy-truth"):
        raise ConfigError(f"--boxes must be 'detector' or 'noisy-truth', not {boxes!r}")
    detector = None
    if boxes == "detector":
        from follower.perception.detector import make_detector  # lazy: per command

        detector = make_detector(prof.detector, prof.resolve)
    m = eval_tracking(sequences=sequences, seed=seed, out=out, profile=prof, detector=detector, lookalike_fraction=lookalike_fraction, depth=depth)
    _print_metrics(m, ("HOTA", "MOTA", "IDF1", "id_switches", "target_kept_rate", "wrong_person_ticks", "wrong_person_s", "hijacks", "target_id_switches", "ms_per_frame"), out)


@eval_app.command("distance")
def eval_distance_cmd(
    records: Annotated[int, typer.Option(help="People placed at random distances and angles.")] = 25,
    seed: SeedOpt = 0,
    out: OutDir = Path("out/eval/distance"),
    profile: ProfileOpt = "sim",
    set_: SetOpt = None,
) -> None:
    """The paper's distance experiment: estimate from the detected box vs the true distance."""
    from follower.eval.distance import eval_distance  # lazy: per command

    m = eval_distance(records, seed, out, _profile(profile, set_))
    _print_metrics(m, ("records", "mean_abs_error_cm", "std_error_cm", "max_abs_error_cm", "invalid_count"), out)


@eval_app.command("recovery")
def eval_recovery_cmd(
    trials: Annotated[int, typer.Option(help="Recovery trials.")] = 100,
    seed: SeedOpt = 0,
    out: OutDir = Path("out/eval/recovery"),
    distractors: Annotated[int, typer.Option(help="Other people standing around.")] = 0,
    bystanders: Annotated[int, typer.Option(help="People placed at the move, 30-90 deg from the target's new bearing.", min=0, max=6)] = 0,
    lookalike: Annotated[bool, typer.Option("--lookalike", help="Bystanders dressed like the target (CIE76 dE < 15) with its height.")] = False,
    bystander_motion: Annotated[str, typer.Option(help="Bystanders standing, walking (random walker) or mixed.")] = "standing",
    profile: ProfileOpt = "sim",
    set_: SetOpt = None,
) -> None:
    """The paper's recovery protocol: the target jumps out of view; does the robot find them again, and only them?"""
    from follower.eval.recovery import eval_recovery  # lazy: per command

    m = eval_recovery(trials, seed, out, _profile(profile, set_), distractors=distractors, bystanders=bystanders,
                      lookalike=lookalike, bystander_motion=bystander_motion)
    _print_metrics(m, ("trials", "first_stage_success_rate", "wrong_person_rate", "second_stage_rate", "asked_for_help", "hijacks",
                       "hijack_without_loss", "median_time_to_reacquire_s", "second_stage_success_rate"), out)


@eval_app.command("follow")
def eval_follow_cmd(
    scenario: Annotated[str, typer.Option(help="Scenario: 1, 2, 3, a shipped name (corridor_lookalike, zigzag_lookalike, home_lookalike) or a path to a scenario YAML.")] = "1",
    controller: Annotated[str, typer.Option(help="ppo or proportional.")] = "ppo",
    seed: SeedOpt = 0,
    out: OutDir = Path("out/eval/follow"),
    profile: ProfileOpt = "sim",
    set_: SetOpt = None,
    trace: TraceOpt = False,
) -> None:
    """The paper's following experiment: the person walks the scenario out and back; the full loop runs."""
    from follower.eval.follow import eval_follow  # lazy: per command

    m = eval_follow(scenario, controller, seed, out, _profile(profile, set_), trace=trace)
    _print_metrics(m, ("completed", "in_range_fraction", "mean_abs_distance_error_m", "min_distance_m", "max_distance_m", "lost_events",
                       "target_id_switches", "wrong_person_ticks", "wrong_person_s", "hijacks"), out)


@eval_app.command("trace")
def eval_trace_cmd(
    file: Annotated[Path, typer.Argument(help="A trace.jsonl written by `eval follow --trace`, or an `eval suite --trace` folder (every run in it).")],
    out: Annotated[Optional[Path], typer.Option("--out", help="Also write the summary as JSON here.")] = None,
) -> None:
    """Each wrong-person episode of a traced run: when, whom, how it began (re-acquisition, head-touch
    lock, contest, drift of the target's own track) and what the tree was doing, and each tick the
    base moved toward someone closer than the minimum distance (commanded or braking, whether they
    walked at it, what could see them); for a suite folder, the runs with either and the ticks by
    cause over all of them."""
    from rich.table import Table  # lazy: per command

    from follower.eval.trace import summarise, summarise_many  # lazy: per command

    console = Console(highlight=False)
    if file.is_dir():
        m = summarise_many(file)
        table = Table("run", "sim s", "wrong ticks", "episodes", "by cause", "too close", "by cause")
        for r in m["runs"]:
            if r["wrong_person_ticks"] or r["too_close_ticks"]:
                table.add_row(str(Path(r["trace"]).parent.name), f"{r['sim_time_s']:.0f}", str(r["wrong_person_ticks"]), str(r["episodes"]),
                              ", ".join(f"{k} {v}" for k, v in r["wrong_ticks_by_cause"].items()), str(r["too_close_ticks"]),
                              ", ".join(f"{k} {v}" for k, v in r["too_close_by_cause"].items()))
        console.print(table)
        console.print(f"{len(m['runs'])} runs, {m['wrong_person_ticks']} wrong-person ticks; by cause {m['wrong_ticks_by_cause'] or 'none'}")
        console.print(f"{m['too_close_ticks']} too-close ticks; by cause {m['too_close_by_cause'] or 'none'}; "
                      f"by sensor {m['too_close_by_sensor'] or 'none'}")
    else:
        m = summarise(file)
        console.print(f"{file}: {m['ticks']} ticks, {m['sim_time_s']:.1f} s; labels {m['labels']}; "
                      f"wrong-person ticks by cause {m['wrong_ticks_by_cause'] or 'none'}")
        if m["wall_contact_steps"]:
            t = m["wall_contact_times_s"]
            console.print(f"wall contacts: {m['wall_contact_steps']} steps, in {len(t)} ticks from {t[0]:.1f} s to {t[-1]:.1f} s")
        if m["episodes"]:
            table = Table("start s", "end s", "ticks", "covers", "cause", "before", "d target m", "d covered m", "ambiguity", "leaves")
            for e in m["episodes"]:
                cause = e["cause"] + (f" ({e['event']['detail']})" if e["event"] and e["event"]["detail"] else "")
                table.add_row(f"{e['t_start']:.1f}", f"{e['t_end']:.1f}", str(e["ticks"]), ",".join(map(str, e["people"])), cause, e["before"],
                              str(e["robot_to_target_m"]), str(e["robot_to_covered_m"]), e["ambiguity"] or "", " ".join(e["leaves"]))
            console.print(table)
        if m["too_close"]:
            console.print(f"too close: {m['too_close_ticks']} ticks; by cause {m['too_close_by_cause']}; by sensor {m['too_close_by_sensor']}")
            table = Table("t s", "person", "gap m", "base toward", "command toward", "they toward", "cause", "camera", "sensor", "rules", "leaf")
            for c in m["too_close"]:
                table.add_row(f"{c['t']:.2f}", f"{c['person']}{' (target)' if c['target'] else ''}", f"{c['gap_m']:.2f}", f"{c['base_toward_mps']:.2f}",
                              "" if c["command_toward_mps"] is None else f"{c['command_toward_mps']:.2f}", f"{c['person_toward_mps']:.2f}", c["cause"],
                              "yes" if c["camera"] else "no", c["sensor"], ",".join(c["rules"]), c["leaf"])
            console.print(table)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(m, indent=2) + "\n")
        console.print(f"written to {out}")


@eval_app.command("suite")
def eval_suite_cmd(
    scenarios: Annotated[int, typer.Option(help="How many generated layouts (seeds --seed, --seed+1, ...).")] = 10,
    seed: SeedOpt = 0,
    controller: Annotated[str, typer.Option(help="ppo or proportional.")] = "ppo",
    out: OutDir = Path("out/eval/suite"),
    max_sim_s: Annotated[Optional[float], typer.Option(help="Stop a run after this much simulated time (it counts as not completed).")] = None,
    profile: ProfileOpt = "sim",
    set_: SetOpt = None,
    trace: TraceOpt = False,
    jobs: Annotated[int, typer.Option(help="Layouts run at once, each in its own process (the same figures as one after another: "
                                           "a run depends on its layout's seed alone). About one per CPU core.")] = 1,
) -> None:
    """Following in generated layouts: metrics.json (completed_rate, in_range_median/p10, wall_contacts,
    person distance, wrong person, stuck, recoveries, bearing, lateral share), table.md, thumbnails.png."""
    from follower.eval.suite import eval_suite  # lazy: per command

    m = eval_suite(scenarios, seed, controller, out, _profile(profile, set_), max_sim_s=max_sim_s, trace=trace, jobs=jobs)
    _print_metrics(m, ("scenarios", "completed_rate", "in_range_median", "in_range_p10", "error_median_m", "wall_contacts",
                       "min_person_distance_m", "person_distance_violations", "wrong_person_ticks", "stuck_episodes", "recoveries",
                       "mean_abs_base_bearing_deg", "lateral_fraction"), out)


# ---------------------------------------------------------------- calibrate
@calibrate_app.command("homography")
def calibrate_homography_cmd(
    profile: ProfileOpt = "sim",
    out: Annotated[Path, typer.Option("--out", help="YAML snippet with the matrix (include it in a profile).")] = Path("out/calibration/homography.yaml"),
    source: Annotated[str, typer.Option(help="sim (a calibration board in the simulator) or images (checkerboard images of both cameras).")] = "sim",
    images: Annotated[Optional[Path], typer.Option(help="With --source images: a folder of rgb_*.png / depth_*.png pairs.")] = None,
    set_: SetOpt = None,
) -> None:
    """Estimate the RGB -> depth homography and report its reprojection RMSE in pixels."""
    from follower.calibration import calibrate_homography  # lazy: per command

    m = calibrate_homography(_profile(profile, set_), out, source=source, images=images)
    _print_metrics(m, ("rmse_px", "pairs", "points"), out)


# ---------------------------------------------------------------- sim
@sim_app.command("serve-naoqi")
def serve_naoqi_cmd(
    scenario: Annotated[str, typer.Option(help="Scenario: 1, 2, 3 or a path to a scenario YAML.")] = "1",
    port: Annotated[int, typer.Option(help="TCP port to listen on (loopback).")] = 9559,
    host: Annotated[str, typer.Option(help="Address to listen on; keep 127.0.0.1 unless you know why.")] = "127.0.0.1",
    seed: SeedOpt = 0,
    profile: ProfileOpt = "sim",
    drop_at: Annotated[Optional[float], typer.Option(help="Fault: drop every connection this many seconds after start.")] = None,
    stall_at: Annotated[Optional[float], typer.Option(help="Fault: freeze the cameras at this time...")] = None,
    stall_for: Annotated[float, typer.Option(help="...for this long (s).")] = 0.5,
    malformed_every: Annotated[int, typer.Option(help="Fault: every n-th image buffer is malformed (0 = never).")] = 0,
    slow: Annotated[float, typer.Option(help="Fault: delay every call by this many seconds.")] = 0.0,
    set_: SetOpt = None,
) -> None:
    """A virtual Pepper: the simulator behind Pepper's NAOqi services, served with qi."""
    from follower.sim.naoqi_server import NaoqiFaults, serve_naoqi  # lazy: per command

    faults = NaoqiFaults(drop_at_s=drop_at, stall_at_s=stall_at, stall_for_s=stall_for, malformed_every=malformed_every, slow_s=slow)
    serve_naoqi(_profile(profile, set_), scenario, port, host=host, seed=seed, faults=faults)
    # Everything is closed by now. libqi's own threads can still abort the interpreter's teardown
    # (std::terminate, exit status -6) on a loaded machine: skip it, the exit status is the truth.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


@sim_app.command("generate")
def sim_generate_cmd(
    seed: SeedOpt = 0,
    out: Annotated[Path, typer.Option("--out", help="Scenario YAML to write.")] = Path("out/layouts/generated.yaml"),
    max_speed: Annotated[Optional[float], typer.Option(help="Fastest the target may walk (m/s); default: the profile's limits.max_vx.")] = None,
    profile: ProfileOpt = "sim",
    set_: SetOpt = None,
) -> None:
    """A random layout (corridors with turns or rooms with doorways, furniture, a target path, other
    people), feasible for the robot and the same for the same seed; use it with --scenario."""
    from follower.sim.generate import write  # lazy: per command

    limit = max_speed if max_speed is not None else _profile(profile, set_).limits.max_vx
    d = write(seed, out, max_target_speed=limit)
    gen = d["generator"]
    Console(highlight=False).print(
        f"{gen['kind']} layout, target at {d['target']['speed']} m/s, {len(d['people'])} other people\nwritten to {out}"
    )


@models_app.command("export-yolo")
def models_export_yolo_cmd(
    model: Annotated[Path, typer.Option("--model", help="A local Ultralytics .pt (YOLOv8 / YOLO11); never downloaded.")],
    out: Annotated[Path, typer.Option("--out", help="The ONNX file to write (a .json with its metadata beside it).")] = Path("models/person_yolo.onnx"),
    imgsz: Annotated[int, typer.Option("--imgsz", help="Network input size (square).", min=64, max=1280)] = 320,
    nms: Annotated[bool, typer.Option("--nms/--no-nms", help="Put NMS in the graph (format ultralytics_nms).")] = False,
    sample: Annotated[Optional[Path], typer.Option("--sample", help="Image to check the decode on (default: a real frame in tests/data/real).")] = None,
) -> None:
    """Export an Ultralytics model to ONNX, check the project's decode against the reference, print the profile lines."""
    from follower.export_yolo import export_yolo  # lazy: per command

    r = export_yolo(model, out, imgsz=imgsz, nms=nms, sample=sample)
    c = r["check"]
    console = Console(highlight=False)
    console.print(f"wrote {r['out']} (layout {r['format']}); decode check on the sample: {c['ours']} person boxes, "
                  f"reference {c['reference']}, min IoU {c['min_iou']}, max score diff {c['max_score_diff']} -> "
                  f"{'match' if c['match'] else 'MISMATCH'}", markup=False)
    if r["note"]:
        console.print(f"note: {r['note']}", markup=False)
    console.print("profile lines (or --set detector.kind=onnx --set detector.model=...):", markup=False)
    console.print("\n".join(r["profile_lines"]), markup=False)
    if not c["match"]:
        raise typer.Exit(1)


@app.command("check-profile")
def check_profile(profile: ProfileOpt = "sim", set_: SetOpt = None) -> None:
    """Validate a profile and print it with every default filled in."""
    prof = _profile(profile, set_)
    print(yaml.safe_dump(prof.model_dump(mode="json"), sort_keys=False))


_SIGNAL: list = [None]  # the last SIGINT / SIGTERM received (what an interrupt's line names)


def _interrupt(signum, frame):  # noqa: ARG001 - signal handler signature
    _SIGNAL[0] = signum
    raise KeyboardInterrupt  # a SIGTERM while loading or connecting unwinds like Ctrl-C: robot stopped


_sigterm = _interrupt


def _usage_error_line(e: Exception) -> str:
    """A click usage error (bad option value, unknown option) on one line, with where to look."""
    fmt = getattr(e, "format_message", None)
    msg = fmt() if callable(fmt) else str(e)
    ctx = getattr(e, "ctx", None)
    where = f" (see `{ctx.command_path} --help`)" if ctx is not None and getattr(ctx, "command_path", None) else ""
    return f"{one_line(msg)}{where}"


def main() -> None:
    """Entry point: user mistakes become one line on stderr and a non-zero exit, never a traceback."""
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)  # the run loop installs its own while it ticks
    _PHASE[0] = "reading the command line"
    try:
        rv = app(standalone_mode=False)
    except Interrupted as e:
        print_error(e)
        sys.exit(e.exit_code)
    except FollowerError as e:
        print_error(e)
        sys.exit(e.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        sig = _SIGNAL[0] or signal.SIGINT
        print_error(f"stopped by {signal.Signals(sig).name} while {_PHASE[0]}")
        sys.exit(128 + sig)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except Exception as e:  # usage errors of the CLI library (click-style exceptions)
        if hasattr(e, "format_message") and hasattr(e, "exit_code"):
            print_error(_usage_error_line(e))
            sys.exit(e.exit_code)
        if os.environ.get("FOLLOWER_TRACEBACK"):
            raise
        # not a user mistake: a bug. One line here; FOLLOWER_TRACEBACK=1 shows where it happened.
        print_error(f"internal error: {type(e).__name__}: {one_line(e)} (a bug in follower; run with FOLLOWER_TRACEBACK=1 for the traceback)")
        sys.exit(1)
    if isinstance(rv, int) and not isinstance(rv, bool) and rv != 0:
        # typer turns a KeyboardInterrupt into Exit(130) and, without standalone mode, returns it
        if rv == 130:
            sig = _SIGNAL[0] or signal.SIGINT
            print_error(f"stopped by {signal.Signals(sig).name} while {_PHASE[0]}")
            sys.exit(128 + sig)
        sys.exit(rv)


def entry() -> NoReturn:
    """The installed ``follower`` command: :func:`main`, then, after a NAOqi session (``qi``
    loaded), an exit that skips the interpreter's teardown, which libqi's threads can crash (status
    -11 or -6 instead of the code, seen after a lost robot under load). Everything that matters
    (the base stop, the restore, the metrics) is done by then. Tests call :func:`main` in-process."""
    try:
        main()
        code: int = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        if not isinstance(e.code, (int, type(None))):
            print(e.code, file=sys.stderr)
    if "qi" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
