"""One hyper-parameter of the grasping policy swept on validation demonstrations (issue: the
paper gives no chunk size, KL weight, property noise or execution mode).

    python experiments/policy_sweep.py --data ROBOT_DIR --field chunk --values 10,20,30,60
        [--preset cpu] [--steps N] [--seeds 0] [--modes ensemble,open_loop] [--out DIR]

Ours (method phys) is trained once per value on the training split of the clean ID
demonstrations (the grasping experiment's split: `policy_data.split_demonstrations`, 20 % to
validation), everything else at the preset's settings, and each trained seed is scored on the
validation demonstrations by the executed-action L1 under each execution mode
(`vitacphys_jax.policy.offline_eval`: teacher forcing, the closed loop's executor; comparable
across chunk sizes, unlike the training loop's chunk-entry L1). The test objects' closed-loop
trials play no part, so the choice does not see them. `--field` is any numeric field of
`PolicyConfig` (chunk, kl_weight, latent_dim, ...) or `PolicyTrainConfig` (sigma_mass, ...;
`sigma_all` sets the three property-noise sigmas together). Each value trains in its own folder
and is resumable (`--resume`); outputs in DIR (default runs/policy-sweep-FIELD): sweep.json
(per value, mode and seed the score; the choice: the lowest mean), table.md and sweep.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from experiments.grasping_run import Options, demonstrations, train_method
from experiments.run_record import device_info, utc_now, write_json, write_text

SIGMA_FIELDS = ("sigma_mass", "sigma_stiffness", "sigma_friction")


def field_overrides(field: str, value) -> tuple[dict, dict]:
    """(PolicyConfig fields, PolicyTrainConfig fields) that set `field` to `value`."""
    from vitacphys_jax.policy.config import PolicyConfig, PolicyTrainConfig

    if field == "sigma_all":
        return {}, dict.fromkeys(SIGMA_FIELDS, float(value))
    for cls, side in ((PolicyConfig, 0), (PolicyTrainConfig, 1)):
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        if field in defaults:
            # the field's default says its type (bool is an int: not a swept number)
            kind = type(defaults[field])
            if kind not in (int, float):
                raise ValueError(f"--field {field!r}: not a numeric field ({kind.__name__})")
            pair = ({field: kind(value)}, {}) if side == 0 else ({}, {field: kind(value)})
            return pair
    raise ValueError(
        f"--field {field!r}: not a field of PolicyConfig or PolicyTrainConfig (nor sigma_all)"
    )


def executions(modes: list[str]):
    from vitacphys_jax.policy import ensemble

    return {m: ensemble.ExecutionConfig(m) for m in modes}


def sweep(
    options: Options, field: str, values: list, modes: list[str], data, val, data_fp, log,
    closed_loop=None,
):  # fmt: skip
    """{"rows": [{"value", "scores" {mode: [per seed]}, "mean" {mode}, "train_s"}], "choice"}.

    closed_loop: None, or `(trained, folder) -> rates` (`closed_loop_rates`): each value's
    closed-loop outcomes on validation scenes, kept as the row's "closed_loop", and the value
    with the highest clean-success rate as "closed_loop_choice"."""
    from vitacphys_jax.policy import offline_eval

    rows = []
    for value in values:
        model, train = field_overrides(field, value)
        value = next(iter({**model, **train}.values()))  # as the config holds it
        log(f"{field} = {value}: training ours")
        folder = options.out / f"{field}-{value}"
        trained = train_method(
            options, options.preset, "phys", data, val, data_fp, log,
            folder=folder, model=model, train=train,
        )  # fmt: skip
        scores = {}
        for mode, execution in executions(modes).items():
            score = offline_eval.make_executed_l1(
                trained["config"], trained["train_config"], execution
            )
            scores[mode] = [float(score(v, val)) for v in trained["variables"]]
        rows.append(
            {
                "value": value,
                "scores": scores,
                "mean": {m: float(np.mean(s)) for m, s in scores.items()},
                "train_s": trained["record"]["train_s"],
            }
        )
        log(f"  validation executed-action L1: {rows[-1]['mean']}")
        if closed_loop is not None:
            rows[-1]["closed_loop"] = closed_loop(trained, folder)
            log(f"  validation scenes, closed loop: {rows[-1]['closed_loop']}")
    best = min(((r["mean"][m], r["value"], m) for r in rows for m in modes), key=lambda x: x[0])
    result = {"rows": rows, "choice": {"value": best[1], "mode": best[2], "score": best[0]}}
    if closed_loop is not None:
        from experiments.paired import paired_difference

        # ties: the lower offline score
        top = max(rows, key=lambda r: (r["closed_loop"]["clean"], -min(r["mean"].values())))
        result["closed_loop_choice"] = {"value": top["value"], "clean": top["closed_loop"]["clean"]}
        for r in rows:
            if r is not top:  # same scenes for every value: paired per object
                r["closed_loop"]["choice_minus_this"] = paired_difference(
                    top["closed_loop"]["per_object"], r["closed_loop"]["per_object"],
                    "clean_success", higher_is_better=True,
                )  # fmt: skip
    return result


def closed_loop_rates(options: Options, episodes, trials_per_object: int, log):
    """`(trained, folder) -> {"n", "clean", "clean_low", "clean_high", "over_force", "failure",
    "per_object"}`: ours told the true properties grasps every ID object `trials_per_object` times
    on validation scenes (`grasping_run.VAL_SCENES_SEED`: other placements and approaches than
    the reported trials'; the OOD objects, test objects only, are left out), every seed pooled;
    the clean-success rate with its Wilson 95 % interval, and each object's (for paired
    differences between values, which grasp the same scenes). The trials are kept in
    FOLDER/trials_gt_scenesSEED.json (resumable)."""
    from experiments import grasping_run
    from vitacphys_jax.policy import grasp_metrics

    specs = grasping_run.object_specs(episodes)
    hold_s = grasping_run.hold_from_length(int(episodes.length.max()))
    ids = [o for o in episodes.objects.object_id if not episodes.objects.is_ood(o)]

    def rates(trained, folder):
        opts = dataclasses.replace(
            options, out=folder.parent, eval_seed=grasping_run.VAL_SCENES_SEED,
            trials_per_object=trials_per_object,
        )  # fmt: skip
        # evaluate writes to OUT/METHOD/: the value's folder stands in for the method's
        raw = grasping_run.evaluate(
            opts, folder.name, "gt", trained, episodes, specs, ids, hold_s, log
        )
        flat = grasping_run.flatten_trials(raw)
        outcome, objects = flat["outcome"], flat["object_id"]
        r = grasp_metrics.outcome_rates(outcome)["all"]
        clean = outcome == grasp_metrics.CLEAN
        return {
            "n": r.n,
            "clean": r.clean.rate,
            "clean_low": r.clean.low,
            "clean_high": r.clean.high,
            "over_force": r.over_force.rate,
            "failure": r.failure.rate,
            "per_object": {o: float(clean[objects == o].mean()) for o in sorted(set(objects))},
        }

    return rates


def table_markdown(field: str, result: dict, modes: list[str]) -> str:
    closed = "closed_loop_choice" in result
    head = f"| {field} | " + " | ".join(f"{m} (val L1)" for m in modes)
    if closed:
        head += " | clean success, validation scenes (95 % CI) | choice minus this (paired) |"
    else:
        head += " |"
    lines = [head + " train s |", "|---:|" + "---:|" * (len(modes) + 1 + 2 * closed)]
    for r in result["rows"]:
        cells = []
        for m in modes:
            s = r["scores"][m]
            spread = f" ± {np.std(s, ddof=1):.4f}" if len(s) > 1 else ""
            cells.append(f"{r['mean'][m]:.4f}{spread}")
        if closed:
            c = r["closed_loop"]
            cells.append(
                f"{c['clean']:.3f} [{c['clean_low']:.3f}, {c['clean_high']:.3f}] of {c['n']}"
            )
            d = c.get("choice_minus_this")
            cells.append(
                f"{d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}] over {d['objects']} "
                f"objects{', resolved' if d['resolved'] else ''}"
                if d
                else "(the choice)"
            )
        lines.append(f"| {r['value']} | " + " | ".join(cells) + f" | {r['train_s']:.0f} |")
    c = result["choice"]
    lines += [
        "",
        (
            f"Choice (lowest validation executed-action L1): {field} = {c['value']}, "
            f"execution {c['mode']} ({c['score']:.4f})."
        ),
    ]
    if closed:
        c = result["closed_loop_choice"]
        lines += [
            "",
            (
                f"Closed loop on validation scenes (highest clean success): {field} = "
                f"{c['value']} ({c['clean']:.3f}). Paired differences: per object, the choice's "
                "clean-success fraction minus the value's on the same scenes, mean and 95 % "
                "Student t interval over objects."
            ),
        ]
    return "\n".join(lines) + "\n"


def plot(field: str, result: dict, modes: list[str], path: Path) -> None:
    from experiments.plots import plt, save_figure

    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    x = [r["value"] for r in result["rows"]]
    for m in modes:
        mean = [r["mean"][m] for r in result["rows"]]
        ax.plot(x, mean, marker="o", label=m)
        for xv, r in zip(x, result["rows"]):
            ax.scatter([xv] * len(r["scores"][m]), r["scores"][m], s=8, alpha=0.5)
    ax.set_xlabel(field)
    ax.set_ylabel("validation executed-action L1 (normalised)")
    ax.set_title(f"ours: {field} on validation demonstrations")
    ax.legend(loc="upper left")
    if "closed_loop_choice" in result:
        rates = [r["closed_loop"] for r in result["rows"]]
        twin = ax.twinx()
        twin.errorbar(
            x, [c["clean"] for c in rates],
            yerr=[[c["clean"] - c["clean_low"] for c in rates],
                  [c["clean_high"] - c["clean"] for c in rates]],
            color="black", marker="s", capsize=3, label="clean success (validation scenes)",
        )  # fmt: skip
        twin.set_ylabel("clean success, validation scenes")
        twin.set_ylim(0, 1)
        twin.legend(loc="upper right")
    save_figure(fig, path)


def run(
    options: Options, field: str, values: list, modes: list[str], closed_loop_trials: int = 0
) -> dict:
    from data_pipeline import policy_data
    from experiments.default_data import enable_compilation_cache

    enable_compilation_cache()
    log = (lambda text: print(text, flush=True)) if options.progress else (lambda text: None)
    options.out.mkdir(parents=True, exist_ok=True)
    episodes, train_idx, val_idx, data_fp = demonstrations(options.data, options.ontology)
    if not len(val_idx):
        raise ValueError(f"{options.data}: no validation demonstration (one per object at most)")
    data = policy_data.load_policy_data(options.data, episodes, train_idx)
    val = policy_data.load_policy_data(options.data, episodes, val_idx)
    t0 = time.time()
    closed_loop = (
        closed_loop_rates(options, episodes, closed_loop_trials, log)
        if closed_loop_trials
        else None
    )
    result = sweep(options, field, values, modes, data, val, data_fp, log, closed_loop)
    result.update(
        {
            "script": "policy_sweep",
            "field": field,
            "modes": modes,
            "preset": options.preset,
            "seeds": options.seeds,
            "steps": options.steps,
            "data": {"dir_name": Path(options.data).name, "manifest_sha256": data_fp},
            "n_train": len(train_idx),
            "n_val": len(val_idx),
            "closed_loop_trials_per_object": closed_loop_trials,
            "device": device_info(),
            "finished": utc_now(),
            "wall_s": time.time() - t0,
        }
    )
    write_json(options.out / "sweep.json", result)
    write_text(options.out / "table.md", table_markdown(field, result, modes))
    plot(field, result, modes, options.out / "sweep.png")
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python experiments/policy_sweep.py", description=__doc__)
    p.add_argument("--data", type=Path, required=True, help="robot dataset folder")
    p.add_argument("--field", required=True, help="PolicyConfig / PolicyTrainConfig field")
    p.add_argument("--values", required=True, help="comma-separated values")
    p.add_argument("--modes", default="ensemble,open_loop", help="execution modes to score")
    p.add_argument("--preset", choices=("tiny", "cpu", "paper"), default=None)
    p.add_argument("--steps", type=int, help="training steps (default: the preset's)")
    p.add_argument("--seeds", default="0", help="comma-separated training seeds")
    p.add_argument(
        "--ontology",
        type=Path,
        metavar="DATA_DIR",
        help="class the objects' labels with DATA_DIR/ontology.json, as grasping.py --ontology",
    )
    p.add_argument(
        "--closed-loop-trials",
        type=int,
        default=0,
        metavar="N",
        help="also grasp every ID object N times in closed loop on validation scenes (other "
        "placements and approaches than the reported trials') and report the clean-success rate",
    )
    p.add_argument("--out", type=Path)
    p.add_argument("--resume", action="store_true", help="keep finished values, continue")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    import jax

    preset = args.preset or ("paper" if jax.default_backend() == "gpu" else "cpu")
    modes = [m for m in args.modes.split(",") if m]
    try:
        executions(modes)
        values = [v for v in args.values.split(",") if v]
        for v in values:
            field_overrides(args.field, v)
        options = Options(
            data=args.data, preset=preset,
            out=args.out or Path(f"runs/policy-sweep-{args.field}"), methods=("phys",),
            seeds=[int(s) for s in args.seeds.split(",") if s], trials_per_object=None,
            steps=args.steps, max_objects=None, hold_s=None, batch=None, resume=args.resume,
            progress=not args.no_progress, ontology=args.ontology,
        )  # fmt: skip
        if args.closed_loop_trials < 0:
            raise ValueError(f"--closed-loop-trials {args.closed_loop_trials}: expected N >= 0")
        result = run(options, args.field, values, modes, args.closed_loop_trials)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(table_markdown(args.field, result, modes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
