"""Run an experiment script: data, every row's training and evaluation, outputs, printed table.

Each script's `main(argv)` parses its options (`cli.parse_options`) and calls
`run_options(spec, rows_for, options)`; `run_script(spec, rows_for, argv)` does both. Per run
folder (`--out`, default runs/<script>):

    config.json                 command, options, dataset (path, manifest sha256), seeds, every
                                row's configs and fingerprint, versions, device, source revision
    results.json                every finished row: per-seed test metrics, mean, std, the paper's
                                row; wall time per phase; complete or not
    table.md                    the table in the paper's layout, ours beside the paper's
    label_distributions.png     the dataset's labels with the fixed class boundaries (Fig. 3)
    phases.json                 wall time per phase of each invocation
    <row>/ (the run folder itself for one-row scripts)
        checkpoints/            orbax, one per epoch (and where a time budget stopped)
        metrics_seed<S>.json    test metrics, split, per-epoch history of seed S
        predictions_seed<S>.npz every test window's prediction and label
        training_curves.png
        row_result.json

Exit codes: 0 done; 1 invalid dataset (the validator's messages are printed); 2 bad options;
3 (`cli.INCOMPLETE_EXIT_CODE`) stopped early by --time-budget-s, `--resume` continues.
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path

from data_pipeline.dataset_format import DatasetError
from data_pipeline.splits import TRANSFER
from experiments import cross_validation, plots, transfer
from experiments.cli import INCOMPLETE_EXIT_CODE, Options, ScriptSpec, base_configs, parse_options
from experiments.data_prep import DataIdentity, PreparedData, prepare_data
from experiments.default_data import enable_compilation_cache
from experiments.evaluation import evaluate
from experiments.outputs import (
    phases_log,
    remove_run,
    results_summary,
    row_result,
    run_config,
    summary_text,
    table_markdown,
    write_seed_outputs,
)
from experiments.paper_reference import reference_row
from experiments.reuse import adopt_row, find_finished_row
from experiments.run_record import (
    PhaseTimer,
    device_info,
    fingerprint,
    payload_differences,
    read_json,
    utc_now,
    write_json,
    write_text,
)
from experiments.training import (
    Controls,
    RunIncomplete,
    StepInputs,
    evaluation_step,
    plan_epochs,
    train_seeds,
)
from experiments.variants import Variant
from vitacphys_jax.config import EXECUTION_FIELDS, ModelConfig, TrainConfig

# Validation windows per episode: as many as training samples, at most this many. They draw the
# curves (and pick the epoch with model_selection="val_loss"), not what is trained: more cost the
# 2-core main job time and change no test number.
DEFAULT_VAL_CAP = 4


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


@dataclasses.dataclass(frozen=True)
class RowPlan:
    variant: Variant
    model: ModelConfig
    train: TrainConfig
    paper: dict | None
    payload: dict  # what the row's checkpoints depend on
    fingerprint: str
    folder: Path


def _paper_dict(ref) -> dict | None:
    return (
        None
        if ref is None
        else {"table": ref.table, "label": ref.label, "mean": ref.mean, "std": ref.std}
    )


def _paper_for(variant: Variant, model: ModelConfig, train: TrainConfig) -> dict | None:
    if variant.protocol == TRANSFER:  # Table V's rows change the data and the start, not the model
        return _paper_dict(variant.paper)
    ref = reference_row(variant.protocol, model.ablation, model.head, train.task_weighting)
    if ref is not None and train.task_weighting == "manual" and set(train.manual_weights) != {1.0}:
        ref = None  # the paper's manual row uses equal weights
    if ref is None:
        return None
    if variant.paper is not None and variant.paper.mean == ref.mean:
        ref = variant.paper  # same numbers, labelled as in this row's own table
    return {"table": ref.table, "label": ref.label, "mean": ref.mean, "std": ref.std}


# Config fields added after runs were archived: at their default they stay out of the payload,
# so that those runs' fingerprints (and `--reuse` of their rows) stay valid; set, they enter it.
LATER_FIELDS = {
    "model_selection": "last",
    "rgb_augment": "none",
    "visual_content_dropout": 0.0,
    "text_dropout": 0.0,
    "tactile_input_scale": "linear",
    "visual_input_downscale": None,
}


def _payload_fields(cfg, leave_out: tuple[str, ...]) -> dict:
    """The config's fields as they enter a row's payload (see LATER_FIELDS)."""
    return {
        k: x
        for k, x in dataclasses.asdict(cfg).items()
        if k not in leave_out and not (k in LATER_FIELDS and x == LATER_FIELDS[k])
    }


def plan_rows(
    options: Options,
    rows: tuple[Variant, ...],
    data: DataIdentity,
    seeds: list[int],
    out: Path,
    single: bool,
) -> list[RowPlan]:
    """Each row's configs, payload and fingerprint; needs only what identifies the dataset, so
    that finished runs can be planned again from their records (experiments.combine_runs)."""
    base_model, base_train = base_configs(options, data.text_dim)
    plans = []
    for v in rows:
        model = dataclasses.replace(base_model, **v.model_changes())
        train = dataclasses.replace(base_train, **v.train_changes())
        payload = {
            "protocol": v.protocol,
            **cross_validation.payload_entry(v.protocol, options.cv_folds),
            "seeds": seeds,
            "ood": options.ood,
            "model": _payload_fields(model, EXECUTION_FIELDS),
            "train": _payload_fields(train, ()),
            "scan_steps": options.scan_steps,
            "dataset_manifest_sha256": data.manifest_sha256,
            "flow_key": data.flow_key,
            # the encoder's content, not its name or folder (data_prep.describe_text_source)
            "text": {k: x for k, x in data.text_source.items() if k != "encoder"},
        }
        if v.protocol == TRANSFER:
            payload["transfer"] = {
                "sources": list(v.sources),
                "init": v.init,
                "pretrained": transfer.pretrained_identity(options.pretrained)
                if v.init == "pretrained"
                else None,
            }
        plans.append(
            RowPlan(
                v,
                model,
                train,
                _paper_for(v, model, train),
                payload,
                fingerprint(payload),
                out if single else out / v.key,
            )
        )
    return plans


def _check_resume(config_path: Path, plans: list[RowPlan]) -> None:
    old = read_json(config_path).get("rows", {})
    for p in plans:
        before = old.get(p.variant.key)
        if before is None or before["fingerprint"] == p.fingerprint:
            continue
        raise ValueError(
            f"--resume: row {p.variant.key!r} of {config_path.parent} was started with other "
            f"settings ({payload_differences(before['payload'], p.payload)}); "
            "resume with the original options, or start afresh with --overwrite"
        )


def _finished_row(p: RowPlan, options: Options) -> dict | None:
    """A finished row with p's fingerprint: p's own folder under --resume, else one of the --reuse
    run folders, whose row files are then copied into p's folder (checkpoints are not)."""
    own = p.folder / "row_result.json"
    if options.resume and own.exists():
        done = read_json(own)
        if done.get("complete") and done.get("fingerprint") == p.fingerprint:
            log(f"[{p.variant.key}] already finished: reusing {own}")
            return done
    found = find_finished_row(p.fingerprint, options.reuse, exclude=p.folder)
    if found is None:
        return None
    run, folder, done = found
    log(f"[{p.variant.key}] the same row finished in {folder}: reusing it (--reuse)")
    return adopt_row(run, folder, done, p.folder)


def run_row(
    p: RowPlan,
    data: PreparedData,
    inputs: StepInputs,
    seeds: list[int],
    options: Options,
    controls: Controls,
    timer: PhaseTimer,
) -> dict:
    """Train and test one row for all seeds (resuming where a checkpoint exists)."""
    done = _finished_row(p, options)
    if done is not None:
        # Same fingerprint, same training; the names and the paper's reference row are the
        # current table's (a finished row may be shared, e.g. Table IV's "ours" and Table II's
        # held-out row).
        done = {**done, "key": p.variant.key, "label": p.variant.label, "paper": p.paper}
        return transfer.id_row(done, p.variant) if p.variant.protocol == TRANSFER else done
    # Under the object-level CV, one model per seed and fold on the seed axis: the training loop's
    # seeds are then the models (experiments.cross_validation).
    split_seeds, folds = seeds, p.payload.get("cv_folds")
    seeds = cross_validation.model_seeds(split_seeds, folds)
    init_variables, extra_tests = None, {}
    if p.variant.protocol == TRANSFER:
        splits = transfer.row_splits(data.loaded, p.variant.sources, seeds)
        extra_tests["ood"] = [transfer.ood_split(data.loaded, s) for s in splits]
        if p.variant.init == "pretrained":
            init_variables = transfer.pretrained_variables(options.pretrained, seeds, p.model)
    else:
        splits = cross_validation.row_splits(
            data.loaded, p.variant.protocol, seeds, options.ood, folds
        )
    plan = plan_epochs(data.host, [s.train for s in splits], p.train, options.scan_steps)
    val_cap = options.val_windows_per_episode
    if val_cap is None:
        val_cap = min(p.train.windows_per_episode or DEFAULT_VAL_CAP, DEFAULT_VAL_CAP)
    if not options.resume:
        # Only orphans can be here (an existing run is refused or deleted before this point).
        shutil.rmtree(p.folder / "checkpoints", ignore_errors=True)
    log(
        f"[{p.variant.key}] {p.variant.label}: {len(seeds)} seeds x {p.train.epochs} epochs x "
        f"{plan.steps_per_epoch} steps of {p.train.batch_size} windows "
        f"(train windows per seed and epoch: {list(plan.windows_per_seed)})"
    )
    step_model, dataset = inputs(p.model, p.train)
    t0 = time.monotonic()
    with timer("train"):
        result = train_seeds(
            dataset=dataset,
            host=data.host,
            seeds=seeds,
            splits=splits,
            model_cfg=step_model,
            train_cfg=p.train,
            plan=plan,
            checkpoint_dir=p.folder / "checkpoints",
            resume=options.resume,
            fingerprint=p.fingerprint,
            controls=controls,
            val_cap=val_cap,
            eval_batch=options.eval_batch_size,
            seed_loop=options.seed_loop,
            label=f"train {p.variant.key}",
            log=log,
            init_variables=init_variables,
        )
    train_s = time.monotonic() - t0
    timer.seconds["train: init"] = timer.seconds.get("train: init", 0.0) + result.seconds["init"]
    timer.seconds["train: first chunk (compile)"] = (
        timer.seconds.get("train: first chunk (compile)", 0.0) + result.seconds["first chunk"]
    )
    t0 = time.monotonic()
    with timer("test evaluation"):
        eval_fn = evaluation_step(step_model, len(seeds), options.seed_loop)
        rows, preds, stacked = evaluate(
            eval_fn,
            result.states,
            dataset,
            data.host,
            [s.test for s in splits],
            options.eval_batch_size,
            progress=controls.progress,
            desc=f"test {p.variant.key}",
        )
    test_s = time.monotonic() - t0
    with timer("outputs"):
        write_seed_outputs(
            p.folder,
            p.variant,
            seeds,
            splits,
            rows,
            preds,
            stacked,
            result.history,
            data,
            plan.steps_per_epoch,
            result.selected_epochs,
        )
        plots.training_curves(
            result.history,
            p.folder / "training_curves.png",
            f"{p.variant.label}: {len(seeds)} seeds",
        )
        row = row_result(p, seeds, rows, train_s, test_s)
        if folds:  # each seed's metrics from the pooled test windows of its folds
            row = cross_validation.pooled_row(row, split_seeds, folds, preds, stacked, data.host)
    for name, test_splits in extra_tests.items():  # Table V's OOD episodes, same models
        with timer(f"test evaluation ({name})"):
            x_rows, x_preds, x_stacked = evaluate(
                eval_fn,
                result.states,
                dataset,
                data.host,
                [s.test for s in test_splits],
                options.eval_batch_size,
                progress=controls.progress,
                desc=f"test {p.variant.key} ({name})",
            )
        with timer("outputs"):
            write_seed_outputs(
                p.folder / name, p.variant, seeds, test_splits, x_rows, x_preds, x_stacked,
                result.history, data, plan.steps_per_epoch, result.selected_epochs,
            )
            extra = row_result(p, seeds, x_rows, 0.0, time.monotonic() - t0)
            row.setdefault("additional_rows", []).append(
                transfer.ood_row(extra, p.variant, name)
            )
    row = transfer.id_row(row, p.variant) if p.variant.protocol == TRANSFER else row
    with timer("outputs"):
        write_json(p.folder / "row_result.json", row)
    return row


def run_script(
    spec: ScriptSpec,
    rows_for: Callable[[Options], tuple[Variant, ...]],
    argv: list[str] | None = None,
    extras: Callable[[Options, PreparedData, list[int]], dict] | None = None,
    report: Callable[[dict], str] | None = None,
) -> int:
    """Parse argv, run every row, write the outputs, print the table; returns the exit code.

    extras: computed once every row has finished, its entries join results.json (the ladder's
    probe of the same splits); report: a text printed after the table, from results.json.
    """
    return run_options(spec, rows_for, parse_options(argv, spec), extras, report)


def run_options(
    spec: ScriptSpec,
    rows_for: Callable[[Options], tuple[Variant, ...]],
    options: Options,
    extras: Callable[[Options, PreparedData, list[int]], dict] | None = None,
    report: Callable[[dict], str] | None = None,
) -> int:
    """`run_script` with its options already parsed (`cli.parse_options`, which needs no JAX:
    the scripts parse first, so that `--help` and bad options answer before this module loads)."""
    spec = cross_validation.script_spec(spec, options.cv_folds)
    timer = PhaseTimer()
    deadline = None if options.time_budget_s is None else timer.start + options.time_budget_s
    controls = Controls(
        deadline=deadline,
        stop_after_epoch=options.stop_after_epoch,
        stop_after_steps=options.stop_after_steps,
        checkpoint_interval_s=options.checkpoint_interval_s,
        progress=options.progress,
    )
    if options.compile_cache:
        enable_compilation_cache()
    out = options.out
    config_path = out / "config.json"
    if config_path.exists() and not options.resume:
        if not options.overwrite:
            log(
                f"error: {out} already holds a run; pass --resume to continue or reuse it, "
                "or --overwrite to start over"
            )
            return 2
        remove_run(out)
    try:
        rows = rows_for(options)
    except ValueError as error:
        log(f"error: {error}")
        return 2
    try:
        data = prepare_data(
            options.data,
            timer,
            describer=options.describer,
            encoder=options.encoder,
            flow_processes=options.flow_processes,
            progress=options.progress,
            log=log,
        )
    except DatasetError as error:
        where = options.data if options.data is not None else "the default dataset"
        log(f"error: {where} is not a valid dataset ({len(error.problems)} problem(s)):")
        for problem in error.problems:
            log(f"  {problem}")
        return 1
    seeds = list(range(options.first_seed, options.first_seed + options.seeds))
    single = not spec.multi_row
    try:
        plans = plan_rows(options, rows, data.identity(), seeds, out, single)
        if options.resume and config_path.exists():
            _check_resume(config_path, plans)
    except ValueError as error:
        log(f"error: {error}")
        return 2
    device = device_info()
    config = run_config(spec.name, options.argv, options, data.describe(), seeds, device, plans)
    if options.resume and config_path.exists():
        old = read_json(config_path)
        config["created"] = old.get("created", config["created"])
        config["invocations"] = old.get("invocations", [])
    config.setdefault("invocations", []).append(
        {"argv": list(options.argv), "at": utc_now(), "device": device["label"]}
    )
    write_json(config_path, config)
    with timer("outputs"):
        plots.label_distributions(
            data.loaded.objects,
            data.loaded.ontology,
            out / "label_distributions.png",
            f"{data.kind} dataset: label distributions, fixed boundaries",
        )
    inputs = StepInputs(
        data.loaded.windows, len(cross_validation.model_seeds(seeds, options.cv_folds))
    )
    rows_done: list[dict] = []
    try:
        for p in plans:
            row = run_row(p, data, inputs, seeds, options, controls, timer)
            # a Table V training is tested twice (ID, OOD): one table row each
            extra = row.pop("additional_rows", [])
            rows_done += [row, *extra]
    except RunIncomplete as stop:
        results = results_summary(spec, options, data, rows_done, timer, False, device, str(stop))
        write_json(out / "results.json", results)
        write_json(out / "phases.json", phases_log(out, timer))
        log(
            f"run incomplete: {stop} (row {p.variant.key!r}, epoch {stop.epoch + 1}, "
            f"step {stop.step}). Checkpoints are in {p.folder / 'checkpoints'}; run the same "
            "command with --resume to continue."
        )
        return INCOMPLETE_EXIT_CODE
    results = results_summary(spec, options, data, rows_done, timer, True, device)
    if extras is not None:
        with timer("extras"):
            results.update(extras(options, data, seeds))
    invocations = phases_log(out, timer)
    results["invocations"] = len(invocations)
    results["wall_time_all_invocations_s"] = sum(i["total_s"] for i in invocations)
    write_json(out / "results.json", results)
    md = table_markdown(spec, results)
    if report is not None:
        md += "\n" + report(results) + "\n"
    print(md)
    write_text(out / "table.md", md)
    write_json(out / "phases.json", invocations)
    print(summary_text(results))
    return 0
