"""The grasping experiment's steps (experiments/grasping.py is its command line).

Training and evaluation of each method are resumable units: a method's `train.json` is written
when its training is complete (the checkpoints in `<method>/checkpoints` let an interrupted one
continue), and its trials are appended batch by batch to `<method>/trials_<condition>.json`
(written atomically), so an interrupted evaluation restarts at its first missing batch.

With a predictor run (`Options.predictor`), ours is also evaluated with condition "pred": the
streaming predictor in the loop (`closed_loop.PredictorPerception`, the paper's deployment loop)
tells the policy its voted properties, on the same trial keys as "gt" (paired), and each trial
records the predictor's final voted classes (`pred_mass_class`, `pred_stiffness_bin`,
`pred_friction_class`, `pred_n_votes`) for its in-loop accuracy.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from experiments.default_data import enable_compilation_cache, ensure_dataset
from experiments.run_record import (
    device_info,
    read_json,
    sha256_file,
    source_revision,
    utc_now,
    write_json,
    write_text,
)

METHODS = ("phys", "act", "vitacformer")
DEFAULT_TRIALS = {"tiny": 1, "cpu": 2, "paper": 20}
DEFAULT_EPOCHS = {"tiny": 2, "cpu": 10, "paper": 10}
ROBOT_DEFAULT = "robot-default-v1"
VAL_FRACTION = 0.2
EVAL_SEED = 1000  # trial keys: fold_in(fold_in(key(EVAL_SEED), object index), trial)
# Validation scenes (choosing a setting in closed loop, policy_sweep.py): the same objects placed
# and approached by other keys than the reported trials'.
VAL_SCENES_SEED = 2000
GPU_BATCH = 256


@dataclasses.dataclass(frozen=True)
class Options:
    data: Path | None
    preset: str | None
    out: Path
    methods: tuple[str, ...]
    seeds: list[int]
    trials_per_object: int | None
    steps: int | None
    max_objects: int | None
    hold_s: float | None
    batch: int | None
    resume: bool
    progress: bool
    predictor: Path | None = None  # a predictor run folder: also evaluate ours with "pred"
    # A dataset folder whose ontology.json classes the robot objects' labels (the policy's token,
    # the GT condition, the report) instead of the robot dataset's own; with a predictor, the
    # ontology of the predictor's training data, so that its classes mean what the token means.
    ontology: Path | None = None
    encoder: Path | None = None  # the predictor's text encoder folder (None: the bundled one)
    # Also evaluate ours told the reversed properties (mass 2-m, bin 9-b, friction 2-f) on the
    # same scenes: a control of whether the policy's grip follows its property token at all.
    reversed_control: bool = False
    # Where the predictor-in-the-loop's flow runs: "host" (OpenCV, the training data's flow) or
    # "device" (vitacphys_jax.farneback inside the compiled loop; equal to float32 rounding).
    flow_backend: str = "host"
    # The trials' base key (EVAL_SEED: the reported trials; VAL_SCENES_SEED: validation scenes,
    # written to trials_CONDITION_scenesSEED.json beside them).
    eval_seed: int = EVAL_SEED


def _log(options: Options, text: str) -> None:
    if options.progress:
        print(text, flush=True)


def object_specs(episodes, catalogue_seed: int = 0) -> dict:
    """{object_id: ObjectSpec} of the dataset's objects from the lab's robot object set,
    checked against objects.csv's simulated truth (a dataset of another catalogue is refused)."""
    from data_pipeline.dataset_format import DatasetError, Problem, read_objects_table
    from vitacphys_jax.sim import robot_objects

    specs = {s.object_id: s for s in robot_objects.robot_objects(catalogue_seed)}
    rows = {r["object_id"]: r for r in read_objects_table(episodes.dataset_dir)}
    problems = []
    for obj in episodes.objects.object_id:
        spec, row = specs.get(obj), rows[obj]
        if spec is None:
            problems.append(Problem("objects.csv", "object_id", f"{obj!r}: not a robot object"))
        elif row.get("sim_mass_g") is not None and abs(
            float(row["sim_mass_g"]) - 1000 * spec.mass_kg
        ) > 1e-3 * max(1.0, float(row["sim_mass_g"])):
            problems.append(
                Problem(
                    "objects.csv",
                    "sim_mass_g",
                    f"{obj!r}: {row['sim_mass_g']} g, the lab's object has "
                    f"{1000 * spec.mass_kg:.2f} g (a dataset of another catalogue seed?)",
                )
            )
    if problems:
        raise DatasetError(problems)
    return {obj: specs[obj] for obj in episodes.objects.object_id}


def hold_from_length(n_frames: int) -> float:
    """The required hold (s) of teleoperation trials of n_frames frames (`teleop.trial_frames`)."""
    from vitacphys_jax.sim import teleop

    return (n_frames - teleop.LEAD_FRAMES) / 30.0


def demonstrations(data_dir, ontology_dir=None):
    """(episodes, train_idx, val_idx, data_fp) of a robot dataset: its episodes with the labels
    classed by `ontology_dir`'s ontology.json (None: the dataset's own), the split of the clean ID
    demonstrations (VAL_FRACTION to validation), and the fingerprint of what a policy trains on
    (the manifest's digest, and the ontology's where it is not the dataset's own: other property
    indices are another training)."""
    from data_pipeline import policy_data
    from data_pipeline.ontology import ONTOLOGY_FILE, read_ontology

    ontology = None if ontology_dir is None else read_ontology(ontology_dir)
    episodes = policy_data.read_policy_episodes(data_dir, ontology)
    train_idx, val_idx = policy_data.split_demonstrations(episodes, VAL_FRACTION, seed=0)
    manifest = Path(data_dir) / "manifest.json"
    data_fp = sha256_file(manifest)[:16] if manifest.exists() else "none"
    if ontology_dir is not None:
        data_fp += f"+ontology:{sha256_file(Path(ontology_dir) / ONTOLOGY_FILE)[:16]}"
    return episodes, train_idx, val_idx, data_fp


def train_method(
    options, preset, method, data, val, data_fp, log, *, folder=None, model=None, train=None
) -> dict:
    """Train (or resume, or reload) one method's seeds; returns per-seed controller variables
    and the training record. folder: where its checkpoints and train.json go (default
    options.out / method); model, train: PolicyConfig and PolicyTrainConfig fields to replace
    (a hyper-parameter sweep's value)."""
    from vitacphys_jax import training_loop
    from vitacphys_jax.policy import config as pcfg
    from vitacphys_jax.policy import training

    cfg = pcfg.policy_preset(preset, method=method, **(model or {}))
    overrides = {} if options.steps is None else {"steps": options.steps}
    if options.steps is not None:
        warm = pcfg.policy_train_preset(preset).warmup_steps
        overrides["warmup_steps"] = min(warm, options.steps // 10)
    tc = pcfg.policy_train_preset(preset, **{**overrides, **(train or {})})
    folder = options.out / method if folder is None else folder
    record_path = folder / "train.json"
    done = options.resume and record_path.exists()
    t0 = time.time()
    last = [t0]

    def on_chunk(position, metrics):
        if time.time() - last[0] > 30:
            last[0] = time.time()
            log(
                f"  {method}: step {position.step}/{tc.steps}, loss "
                f"{float(np.mean(metrics['loss'])):.4f} ({time.time() - t0:.0f} s)"
            )

    fingerprint = f"{method}:{data_fp}:{cfg}:{tc}:{options.seeds}"
    result = training.fit(
        data,
        val,
        cfg,
        tc,
        options.seeds,
        folder / "checkpoints",
        epochs=DEFAULT_EPOCHS[preset],
        resume=options.resume,
        controls=training_loop.Controls(),
        on_chunk=on_chunk,
        fingerprint=fingerprint,
    )
    record = {
        "method": method,
        "policy_config": dataclasses.asdict(cfg),
        "train_config": dataclasses.asdict(tc),
        "seeds": options.seeds,
        "history": result.history,
        "selected_epochs": result.selected_epochs,
        "train_s": time.time() - t0 if not done else read_json(record_path)["train_s"],
        "seconds": result.seconds,
    }
    if not done:
        write_json(record_path, record)
    variables = [training.seed_variables(result, i) for i in range(len(options.seeds))]
    return {"config": cfg, "train_config": tc, "variables": variables, "record": record}


def trial_plan(object_ids, trials_per_object: int, eval_seed: int = EVAL_SEED):
    """(object index, trial) pairs in evaluation order and their keys (same for every method)."""
    import jax

    plan = [(o, j) for o in range(len(object_ids)) for j in range(trials_per_object)]
    base = jax.random.key(eval_seed)
    keys = [jax.random.fold_in(jax.random.fold_in(base, o), j) for o, j in plan]
    return plan, keys


# The predictor's final voted estimate per trial: closed-loop summary field -> trials field.
PRED_FIELDS = {
    "perception/voted_mass_class": "pred_mass_class",
    "perception/voted_stiffness_bin": "pred_stiffness_bin",
    "perception/voted_friction_class": "pred_friction_class",
    "perception/n_votes": "pred_n_votes",
}


def predictor_text(run_dir: Path, model_cfg, episodes, object_ids, encoder=None):
    """Per object, the pre-contact text features `(257, D)` float16 and mask `(257,)` bool the
    predictor reads, and a record of where they came from.

    The simulated loop has no describer inside it, so each object gets the description of its
    first recorded demonstration in the dataset (the dataset's text cache, with the describer
    the run was trained with), computed before the trials as a rig computes it once before
    contact. The "scene" describer writes from the object's category and appearance only (the
    episode id only varies the phrasing; it reads no frames), so this is the text the model saw
    in training for that object. encoder: the sentence-transformers folder (None: the bundled
    all-MiniLM-L6-v2); its weights and settings must be those the run recorded.

    A model that reads text is never given zeros in place of its prior: that is an input it
    never saw in training (with the modality dropout of the presets, one it saw only as noise),
    and the loop would measure a crippled predictor. A missing or different encoder, or
    features of another width, raise ValueError naming the run and what to pass instead.
    """
    from data_pipeline.text_cache import encoder_fingerprint, ensure_text_features
    from vitacphys_jax.deploy import predictor_stream as ps

    if not model_cfg.uses_text:
        zeros = {o: ps.no_text(model_cfg.text_dim) for o in object_ids}
        return zeros, {"source": "none (the model reads no text)"}
    run_config = read_json(Path(run_dir) / "config.json")
    text = run_config.get("dataset", {}).get("text", {})
    describer = text.get("describer", "scene")
    where = "the bundled all-MiniLM-L6-v2" if encoder is None else f"--encoder {encoder}"
    try:
        ours = encoder_fingerprint(encoder)
    except (OSError, ValueError) as err:
        raise ValueError(
            f"--predictor {run_dir}: its model reads the text prior, and {where} cannot be read "
            f"({err}); pass --encoder with the sentence-transformers folder the run used "
            f"({text.get('encoder')!r})"
        ) from err
    ours.pop("encoder")
    recorded = text.get("encoder_fingerprint")
    if recorded is not None and recorded != ours:
        raise ValueError(
            f"--predictor {run_dir}: trained on text features of {text.get('encoder')!r} "
            f"(weights sha256 {recorded.get('weights_sha256', '?')[:12]}), but {where} has "
            f"weights sha256 {ours['weights_sha256'][:12]}; pass --encoder with the run's encoder"
        )
    if ours["dim"] != model_cfg.text_dim:  # before describing and encoding anything
        raise ValueError(
            f"--predictor {run_dir}: {where} gives features {ours['dim']} wide, the model reads "
            f"{model_cfg.text_dim}"
        )
    first = {}
    for e, obj in zip(episodes.episode_id, episodes.object_id):
        first.setdefault(obj, e)
    ids = [first[o] for o in object_ids]
    features, mask = ensure_text_features(
        episodes.dataset_dir, ids, describer=describer, encoder_dir=encoder, progress=False
    )
    out = {o: (features[i].astype(np.float16), mask[i]) for i, o in enumerate(object_ids)}
    record = {
        "source": "each object's first demonstration's pre-contact description",
        "describer": describer,
        "encoder": text.get("encoder"),
        "episodes": ids,
    }
    return out, record


def check_predictor_ontology(run_dir: Path, ontology, ontology_dir: Path | None) -> None:
    """Refuse a predictor whose classes are of another ontology than the policy's token.

    The predictor's mass and friction classes and its stiffness bins are those of its training
    data's ontology.json (the transfer dataset inherits the human dataset's), while a robot
    dataset's own ontology is fitted on its 52 objects: the same class index can mean another
    range of grams or friction coefficients. The recorded training-data folder is compared by
    value where it is present; where it is not (the run was copied from another machine), the
    caller must name the ontology with `--ontology` (ValueError otherwise).
    """
    from data_pipeline.ontology import ONTOLOGY_FILE, read_ontology

    recorded = read_json(Path(run_dir) / "config.json").get("dataset", {}).get("dir")
    folder = Path(recorded) if recorded else None
    if folder is not None and (folder / ONTOLOGY_FILE).is_file():
        theirs = read_ontology(folder, check_objects=False)
        if theirs != ontology:
            used = ontology_dir if ontology_dir is not None else "the robot dataset"
            raise ValueError(
                f"--predictor {run_dir}: its classes are those of {folder / ONTOLOGY_FILE}, not "
                f"of the ontology the policy's token uses here ({used}); pass --ontology {folder}"
            )
    elif ontology_dir is None:
        raise ValueError(
            f"--predictor {run_dir}: its training data ({recorded}) is not here to check that "
            "the predictor's classes and the policy's token share one ontology; pass --ontology "
            "with that dataset folder (or a copy of it)"
        )


def load_loop_predictor(options, episodes, object_ids, log) -> dict:
    """The predictor of `options.predictor` (seed 0) as the closed loop's perception: {"perceive",
    "variables", "text" {object_id: (features, mask)}, "record" (for config.json)}."""
    from vitacphys_jax.deploy import predictor_stream as ps
    from vitacphys_jax.inference import load_predictor
    from vitacphys_jax.policy import closed_loop

    predict, variables, model_cfg, info = load_predictor(options.predictor)
    check_predictor_ontology(options.predictor, episodes.ontology, options.ontology)
    stream = ps.StreamConfig.from_ontology(episodes.ontology, flow_backend=options.flow_backend)
    text, text_record = predictor_text(
        options.predictor, model_cfg, episodes, object_ids, options.encoder
    )
    log(f"  predictor text prior: {text_record['source']}")
    record = {
        "run": Path(options.predictor).name,
        "row": info["row"],
        "seed": info["seed"],
        "epoch": info["epoch"],
        "text": text_record,
        "flow_backend": options.flow_backend,
    }
    return {
        "perceive": closed_loop.PredictorPerception(predict, stream),
        "variables": variables,
        "text": text,
        "record": record,
    }


def evaluate(
    options, method, condition, trained, episodes, specs, object_ids, hold_s, log, perception=None
):
    """Closed-loop trials of every seed of a method; {"seed", "object_id", "trial", "ood",
    "outcome", "gbar", "gbar_n", "held_s", "max_compression_mm", "dropped", "over_force"} and,
    with a perception (`load_loop_predictor`), the predictor's final votes (`PRED_FIELDS`)."""
    import jax
    import jax.numpy as jnp

    from vitacphys_jax.policy import closed_loop, controller
    from vitacphys_jax.sim import presets

    scenes = "" if options.eval_seed == EVAL_SEED else f"_scenes{options.eval_seed}"
    path = options.out / method / f"trials_{condition}{scenes}.json"
    trials = read_json(path) if options.resume and path.exists() else {"batches": []}
    if (
        perception is not None
        and trials.get("predictor", perception["record"]) != perception["record"]
    ):
        log(f"  {path.name}: trials of another predictor; evaluating again")
        trials = {"batches": []}
    # Trials told other property indices (another ontology) are other trials.
    ontology = episodes.ontology.to_dict()
    if trials.get("ontology", ontology) != ontology:
        log(f"  {path.name}: trials under another ontology; evaluating again")
        trials = {"batches": []}
    if trials.get("complete"):
        return trials
    trials["ontology"] = ontology
    if perception is not None:
        trials["predictor"] = perception["record"]
    ccfg = controller.ControllerConfig(trained["config"])
    act = controller.PolicyAct(ccfg)
    loop = closed_loop.LoopConfig(hold_s=hold_s)
    plan, keys = trial_plan(object_ids, options.trials_per_object, options.eval_seed)
    on_cpu = jax.default_backend() == "cpu"
    batch = options.batch or (presets.CPU_BATCH_LIMIT // 2 if on_cpu else GPU_BATCH)
    batch = min(batch, presets.CPU_BATCH_LIMIT) if on_cpu else batch
    batch = min(batch, len(plan))
    props = episodes.objects.props
    units = [(s, b) for s in range(len(options.seeds)) for b in range(0, len(plan), batch)]
    t0 = time.time()
    for u, (s, start) in enumerate(units):
        if u < len(trials["batches"]):
            continue
        part = plan[start : start + batch]
        n = len(part)
        # Pad to a fixed batch so that one program serves every call.
        padded = part + [part[0]] * (batch - n)
        obj_idx = [o for o, _ in padded]
        belief = np.stack([props[episodes.objects.index(object_ids[o])] for o in obj_idx])
        if condition == "none":
            belief = np.zeros_like(belief)
        elif condition == "reversed":
            belief = np.array([2, 9, 2], np.int32) - belief
        with_perception = {}
        if perception is not None:
            text = [perception["text"][object_ids[o]] for o in obj_idx]
            with_perception = {
                "perceive": perception["perceive"],
                "perception_states": perception["perceive"].init(
                    np.stack([t for t, _ in text]), np.stack([m for _, m in text])
                ),
                "perception_variables": perception["variables"],
            }
        out = closed_loop.simulate(
            loop,
            act,
            controller.init(ccfg),
            trained["variables"][s],
            [specs[object_ids[o]] for o in obj_idx],
            belief,
            jnp.stack(keys[start : start + batch] + [keys[start]] * (batch - n)),
            **with_perception,
        )
        summ = {k: np.asarray(v)[:n] for k, v in out["summary"].items()}
        summ.update({PRED_FIELDS[k]: summ.pop(k) for k in list(summ) if k in PRED_FIELDS})
        trials["batches"].append(
            {
                "seed": options.seeds[s],
                "object_id": [object_ids[o] for o, _ in part],
                "trial": [j for _, j in part],
                "ood": [episodes.objects.is_ood(object_ids[o]) for o, _ in part],
                **{
                    k: summ[k].tolist()
                    for k in (
                        "outcome",
                        "gbar",
                        "gbar_n",
                        "held_s",
                        "max_compression_mm",
                        "dropped",
                        "over_force",
                        *PRED_FIELDS.values(),
                    )
                    if k in summ
                },
            }
        )
        write_json(path, trials)
        log(
            f"  {method} ({condition}): {u + 1}/{len(units)} batches of {batch} trials "
            f"({time.time() - t0:.0f} s)"
        )
    trials["complete"] = True
    trials["eval_s"] = time.time() - t0 + trials.get("eval_s", 0.0)
    write_json(path, trials)
    return trials


def flatten_trials(trials: dict) -> dict[str, np.ndarray]:
    """The batches of a trials file as one array per field."""
    keys = [k for k in trials["batches"][0] if k != "seed"] if trials["batches"] else []
    out = {k: np.concatenate([np.asarray(b[k]) for b in trials["batches"]]) for k in keys}
    out["seed"] = np.concatenate(
        [np.full(len(b["object_id"]), b["seed"]) for b in trials["batches"]]
    )
    return out


def run(options: Options) -> dict:
    import jax

    from data_pipeline import policy_data
    from experiments import grasping_report

    enable_compilation_cache()
    on_gpu = jax.default_backend() == "gpu"
    preset = options.preset or ("paper" if on_gpu else "cpu")
    trials_per_object = options.trials_per_object or DEFAULT_TRIALS[preset]
    options = dataclasses.replace(options, preset=preset, trials_per_object=trials_per_object)
    log = lambda text: _log(options, text)
    data_dir = options.data
    if data_dir is None:
        data_dir, _, _ = ensure_dataset(ROBOT_DEFAULT, "robot-default", options.progress, log)
    options.out.mkdir(parents=True, exist_ok=True)

    from data_pipeline.ontology import ONTOLOGY_FILE

    episodes, train_idx, val_idx, data_fp = demonstrations(data_dir, options.ontology)
    specs = object_specs(episodes)
    hold_s = options.hold_s or hold_from_length(int(episodes.length.max()))
    object_ids = list(episodes.objects.object_id)[: options.max_objects]
    if options.predictor is not None and "phys" not in options.methods:
        raise ValueError("--predictor evaluates ours (method phys): include it in --methods")
    predictor = (
        load_loop_predictor(options, episodes, object_ids, log)
        if options.predictor is not None
        else None
    )
    config = {
        "script": "grasping",
        "created": utc_now(),
        "preset": preset,
        "data": {"dir_name": Path(data_dir).name, "manifest_sha256": data_fp},
        "ontology": "robot dataset's own"
        if options.ontology is None
        else f"{options.ontology.name}/{ONTOLOGY_FILE}",
        "methods": list(options.methods),
        "seeds": options.seeds,
        "trials_per_object": trials_per_object,
        "hold_s": hold_s,
        "n_train": len(train_idx),
        "n_val": len(val_idx),
        "n_objects": len(object_ids),
        "device": device_info(),
        "source": source_revision(),
    }
    if predictor is not None:
        config["predictor"] = predictor["record"]
    write_json(options.out / "config.json", config)
    log(
        f"grasping ({preset}): {len(train_idx)} training and {len(val_idx)} validation "
        f"demonstrations, {len(object_ids)} objects x {trials_per_object} trials, hold {hold_s} s"
    )
    tactile = "vitacformer" in options.methods
    t0 = time.time()
    data = policy_data.load_policy_data(data_dir, episodes, train_idx, tactile=tactile)
    # With one demonstration per object (robot-tiny) there is nothing to validate on: the last
    # period's parameters are used.
    val = (
        policy_data.load_policy_data(data_dir, episodes, val_idx, tactile=tactile)
        if len(val_idx)
        else None
    )
    log(f"loaded the demonstrations in {time.time() - t0:.0f} s")
    trained, trials = {}, {}
    for method in options.methods:
        log(f"training {method}")
        trained[method] = train_method(options, preset, method, data, val, data_fp, log)
    del data, val
    for method in options.methods:
        condition = "gt" if method == "phys" else "none"
        log(f"closed-loop evaluation of {method} ({condition})")
        raw = evaluate(
            options, method, condition, trained[method], episodes, specs, object_ids, hold_s, log
        )
        trials[(method, condition)] = {**flatten_trials(raw), "eval_s": raw["eval_s"]}
    if predictor is not None:
        log("closed-loop evaluation of phys (pred): the predictor in the loop")
        raw = evaluate(
            options,
            "phys",
            "pred",
            trained["phys"],
            episodes,
            specs,
            object_ids,
            hold_s,
            log,
            perception=predictor,
        )
        trials[("phys", "pred")] = {**flatten_trials(raw), "eval_s": raw["eval_s"]}
    if options.reversed_control and "phys" in trained:
        log("closed-loop evaluation of phys (reversed): the property-token control")
        raw = evaluate(
            options, "phys", "reversed", trained["phys"], episodes, specs, object_ids, hold_s, log
        )
        trials[("phys", "reversed")] = {**flatten_trials(raw), "eval_s": raw["eval_s"]}
    results = grasping_report.build(
        config, episodes, trials, {m: t["record"] for m, t in trained.items()}, object_ids
    )
    grasping_report.write_outputs(options.out, results, trials, episodes, trained)
    write_text(options.out / "table.md", results["table_md"])
    return results
