"""The ``follower`` command. Loads and validates a profile, builds the app, nothing else."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from follower.config import Profile, load_profile
from follower.errors import FollowerError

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

err_console = Console(stderr=True, highlight=False)

ProfileOpt = Annotated[str, typer.Option("--profile", "-p", help="Profile name in profiles/ (sim, pepper) or a path to a YAML file.")]
SetOpt = Annotated[
    Optional[list[str]], typer.Option("--set", help="Override a profile field, e.g. --set recovery.lost_timeout_s=5 (repeatable).")
]
SeedOpt = Annotated[int, typer.Option("--seed", help="Random seed (same seed, same run).")]


def _profile(profile: str, overrides: list[str] | None) -> Profile:
    return load_profile(profile, overrides)


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


@app.command()
def run(
    profile: ProfileOpt = "sim",
    duration: Annotated[Optional[float], typer.Option(help="Stop after this many seconds of robot time (default: when the scenario's walk ends; Ctrl-C any time).")] = None,
    scenario: Annotated[Optional[str], typer.Option(help="Simulated scenario: 1, 2, 3 or a path to a scenario YAML.")] = None,
    seed: SeedOpt = 0,
    fast: Annotated[bool, typer.Option("--fast", help="Simulation only: run as fast as possible instead of real time.")] = False,
    live: Annotated[bool, typer.Option("--live/--no-live", help="Live tree panel, or one summary line per second.")] = True,
    gui: Annotated[bool, typer.Option("--gui", help="Simulation only: open pybullet's 3-D window.")] = False,
    controller: Annotated[Optional[str], typer.Option(help="Override controller.kind: ppo or proportional.")] = None,
    metrics_out: Annotated[Optional[Path], typer.Option("--metrics-out", help="Write the run's metrics as JSON here.")] = None,
    record: Annotated[Optional[Path], typer.Option("--record", help="Flight recorder: write every tick (statuses, tracks, pose, command...) to this directory.")] = None,
    record_frames: Annotated[int, typer.Option("--record-frames", help="With --record: also save a downscaled camera frame every N ticks (0 = none).")] = 0,
    set_: SetOpt = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log at INFO level.")] = False,
) -> None:
    """Follow a person: in simulation (--profile sim) or on a real Pepper (--profile pepper)."""
    from follower.app import FollowerApp, write_metrics
    from follower.view import LiveView, LogView

    _setup_logging(verbose)
    prof = _profile(profile, set_)
    if controller is not None and controller not in ("ppo", "proportional"):
        raise FollowerError(f"--controller must be ppo or proportional, got '{controller}'")
    fapp = FollowerApp(prof, scenario=scenario, seed=seed, gui=gui, controller=controller)
    fapp.setup()
    rec = None
    if record is not None:
        from follower.record import Recorder

        try:
            rec = Recorder(record, prof, frames_every=record_frames, scenario=scenario, seed=seed).attach(fapp)
        except BaseException:
            fapp.shutdown()
            raise
    console = Console(highlight=False)
    try:
        if live and console.is_terminal:
            view = LiveView(console)
            fapp.on_tick.append(view)
            with view:
                metrics = fapp.run(duration, fast=fast)
        else:
            fapp.on_tick.append(LogView(console))
            metrics = fapp.run(duration, fast=fast)
    finally:
        if rec is not None:
            rec.close()
    result = metrics.as_dict()
    write_metrics(result, metrics_out)
    console.print(
        f"done: {result['ticks']} ticks, {result['sim_time_s']:.1f} s robot time in {result['wall_time_s']:.1f} s, "
        f"in range {result['in_range_fraction']:.1%}, mean |d - {prof.distances.desired_m:g} m| = {result['mean_abs_distance_error_m']} m"
    )


@app.command()
def replay(
    directory: Annotated[Path, typer.Argument(help="A directory written by `follower run --record DIR`.")],
    speed: Annotated[float, typer.Option(help="Playback speed relative to the recorded robot time.")] = 1.0,
    fast: Annotated[bool, typer.Option("--fast", help="As fast as possible.")] = False,
    live: Annotated[bool, typer.Option("--live/--no-live", help="Live tree panel, or one summary line per second.")] = True,
    video: Annotated[Optional[Path], typer.Option("--video", help="Render the recorded camera view with boxes, ids and the tree's state to this .mp4 instead.")] = None,
) -> None:
    """Play a flight recording back in the terminal view (or render it to a video)."""
    from follower.replay import replay as do_replay

    do_replay(directory, live=live, speed=speed, fast=fast, video=video)


@app.command()
def tree(profile: ProfileOpt = "sim", set_: SetOpt = None) -> None:
    """Print the behaviour tree that `run` would tick, without starting anything."""
    from follower.tree import build_tree, render

    prof = _profile(profile, set_)
    print(render(build_tree(prof), status=False))


@app.command("check-profile")
def check_profile(profile: ProfileOpt = "sim", set_: SetOpt = None) -> None:
    """Validate a profile and print it with every default filled in."""
    import yaml

    prof = _profile(profile, set_)
    print(yaml.safe_dump(prof.model_dump(mode="json"), sort_keys=False))


def main() -> None:
    """Entry point: user mistakes become one line on stderr and a non-zero exit, never a traceback."""
    try:
        app(standalone_mode=False)
    except FollowerError as e:
        err_console.print(f"error: {e}")
        sys.exit(e.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        err_console.print("aborted")
        sys.exit(130)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except Exception as e:  # click usage errors
        import click

        if isinstance(e, click.exceptions.ClickException):
            e.show()
            sys.exit(e.exit_code)
        raise


if __name__ == "__main__":
    main()
