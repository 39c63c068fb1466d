"""Property-conditioned grasping: train the policies, grasp in closed loop, outcomes and Table VI.

    python experiments/grasping.py [--data ROBOT_DIR] [--preset cpu|paper|tiny] [--out DIR]
        [--methods phys,act,vitacformer] [--seeds 0] [--trials-per-object N] [--resume]
        [--predictor RUN_DIR --ontology DATA_DIR [--encoder DIR] [--flow-backend device]]

ROBOT_DIR is a robot teleoperation dataset (`python -m data_pipeline.generate --preset robot*`);
without --data the `robot-default` preset (52 objects x 2 demonstrations) is generated once into
the cache folder (experiments/default_data.py). Steps, each resumable (`--resume` keeps what is
done and continues an interrupted training from its checkpoint):

1. the clean in-distribution teleoperation demonstrations are split into training and
   validation (20 %, one per object in turn; `data_pipeline.policy_data.split_demonstrations`);
2. each method trains with the same budget (`vitacphys_jax.policy.training.fit`; validation
   action L1 of the deployed network after each of 10 periods selects the parameters);
3. each trained policy grasps every robot object (40 ID, 12 OOD) `--trials-per-object` times
   in the simulated lab's closed loop (`vitacphys_jax.policy.closed_loop`), ours conditioned on
   the ground-truth properties; all methods see the same scenes (trial keys depend on object
   and trial only), so per-trial comparisons are paired; with `--predictor RUN_DIR` (a finished
   predictor run, seed 0, `vitacphys_jax.inference.load_predictor`) ours also grasps with the
   streaming predictor in the loop telling it the voted properties (condition "pred", the
   paper's deployment loop), on the same trials as with the ground-truth properties. The
   predictor answers in its training data's ontology (a transfer dataset inherits the human
   dataset's class boundaries), so `--ontology DATA_DIR` (that dataset) classes the robot
   objects' labels for the policy's token and the GT condition too; a predictor of another
   ontology than the one in use is refused, as is a text prior other than the run's (`--encoder`
   names its encoder folder if it is not the bundled one);
4. outcomes (clean / over-force / failure with Wilson 95 % intervals) per method and split,
   Table VI (force agreement with the teleoperation reference on objects both methods grasp
   cleanly), the force trend by ground-truth property class, findings (with "pred": the
   paired clean-rate difference of GT against predicted properties), the predictor's accuracy
   in the loop, PNG figures.

Outputs in DIR (default runs/grasping): config.json, <method>/train.json and checkpoints,
<method>/trials_<condition>.json (every trial), results.json, table.md, outcomes.png,
force_trend.png, training_curves.png.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from data_pipeline.dataset_format import DatasetError
from experiments.grasping_run import METHODS, Options, run


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python experiments/grasping.py",
        description="Grasping policies: train, closed-loop evaluation, outcomes and Table VI",
    )
    p.add_argument("--data", type=Path, help="robot dataset folder (default: robot-default)")
    p.add_argument("--preset", choices=("tiny", "cpu", "paper"), help="default: paper on a GPU")
    p.add_argument("--out", type=Path, default=Path("runs/grasping"))
    p.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset")
    p.add_argument("--seeds", default="0", help="comma-separated training seeds")
    p.add_argument("--trials-per-object", type=int, help="closed-loop trials per object")
    p.add_argument("--steps", type=int, help="training steps (default: the preset's)")
    p.add_argument("--max-objects", type=int, help="evaluate only the first N objects (smoke)")
    p.add_argument("--hold-s", type=float, default=None, help="required hold (default: data's)")
    p.add_argument("--batch", type=int, help="closed-loop trials per device call")
    p.add_argument("--resume", action="store_true", help="keep finished steps, continue")
    p.add_argument(
        "--predictor",
        type=Path,
        metavar="RUN_DIR",
        help="a predictor run: also evaluate ours with its predictions in the loop",
    )
    p.add_argument(
        "--ontology",
        type=Path,
        metavar="DATA_DIR",
        help="class the robot objects' labels with DATA_DIR/ontology.json (with --predictor: its "
        "training data's) instead of the robot dataset's own",
    )
    p.add_argument(
        "--encoder",
        type=Path,
        help="the predictor's sentence-transformers folder (default: the bundled one)",
    )
    p.add_argument(
        "--flow-backend",
        choices=("host", "device"),
        default="host",
        help="with --predictor: the stream's flow on the host (OpenCV, default) or in the "
        "compiled loop (vitacphys_jax.farneback)",
    )
    p.add_argument(
        "--reversed-control",
        action="store_true",
        help="also evaluate ours told reversed properties (does the policy read its token?)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    methods = tuple(m for m in args.methods.split(",") if m)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SystemExit(f"--methods: unknown {bad}; expected a subset of {METHODS}")
    seeds = [int(s) for s in args.seeds.split(",") if s]
    options = Options(
        data=args.data,
        preset=args.preset,
        out=args.out,
        methods=methods,
        seeds=seeds,
        trials_per_object=args.trials_per_object,
        steps=args.steps,
        max_objects=args.max_objects,
        hold_s=args.hold_s,
        batch=args.batch,
        resume=args.resume,
        progress=not args.no_progress,
        predictor=args.predictor,
        ontology=args.ontology,
        encoder=args.encoder,
        reversed_control=args.reversed_control,
        flow_backend=args.flow_backend,
    )
    t0 = time.time()
    try:
        results = run(options)
    except (ValueError, DatasetError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(results["table_md"])
    print(f"done in {time.time() - t0:.0f} s; outputs in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
