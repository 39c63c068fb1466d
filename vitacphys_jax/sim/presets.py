"""Dataset-generation presets for the simulated lab.

- `paper`: the paper's dataset, all 72 objects x 2 protocols x 15 trials = 2,160 human
  episodes, five measurement trials per property (for a GPU). The 60 non-OOD objects' 1,800
  episodes are the paper's human dataset; the 12 OOD look-alikes' 360 are extra, outside every
  split unless asked for (`data_pipeline.splits`, `ood="test"`).
- `default`: all 72 objects, 2 trials per protocol = 288 episodes, five measurement trials;
  what the main job generates on a 2-core CPU in a few minutes.
- `tiny`: 3 non-OOD objects per category plus one OOD pair (23 objects), 1 trial per protocol,
  2 measurement trials; for tests (the held-out split still has objects in every subset).

Robot teleoperation (embodiment `robot`, vertical protocol only, objects by the rule of
`robot_objects.py`: 40 robot-graspable objects and the 12 OOD look-alikes; whole trials of
`teleop.trial_frames(hold_s)` frames, the evaluator requiring a hold of more than `hold_s`):

- `robot`: the 52 objects x 10 demonstrations = 520 episodes, 5-s hold (240 frames; for a GPU).
- `robot-default`: the 52 objects x 2 demonstrations = 104 episodes; a 2-core CPU in minutes.
- `robot-tiny`: 4 objects (the first robot object of cups and of bottles, and the `ood_flask`
  pair) x 1 demonstration, a 1-s hold (120 frames), 2 measurement trials; for tests.
"""

from __future__ import annotations

import dataclasses

# Physics batches on XLA's CPU backend deadlock above this size with jaxlib 0.10.2: MJX's Newton
# solver factorises one Hessian per trial (batched LAPACK Cholesky); from some batch size on, the
# Cholesky kernel splits its batch into tasks on XLA's intra-op thread pool and blocks until they
# finish, and when as many of those kernels run at once as the pool has threads (two on a 2-core
# machine), every thread waits and none runs a task (native stacks: all pool threads in
# BlockingCounter::Wait under jax::ParallelBatchMap / lapack_spotrf_ffi, at 0% CPU). B = 64 runs;
# B = 96 hangs in its first call. Seen on 2 cores; more cores need more concurrent kernels to hang.
CPU_BATCH_LIMIT = 64


@dataclasses.dataclass(frozen=True)
class GeneratorPreset:
    """What to generate and in which batches.

    Attributes:
      per_category: non-OOD objects per category (None: the whole catalogue, or the whole robot
        object set); at least 3 for human presets (held-out splits).
      trials_per_protocol: demonstrations per object and protocol.
      protocols: demonstration protocols.
      measurement_trials: repeats of each label measurement (mass, stiffness, friction).
      n_frames: simulated 30 Hz frames per human trial and measurement pinch; contact must fall
        in [5, n_frames - 30].
      embodiment: `human` (demonstrations by the simulated person) or `robot` (teleoperation).
      hold_s: robot presets only: the evaluator's required hold (s), which sets the trial length.
      max_objects: robot presets only: keep the first this many objects (tests).
      batch_cpu, batch_gpu: trials per compiled physics batch on each kind of device.
      render_chunk_cpu, render_chunk_gpu: frames rendered per vectorised step.
    """

    name: str
    per_category: int | None
    trials_per_protocol: int
    protocols: tuple[str, ...] = ("vertical", "shaking")
    measurement_trials: int = 5
    n_frames: int = 54
    batch_cpu: int = CPU_BATCH_LIMIT
    batch_gpu: int = 2048
    render_chunk_cpu: int = 1
    render_chunk_gpu: int = 1024
    embodiment: str = "human"
    hold_s: float | None = None
    max_objects: int | None = None

    def __post_init__(self):
        robot = self.embodiment == "robot"
        if self.per_category is not None and self.per_category < (1 if robot else 3):
            raise ValueError(
                f"preset {self.name}: per_category={self.per_category} must be >= 3 "
                "(held-out splits)"
            )
        if robot and (
            self.protocols != ("vertical",) or self.hold_s is None or not self.hold_s > 0
        ):
            raise ValueError(
                f"preset {self.name}: robot presets teleoperate the vertical protocol with a "
                "hold_s > 0, "
                f"got protocols={self.protocols}, hold_s={self.hold_s}"
            )
        if not robot and (self.hold_s is not None or self.max_objects is not None):
            raise ValueError(f"preset {self.name}: hold_s and max_objects are for robot presets")
        if self.max_objects is not None and self.max_objects < 1:
            raise ValueError(f"preset {self.name}: max_objects={self.max_objects} must be >= 1")
        if self.trials_per_protocol < 1:
            raise ValueError(
                f"preset {self.name}: trials_per_protocol={self.trials_per_protocol} must be >= 1"
            )
        bad = [p for p in self.protocols if p not in ("vertical", "shaking")]
        if bad or not self.protocols:
            raise ValueError(
                f"preset {self.name}: protocols={self.protocols} must be vertical/shaking"
            )
        if self.measurement_trials < 2:
            raise ValueError(
                f"preset {self.name}: measurement_trials={self.measurement_trials} must be >= 2"
            )
        if self.n_frames < 45:
            raise ValueError(
                f"preset {self.name}: n_frames={self.n_frames} < 45 leaves no room for contact"
            )
        for key in ("batch_cpu", "batch_gpu", "render_chunk_cpu", "render_chunk_gpu"):
            if getattr(self, key) < 1:
                raise ValueError(f"preset {self.name}: {key}={getattr(self, key)} must be >= 1")
        if self.batch_cpu > CPU_BATCH_LIMIT:
            raise ValueError(
                f"preset {self.name}: batch_cpu={self.batch_cpu} exceeds {CPU_BATCH_LIMIT}, above "
                "which XLA's CPU backend deadlocks in MJX's batched Cholesky (see CPU_BATCH_LIMIT)"
            )
        if self.embodiment not in ("human", "robot"):
            raise ValueError(f"preset {self.name}: embodiment={self.embodiment!r} not human|robot")


PRESETS = {
    "paper": GeneratorPreset(name="paper", per_category=None, trials_per_protocol=15),
    "default": GeneratorPreset(name="default", per_category=None, trials_per_protocol=2),
    "tiny": GeneratorPreset(
        name="tiny", per_category=3, trials_per_protocol=1, measurement_trials=2, batch_cpu=24
    ),
    # Robot batches of 32 on the CPU: the generator keeps a batch's whole trials in memory.
    "robot": GeneratorPreset(
        name="robot",
        per_category=None,
        trials_per_protocol=10,
        protocols=("vertical",),
        embodiment="robot",
        hold_s=5.0,
        batch_cpu=32,
    ),
    "robot-default": GeneratorPreset(
        name="robot-default",
        per_category=None,
        trials_per_protocol=2,
        protocols=("vertical",),
        embodiment="robot",
        hold_s=5.0,
        batch_cpu=32,
    ),
    "robot-tiny": GeneratorPreset(
        name="robot-tiny",
        per_category=1,
        trials_per_protocol=1,
        protocols=("vertical",),
        measurement_trials=2,
        embodiment="robot",
        hold_s=1.0,
        max_objects=4,
        batch_cpu=4,
    ),
}


def get(name: str) -> GeneratorPreset:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]
