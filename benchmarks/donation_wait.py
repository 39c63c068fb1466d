"""Does donating a buffer that an in-flight program still reads make the host wait?

    python benchmarks/donation_wait.py                # defaults: a 64 MB buffer, a ~0.5 s reader
    python benchmarks/donation_wait.py --json out.json

The serial seed loop (`train._serial_train_step`) issues S gradient programs that read the
stacked state and then one update program that donates it. On one H100 that loop ran 42% slower
per seed-window than the single-seed step, and dispatching its steps back to back gained almost
nothing over waiting for each (BENCHMARKS.md), as if the host stalled inside each step. One
candidate: the runtime makes the host wait, at the donating call, until the programs reading the
donated buffer have finished, so the host cannot issue the next step's kernels while the GPU
works. This measures exactly that, in one process: a reader program (a chain of matmuls, sized to
run about `--reader-ms`, that also reads the buffer) is dispatched without waiting, then a writer
`x + 1` is dispatched, donating the buffer or not; the table gives how long the writer's dispatch
took to return on the host. A wait shows as a donated dispatch close to the reader's run time
against a plain one near zero.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

from experiments.run_record import write_json

# JAX is imported by the functions that run: `--help` needs none of it.


@functools.cache
def jitted_reader():
    """reader(x, y, loops): sum(x) + the sum of c -> tanh(c @ y) / n applied `loops` times from
    y: reads x, runs long; `loops` is traced, so one compilation serves every length."""
    import jax
    import jax.numpy as jnp

    @jax.jit
    def reader(x, y, loops):
        n = y.shape[0]
        out = jax.lax.fori_loop(0, loops, lambda _, c: jnp.tanh(c @ y) / n, y)
        return x.sum() + out.sum()

    return reader


def calibrate(n: int, reader_ms: float) -> tuple[int, float]:
    """Loop count making the reader run about `reader_ms`, and its measured median run time."""
    import jax
    import jax.numpy as jnp

    reader = jitted_reader()
    x, y = jnp.ones((4,)), jnp.ones((n, n), jnp.float32)
    loops = 4
    jax.block_until_ready(reader(x, y, loops))
    while True:
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(reader(x, y, loops))
            times.append(1e3 * (time.perf_counter() - t0))
        ms = statistics.median(times)
        if ms >= reader_ms or loops >= 1 << 16:
            return loops, ms
        loops = max(loops * 2, int(loops * reader_ms / max(ms, 1e-3)))


def time_writer(loops: int, writer, mb: int, n: int, repeats: int) -> dict:
    """Median host milliseconds for the writer's dispatch to return, the reader in flight."""
    import jax
    import jax.numpy as jnp

    reader = jitted_reader()
    y = jnp.ones((n, n), jnp.float32)
    elements = mb * (1 << 20) // 4
    dispatch, total = [], []
    for rep in range(repeats + 1):
        x = jnp.ones((elements,), jnp.float32)
        jax.block_until_ready(x)
        t0 = time.perf_counter()
        r = reader(x, y, loops)  # returns once issued; x is read on the device later
        t1 = time.perf_counter()
        x2 = writer(x)
        t2 = time.perf_counter()
        jax.block_until_ready((r, x2))
        t3 = time.perf_counter()
        if rep:  # the first round compiles the writer (and the reader for x)
            dispatch.append(1e3 * (t2 - t1))
            total.append(1e3 * (t3 - t0))
    return {
        "writer_dispatch_ms": statistics.median(dispatch),
        "all_done_ms": statistics.median(total),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--mb", type=int, default=64, help="size of the donated buffer (MB, float32)"
    )
    parser.add_argument(
        "--reader-ms", type=float, default=500.0, help="how long the reader should run"
    )
    parser.add_argument(
        "--matrix", type=int, default=2048, help="side of the reader's matmul chain"
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", default=None, help="also write the rows here")
    args = parser.parse_args(argv)
    import jax

    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind} (jax {jax.__version__})")
    loops, reader_ms = calibrate(args.matrix, args.reader_ms)
    rows = []
    for donate in (False, True):
        writer = jax.jit(lambda x: x + 1.0, donate_argnums=(0,) if donate else ())
        row = {"donated": donate, "mb": args.mb, "reader_ms": reader_ms}
        row.update(time_writer(loops, writer, args.mb, args.matrix, args.repeats))
        rows.append(row)
    print(
        f"reader: {loops} matmuls of {args.matrix} x {args.matrix}, {reader_ms:.1f} ms; "
        f"writer: x + 1 on {args.mb} MB"
    )
    print(f"{'writer':<14}{'dispatch returns after ms':>28}{'reader + writer done ms':>26}")
    for row in rows:
        name = "donating x" if row["donated"] else "not donating"
        print(f"{name:<14}{row['writer_dispatch_ms']:>28.2f}{row['all_done_ms']:>26.1f}")
    if args.json:
        write_json(args.json, {"device": f"{device.platform} {device.device_kind}", "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
