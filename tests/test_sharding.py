"""The seed axis sharded over 4 forced host devices trains exactly like one device.

XLA fixes the host device count at start-up, so the 4-device run happens in a subprocess (this
file, run as a script). It trains S = 3 seeds twice, on the "seed" mesh (3 of the 4 devices: the
largest count dividing S) and on one device, and the test compares the two. The model is the tiny
preset without visual-tactile streams: sharding acts on the seed axis of every leaf alike, and this
keeps the two compiles cheap.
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

MODEL = model_preset("tiny", ablation="text_only")
TRAIN = train_preset("tiny")
S, B, K, POOL = 3, 4, 2, 8


def gather(dataset, episode_B, t_B):
    return dict(jax.tree.map(lambda x: x[episode_B], dataset), t=t_B)


def _train(devices):
    dataset = random_batch(3, MODEL, POOL)
    keys = jax.random.split(jax.random.key(0), S)
    norms = StiffnessNormalizer(jnp.array([0.0, 0.3, -0.2]), jnp.array([1.0, 0.8, 1.2]))
    episodes = jnp.asarray(np.random.default_rng(0).integers(0, POOL, (K, S, B)), jnp.int32)
    states = train.init_train_states(MODEL, TRAIN, keys, norms, devices=devices)
    step = train.make_train_step(MODEL, TRAIN, num_seeds=S, gather=gather, devices=devices)
    losses = []
    for k in range(K):
        states, metrics = step(states, dataset, episodes[k], jnp.zeros_like(episodes[k]))
        losses.append(np.asarray(metrics["loss"]))
    leaf = jax.tree.leaves(states.params)[0]
    flat = traverse_util.flatten_dict(jax.tree.map(np.asarray, states.params), sep="/")
    return len(leaf.sharding.device_set), np.stack(losses), flat


def main(out_path):
    assert jax.device_count() == 4, jax.devices()
    meshes = [seed_mesh(n).devices.size for n in (1, 2, 3, 4, 6)]
    with jax.numpy_rank_promotion("raise"):
        n_sharded, loss_sharded, params_sharded = _train(None)
        n_single, loss_single, params_single = _train(jax.devices()[:1])
    np.savez(
        out_path, meshes=np.array(meshes), devices=np.array([n_sharded, n_single]),
        loss_sharded=loss_sharded, loss_single=loss_single,
        **{f"sharded/{k}": v for k, v in params_sharded.items()},
        **{f"single/{k}": v for k, v in params_single.items()},
    )


def test_seed_sharding_over_four_devices_equals_one_device(tmp_path):
    out = tmp_path / "sharding.npz"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), str(out)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = np.load(out)
    np.testing.assert_array_equal(got["meshes"], [1, 2, 3, 4, 3])
    np.testing.assert_array_equal(got["devices"], [3, 1])
    np.testing.assert_allclose(got["loss_sharded"], got["loss_single"], rtol=1e-5)
    names = [k.split("/", 1)[1] for k in got.files if k.startswith("sharded/")]
    assert names
    for name in names:
        np.testing.assert_allclose(got[f"sharded/{name}"], got[f"single/{name}"], rtol=1e-5,
                                   atol=1e-7)


def test_one_device_gives_a_mesh_of_one():
    assert seed_mesh(3, jax.devices()[:1]).devices.size == 1
    with pytest.raises(ValueError, match="num_seeds"):
        seed_mesh(0)


if __name__ == "__main__":
    main(sys.argv[1])
