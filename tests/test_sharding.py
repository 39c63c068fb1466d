"""The seed axis sharded over 4 forced host devices trains exactly like one device.

XLA fixes the host device count at start-up, so the 4-device run happens in a subprocess (this
file, run as a script). It trains S = 3 seeds four times: on the "seed" mesh (3 of the 4 devices:
the largest count dividing S), on one device, and on one device with the seed loop unrolled and
serial (one single-seed program called per seed); the test compares them. The sharded run is
initialised on the fourth device and moved onto the mesh (`init_device`, as a GPU run does from
the CPU). The model is the tiny preset without visual-tactile streams (sharding acts on
the seed axis of every leaf alike, and this keeps the compiles cheap), with the cross-entropy head
and DWA weighting, so that those paths train somewhere in the tests too.
"""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import traverse_util

from vitacphys_jax import train
from vitacphys_jax.batch_spec import random_batch
from vitacphys_jax.config import model_preset, train_preset
from vitacphys_jax.normalization import StiffnessNormalizer
from vitacphys_jax.sharding import seed_mesh

MODEL = model_preset("tiny", ablation="text_only", head="ce")
TRAIN = train_preset("tiny", task_weighting="dwa")
S, B, K, POOL = 3, 4, 3, 8  # DWA with one step per epoch: weights move from the third step on


def gather(dataset, episode_B, t_B):
    return dict(jax.tree.map(lambda x: x[episode_B], dataset), t=t_B)


def _train(devices, seed_loop, init_device=None):
    dataset = random_batch(3, MODEL, POOL)
    keys = jax.random.split(jax.random.key(0), S)
    norms = StiffnessNormalizer(jnp.array([0.0, 0.3, -0.2]), jnp.array([1.0, 0.8, 1.2]))
    episodes = jnp.asarray(np.random.default_rng(0).integers(0, POOL, (K, S, B)), jnp.int32)
    states = train.init_train_states(
        MODEL, TRAIN, keys, norms, 1, devices=devices, init_device=init_device
    )
    step = train.make_train_step(
        MODEL,
        TRAIN,
        num_seeds=S,
        steps_per_epoch=1,
        gather=gather,
        devices=devices,
        seed_loop=seed_loop,
    )
    losses = []
    for k in range(K):
        states, metrics = step(states, dataset, episodes[k], jnp.zeros_like(episodes[k]))
        losses.append(np.asarray(metrics["loss"]))
    leaf = jax.tree.leaves(states.params)[0]
    flat = traverse_util.flatten_dict(jax.tree.map(np.asarray, states.params), sep="/")
    flat["dwa_weights"] = np.asarray(states.weighting.weights)
    return len(leaf.sharding.device_set), np.stack(losses), flat


def main(out_path):
    assert jax.device_count() == 4, jax.devices()
    meshes = [seed_mesh(n).devices.size for n in (1, 2, 3, 4, 6)]
    assert train.resolve_seed_loop("auto", seed_mesh(S)) == "vmap"
    for one_device_only in ("unroll", "serial"):
        with pytest.raises(ValueError, match="one device"):
            train.resolve_seed_loop(one_device_only, seed_mesh(S))
    with jax.numpy_rank_promotion("raise"):
        # vmap across devices; initialised on the device outside the mesh, then moved onto it
        n_sharded, loss_sharded, params_sharded = _train(None, "auto", jax.devices()[3])
        n_single, loss_single, params_single = _train(jax.devices()[:1], "vmap")
        n_unrolled, loss_unrolled, params_unrolled = _train(jax.devices()[:1], "unroll")
        n_serial, loss_serial, params_serial = _train(jax.devices()[:1], "serial")
    np.savez(
        out_path,
        meshes=np.array(meshes),
        devices=np.array([n_sharded, n_single, n_unrolled, n_serial]),
        loss_sharded=loss_sharded,
        loss_single=loss_single,
        loss_unrolled=loss_unrolled,
        loss_serial=loss_serial,
        **{f"sharded/{k}": v for k, v in params_sharded.items()},
        **{f"single/{k}": v for k, v in params_single.items()},
        **{f"unrolled/{k}": v for k, v in params_unrolled.items()},
        **{f"serial/{k}": v for k, v in params_serial.items()},
    )


@pytest.mark.slow
def test_seed_sharding_over_four_devices_equals_one_device(tmp_path):
    out = tmp_path / "sharding.npz"
    # the suite's XLA flags (conftest.py: no backend optimisation, for quick compiles) and 4 devices
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, os.path.abspath(__file__), str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = np.load(out)
    np.testing.assert_array_equal(got["meshes"], [1, 2, 3, 4, 3])
    np.testing.assert_array_equal(got["devices"], [3, 1, 1, 1])
    for other in ("sharded", "unrolled", "serial"):
        np.testing.assert_allclose(got[f"loss_{other}"], got["loss_single"], rtol=1e-5)
    names = [k.split("/", 1)[1] for k in got.files if k.startswith("sharded/")]
    assert "dwa_weights" in names and len(names) > 1
    for other in ("sharded", "unrolled", "serial"):
        for name in names:
            np.testing.assert_allclose(
                got[f"{other}/{name}"], got[f"single/{name}"], rtol=1e-5, atol=1e-7
            )
    # the seeds differ, and DWA moved the weights of every seed
    assert not np.allclose(got["loss_single"][:, 0], got["loss_single"][:, 1])
    assert not np.allclose(got["single/dwa_weights"], 1.0)


def test_initialisation_stays_on_the_default_device_of_a_cpu_backend():
    assert jax.default_backend() == "cpu" and train.preferred_init_device() is None


def test_one_device_gives_a_mesh_of_one():
    mesh = seed_mesh(3, jax.devices()[:1])
    assert mesh.devices.size == 1
    assert train.resolve_seed_loop("auto", mesh) == "unroll"  # one device, whatever its platform
    assert train.resolve_seed_loop("vmap", mesh) == "vmap"
    with pytest.raises(ValueError, match="num_seeds"):
        seed_mesh(0)


if __name__ == "__main__":
    main(sys.argv[1])
