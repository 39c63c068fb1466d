"""Command-line options shared by every experiment script, and the configs they resolve to.

Every script (`heldout.py`, `table2.py`, ...) calls `parse_options(argv, script)` and hands the
result to `experiments.runner.run_options`. This module imports no JAX, so that `--help` and bad
options are answered at once (tests/test_cli_help.py). Options a script fixes itself (the
protocol of `heldout.py`, the ablation of each row of `ablation_modalities.py`) are refused there
with a message saying so.

`--set model.FIELD=VALUE` / `--set train.FIELD=VALUE` overrides any field of
`vitacphys_jax.config.ModelConfig` / `TrainConfig` after the preset (values are parsed as JSON,
falling back to a string: `--set model.input_downscale=5`, `--set train.lr_schedule=constant`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

from vitacphys_jax.config import (
    ALL_ABLATIONS,
    SEED_LOOPS,
    TASK_WEIGHTINGS,
    ModelConfig,
    TrainConfig,
    model_preset,
    train_preset,
)

PUBLIC_PRESETS = ("paper", "cpu")
# tiny: for the tests' end-to-end runs and the README's smoke run, not for results
TEST_PRESETS = ("tiny",)
# Steps per device call. 1 for the real presets: on the CPU a step inside a lax.scan ran twice as
# long as the same step alone, and on one GPU single steps issued back to back (as the training
# loop issues them) beat 16 scanned ones (docs/benchmarks-history.md, "Scanned steps on the CPU"
# and "Steps issued back to back"). The tiny preset keeps 2 so that the tests run the scanned path.
DEFAULT_SCAN_STEPS = {"paper": 1, "cpu": 1, "tiny": 2}
DEFAULT_EVAL_BATCH = {"paper": 128, "cpu": 64, "tiny": 8}
# Seconds between end-of-epoch checkpoints (None: every epoch). A paper-preset state of 3 seeds is
# about 2 GB: written after each epoch of 2 windows per episode, the writes took longer than the
# epochs' steps on one H100 (results/heldout-paper: 660 s of training for about 52 s of steps).
DEFAULT_CHECKPOINT_INTERVAL_S = {"paper": 120.0, "cpu": None, "tiny": None}
INCOMPLETE_EXIT_CODE = 3  # the run stopped early (time budget); `--resume` continues it


@dataclasses.dataclass(frozen=True)
class ScriptSpec:
    """What a script fixes: its default output name, whether it owns rows, which options it
    refuses."""

    name: str
    description: str
    fixed: tuple[str, ...] = ()  # option destinations this script sets itself
    multi_row: bool = False
    cross_validation: bool = False  # takes --cv-folds (experiments.cross_validation)
    transfer: bool = False  # takes --pretrained (the human-to-robot transfer of Table V)


@dataclasses.dataclass(frozen=True)
class Options:
    """Parsed options (see `build_parser` for their meaning)."""

    data: Path | None
    preset: str
    seeds: int
    first_seed: int
    epochs: int | None
    windows_per_episode: int | None  # None: the preset's; 0: every window
    batch_size: int | None
    eval_batch_size: int
    val_windows_per_episode: int | None  # None: as training; 0: no validation
    learning_rate: float | None
    ablation: str | None
    loss: str | None
    weighting: str | None
    ood: str
    rows: tuple[str, ...] | None
    out: Path
    resume: bool
    overwrite: bool
    reuse: tuple[Path, ...]  # run folders whose finished rows of the same settings are reused
    time_budget_s: float | None
    scan_steps: int
    checkpoint_interval_s: float | None
    seed_loop: str  # config.SEED_LOOPS; how seeds run, not what they compute
    overrides: tuple[tuple[str, str, Any], ...]  # (section, field, value)
    describer: str
    encoder: Path | None
    flow_processes: int | None
    progress: bool
    compile_cache: bool
    stop_after_epoch: int | None
    stop_after_steps: int | None
    argv: tuple[str, ...]
    cv_folds: int | None = None  # object-level cross-validation folds (None: the paper's protocol)
    pretrained: Path | None = None  # Table V: the run whose seeds initialise fine-tuned rows


def default_preset() -> str:
    """ "paper" when JAX's default backend is a GPU, else "cpu"."""
    import jax

    return "paper" if jax.default_backend() in ("gpu", "cuda", "rocm") else "cpu"


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value

    return parse


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _at_least_two(text: str) -> int:
    value = int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2 (folds), got {text}")
    return value


def parse_override(text: str) -> tuple[str, str, Any]:
    key, sep, raw = text.partition("=")
    section, dot, field = key.partition(".")
    if not sep or not dot or section not in ("model", "train"):
        raise argparse.ArgumentTypeError(
            f"--set expects model.FIELD=VALUE or train.FIELD=VALUE, got {text!r}"
        )
    fields = {
        f.name for f in dataclasses.fields(ModelConfig if section == "model" else TrainConfig)
    }
    if field not in fields:
        raise argparse.ArgumentTypeError(
            f"--set {key}: {section} config has no field {field!r}; fields: {sorted(fields)}"
        )
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    if isinstance(value, list):
        value = tuple(value)
    return section, field, value


def build_parser(script: ScriptSpec) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"python experiments/{script.name}.py",
        description=script.description,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    data = parser.add_argument_group("data")
    data.add_argument(
        "--data",
        type=Path,
        default=None,
        help="dataset folder in the documented format (default: the simulated lab's default "
        "dataset, generated on first use into the cache folder, see README)",
    )
    data.add_argument(
        "--ood",
        choices=("exclude", "test"),
        default="exclude",
        help="OOD look-alike pairs: left out of every subset, or added to test",
    )
    data.add_argument(
        "--describer",
        choices=("scene", "vlm"),
        default="scene",
        help="pre-contact describer of the text prior (docs/text_prior.md)",
    )
    data.add_argument(
        "--encoder",
        type=Path,
        default=None,
        help="sentence-transformers folder (default: bundled all-MiniLM-L6-v2)",
    )
    data.add_argument(
        "--flow-processes",
        type=int,
        default=None,
        help="optical-flow worker processes (default: all cores)",
    )
    model = parser.add_argument_group("model and training")
    model.add_argument(
        "--preset",
        choices=PUBLIC_PRESETS + TEST_PRESETS,
        default=None,
        metavar="{paper,cpu}",
        help="model and training preset (default: paper on a GPU, cpu otherwise)",
    )
    model.add_argument(
        "--seeds",
        type=_positive(int),
        default=3,
        help="independent runs trained together (own split, init, data order)",
    )
    model.add_argument(
        "--first-seed",
        type=_non_negative_int,
        default=0,
        help="seeds are first-seed .. first-seed + seeds - 1",
    )
    model.add_argument(
        "--epochs", type=_positive(int), default=None, help="epochs (default: the preset's)"
    )
    model.add_argument(
        "--batch-size",
        type=_positive(int),
        default=None,
        help="training windows per step and seed (default: the preset's)",
    )
    model.add_argument(
        "--windows-per-episode",
        type=_non_negative_int,
        default=None,
        help="training windows sampled per episode and epoch; 0 = every window "
        "(default: the preset's)",
    )
    model.add_argument(
        "--learning-rate",
        type=_positive(float),
        default=None,
        help="AdamW learning rate (default: the preset's)",
    )
    model.add_argument(
        "--ablation",
        choices=ALL_ABLATIONS,
        default=None,
        help=(
            "input-modality ablation (rows of Table III, and the diagnosis ladder's tactile rungs)"
        ),
    )
    model.add_argument(
        "--loss",
        choices=("ordinal", "ce"),
        default=None,
        help="mass/friction loss: ordinal regression or cross entropy",
    )
    model.add_argument(
        "--weighting", choices=TASK_WEIGHTINGS, default=None, help="multi-task loss weighting"
    )
    model.add_argument(
        "--set",
        dest="overrides",
        action="append",
        type=parse_override,
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override a ModelConfig (model.) or TrainConfig (train.) field",
    )
    run = parser.add_argument_group("run")
    run.add_argument("--out", type=Path, default=None, help="output folder (default: runs/<name>)")
    run.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its latest checkpoint"
    )
    run.add_argument(
        "--overwrite", action="store_true", help="delete an existing run in --out and start over"
    )
    run.add_argument(
        "--reuse",
        type=Path,
        action="append",
        default=[],
        metavar="RUN_DIR",
        help="a finished run folder (any script; repeatable): each row trained there with the same "
        "settings, dataset and seeds is copied instead of trained again",
    )
    run.add_argument(
        "--time-budget-s",
        type=_positive(float),
        default=None,
        help="stop cleanly (checkpoint written) before this many seconds have passed; "
        f"exit code {INCOMPLETE_EXIT_CODE}, and --resume continues",
    )
    run.add_argument(
        "--eval-batch-size",
        type=_positive(int),
        default=None,
        help="windows per evaluation call and seed (default: by preset)",
    )
    run.add_argument(
        "--val-windows-per-episode",
        type=_non_negative_int,
        default=None,
        help="validation windows per episode for the per-epoch curves, evenly spaced; "
        "0 = no validation (default: as many as training samples, at most 4)",
    )
    run.add_argument(
        "--scan-steps",
        type=_positive(int),
        default=None,
        help="training steps per device call (lax.scan; default: by preset)",
    )
    run.add_argument(
        "--seed-loop",
        choices=SEED_LOOPS,
        default="auto",
        help="how the seeds share a device: one vmapped step, S unrolled copies of the step in "
        "one program, or S calls of a single-seed program (serial) (auto: unrolled on a single "
        "device, the fastest on one GPU; serial needs about half its memory but is slower "
        "there); same results up to rounding, so a run may resume with another choice",
    )
    run.add_argument(
        "--checkpoint-interval-s",
        type=float,
        default=None,
        help="seconds between end-of-epoch checkpoints, 0 = after every epoch (default: 120 for "
        "the paper preset, every epoch otherwise); the last epoch and any early stop always "
        "write one",
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="do not keep compiled programs in the cache folder (see README)",
    )
    if script.transfer:
        data.add_argument(
            "--pretrained",
            type=Path,
            required=True,
            help="finished in-distribution run (experiments/in_distribution.py) on the human "
            "dataset whose labels and ontology the transfer dataset shares; its seed S "
            "initialises seed S of every fine-tuned row",
        )
    else:
        parser.set_defaults(pretrained=None)
    if script.multi_row:
        run.add_argument(
            "--rows", default=None, help="comma-separated subset of the table's rows (default: all)"
        )
    else:
        parser.set_defaults(rows=None)
    # Every script fixes its protocol (heldout.py, in_distribution.py, ...); the option exists so
    # that asking for one gets a clear answer.
    model.add_argument(
        "--protocol",
        choices=("in_distribution", "held_out_object", "one_shot"),
        default=None,
        help=argparse.SUPPRESS,
    )
    model.add_argument(
        "--cv-folds",
        type=_at_least_two,
        default=None,
        metavar="K",
        help=(
            "run every row under our object-level K-fold cross-validation instead of the "
            "held-out-object protocol: seeds x K models, every non-OOD object tested once per "
            "seed (experiments/README.md)"
        )
        if script.cross_validation
        else argparse.SUPPRESS,
    )
    # Testing aids (interrupt a run at a chosen point, as a time budget would).
    run.add_argument(
        "--stop-after-epoch", type=_positive(int), default=None, help=argparse.SUPPRESS
    )
    run.add_argument(
        "--stop-after-steps", type=_positive(int), default=None, help=argparse.SUPPRESS
    )
    return parser


def parse_options(argv: list[str] | None, script: ScriptSpec) -> Options:
    """Parse `argv` for `script`; refuses options the script fixes itself."""
    parser = build_parser(script)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    for dest in script.fixed:
        if getattr(args, dest, None) is not None:
            parser.error(
                f"--{dest.replace('_', '-')} is set by {script.name}.py itself; "
                + (
                    "choose rows with --rows"
                    if script.multi_row
                    else "use heldout.py, in_distribution.py or one_shot.py"
                )
            )
    if args.resume and args.overwrite:
        parser.error("--resume and --overwrite exclude each other")
    if args.cv_folds is not None and not script.cross_validation:
        parser.error(
            f"--cv-folds: {script.name}.py has no cross-validation rows; use heldout.py, "
            "ladder.py, ablation_modalities.py or ablation_losses.py"
        )
    for run in args.reuse:
        if not (run / "config.json").is_file():
            parser.error(f"--reuse {run}: not a run folder (expected {run / 'config.json'})")
    preset = args.preset or default_preset()
    rows = tuple(r.strip() for r in args.rows.split(",") if r.strip()) if args.rows else None
    # a CV run goes beside the same script's held-out run, not into its folder
    env_out = Path("runs") / (script.name + ("-cv" if args.cv_folds else ""))
    return Options(
        data=args.data,
        preset=preset,
        seeds=args.seeds,
        first_seed=args.first_seed,
        epochs=args.epochs,
        windows_per_episode=args.windows_per_episode,
        batch_size=args.batch_size,
        eval_batch_size=args.eval_batch_size or DEFAULT_EVAL_BATCH[preset],
        val_windows_per_episode=args.val_windows_per_episode,
        learning_rate=args.learning_rate,
        ablation=args.ablation,
        loss=args.loss,
        weighting=args.weighting,
        ood=args.ood,
        rows=rows,
        out=args.out or env_out,
        resume=args.resume,
        overwrite=args.overwrite,
        reuse=tuple(args.reuse),
        time_budget_s=args.time_budget_s,
        scan_steps=args.scan_steps or DEFAULT_SCAN_STEPS[preset],
        checkpoint_interval_s=(
            DEFAULT_CHECKPOINT_INTERVAL_S[preset]
            if args.checkpoint_interval_s is None
            else args.checkpoint_interval_s or None
        ),
        seed_loop=args.seed_loop,
        overrides=tuple(args.overrides),
        describer=args.describer,
        encoder=args.encoder,
        flow_processes=args.flow_processes,
        progress=not args.no_progress and not os.environ.get("VITACPHYS_NO_PROGRESS"),
        compile_cache=not args.no_compile_cache,
        stop_after_epoch=args.stop_after_epoch,
        stop_after_steps=args.stop_after_steps,
        argv=tuple(argv),
        cv_folds=args.cv_folds,
        pretrained=args.pretrained,
    )


def base_configs(options: Options, text_dim: int) -> tuple[ModelConfig, TrainConfig]:
    """The preset's configs with the command-line changes applied (rows then change one thing).

    Raises ValueError (from the configs' validation) naming a bad overridden value.
    """
    model: dict[str, Any] = {"text_dim": text_dim}
    train: dict[str, Any] = {"num_seeds": options.seeds}
    if options.ablation is not None:
        model["ablation"] = options.ablation
    if options.loss is not None:
        model["head"] = options.loss
    if options.weighting is not None:
        train["task_weighting"] = options.weighting
    if options.epochs is not None:
        train["epochs"] = options.epochs
    if options.batch_size is not None:
        train["batch_size"] = options.batch_size
    if options.learning_rate is not None:
        train["learning_rate"] = options.learning_rate
    if options.windows_per_episode is not None:
        train["windows_per_episode"] = options.windows_per_episode or None
    for section, field, value in options.overrides:
        (model if section == "model" else train)[field] = value
    return model_preset(options.preset, **model), train_preset(options.preset, **train)
