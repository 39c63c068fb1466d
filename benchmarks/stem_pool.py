"""Forward and backward time of a ResNet's stem batch norm, ReLU and 3x3 max pool, per pool form.

    python benchmarks/stem_pool.py                  # the paper preset's stem outputs, bf16
    python benchmarks/stem_pool.py --images 32      # smaller, e.g. on the CPU

On the paper preset's GPU profile the backward reduction of the stem batch norms, which reads a
gradient assembled from the max pool's backward, is the slowest kernel of the training step. This
times just that piece, the same way for every form of the pool, in one process: the gradient with
respect to the stem output and the batch-norm parameters of sum(w * pool(relu(bn(x)))), at the
stem output sizes of the visual (45 x 80) and tactile (90 x 20) streams, 64 channels, the
images of one stream at batch 32 (32 x 14 = 448), for each of `encoders.POOL_FORMS`
(`encoders.relu_max_pool`: flax's max_pool, the maximum of nine strided slices, and the block
view's hand-written backward with the ReLU after the pool).
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

from vitacphys_jax.config import POOL_FORMS

# Flax and JAX are imported by the functions that run: `--help` needs neither.

SIZES = {"visual": (45, 80), "tactile": (90, 20)}


def time_form(form: str, hw: tuple[int, int], images: int, dtype, steps: int) -> dict:
    """Median waited and back-to-back milliseconds of one jitted forward + backward."""
    import flax.linen as nn
    import jax
    import jax.numpy as jnp

    from vitacphys_jax import encoders

    bn = nn.BatchNorm(use_running_average=False, momentum=0.9, epsilon=1e-5, dtype=dtype)
    pool = functools.partial(encoders.relu_max_pool, form=form)
    key_x, key_w = jax.random.split(jax.random.key(0))
    x = jax.random.normal(key_x, (images, *hw, 64), jnp.float32).astype(dtype)
    variables = bn.init(jax.random.key(1), x)
    w = jax.random.normal(key_w, pool(x).shape, jnp.float32).astype(dtype)

    def loss(params, x):
        y, _ = bn.apply(
            {"params": params, "batch_stats": variables["batch_stats"]},
            x,
            mutable=["batch_stats"],
        )
        return jnp.sum((pool(y) * w).astype(jnp.float32))

    step = jax.jit(jax.grad(loss, argnums=(0, 1)))
    t0 = time.perf_counter()
    jax.block_until_ready(step(variables["params"], x))
    compile_s = time.perf_counter() - t0
    waited = []
    for _ in range(steps):
        t0 = time.perf_counter()
        jax.block_until_ready(step(variables["params"], x))
        waited.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    out = None
    for _ in range(steps):
        out = step(variables["params"], x)
    jax.block_until_ready(out)
    back_to_back = (time.perf_counter() - t0) / steps
    return {
        "form": form,
        "size": f"{hw[0]}x{hw[1]}",
        "waited_ms": 1e3 * statistics.median(waited),
        "back_to_back_ms": 1e3 * back_to_back,
        "compile_s": compile_s,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=448, help="stem outputs per call (N)")
    ap.add_argument("--dtype", default="bfloat16", choices=("float32", "bfloat16"))
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--forms", default=",".join(POOL_FORMS))
    args = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp

    dtype = jnp.bfloat16 if args.dtype == "bfloat16" else jnp.float32
    dev = jax.devices()[0]
    print(f"device: {dev.platform} {dev.device_kind} (jax {jax.__version__}); N={args.images}")
    rows = []
    for name, hw in SIZES.items():
        for form in args.forms.split(","):
            r = time_form(form, hw, args.images, dtype, args.steps)
            rows.append(r)
            print(
                f"{name:8s} {r['size']:6s} {form:14s} waited {r['waited_ms']:8.3f} ms  "
                f"back to back {r['back_to_back_ms']:8.3f} ms  compile {r['compile_s']:5.1f} s",
                flush=True,
            )
    return rows


if __name__ == "__main__":
    main()
