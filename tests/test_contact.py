"""Contact-onset detection from tactile maps: batch and streaming forms, against a plain loop."""

import jax
import numpy as np
import pytest

from vitacphys_jax import contact


def _reference_onset(resp, window, threshold):
    """Hand-written loop: first t with resp[t] - min(resp[t-window+1 .. t]) > threshold."""
    for t in range(len(resp)):
        lo = min(resp[max(0, t - window + 1) : t + 1])
        if resp[t] - lo > threshold:
            return t
    return -1


def _maps(resp, rng):
    """Random maps whose reading sums equal `resp` (integers), shape (T, 180, 40)."""
    out = np.zeros((len(resp), 180, 40), np.uint8)
    for t, total in enumerate(resp):
        flat = out[t].reshape(-1)
        idx = rng.choice(flat.size, size=int(total), replace=True)
        np.add.at(flat, idx, 1)
    return out


def test_onset_matches_reference_on_random_sequences():
    rng = np.random.default_rng(0)
    cfg = contact.ContactConfig(window=4, threshold=24.0)
    for _ in range(30):
        T = 40
        base = rng.integers(0, 10, T)  # a resting offset and noise
        start = int(rng.integers(5, 35))
        ramp = np.zeros(T, int)
        ramp[start:] = np.cumsum(rng.integers(0, 40, T - start))
        resp = base + ramp
        maps = _maps(resp, rng)
        got = int(contact.detect_onset(maps, cfg))
        assert got == _reference_onset(resp, cfg.window, cfg.threshold)


def test_no_contact_gives_minus_one_and_offset_is_ignored():
    maps = np.full((30, 180, 40), 3, np.uint8)  # a constant resting reading of 21,600 counts
    assert int(contact.detect_onset(maps)) == -1


def test_batched_equals_per_sequence():
    rng = np.random.default_rng(1)
    seqs = []
    for start in (8, 15, 22):
        resp = np.zeros(35, int)
        resp[start:] = 200
        seqs.append(_maps(resp, rng))
    batch = np.stack(seqs)
    got = np.asarray(contact.detect_onset(batch))
    assert got.tolist() == [8, 15, 22]


def test_streaming_update_fires_at_the_batch_onset():
    rng = np.random.default_rng(2)
    cfg = contact.ContactConfig(window=3, threshold=10.0)
    resp = np.concatenate([rng.integers(0, 5, 12), 5 + np.arange(20) * 6])
    maps = _maps(resp, rng)
    onset = int(contact.detect_onset(maps, cfg))
    state = contact.init(cfg)
    step = jax.jit(lambda s, m: contact.update(s, m, cfg))
    flags = []
    for m in maps:
        state, in_contact = step(state, m)
        flags.append(bool(in_contact))
    assert onset == _reference_onset(resp, cfg.window, cfg.threshold)
    assert flags.index(True) == onset
    assert all(flags[onset:])  # the contact indicator stays on
    assert int(state.onset) == onset


def test_bad_inputs_are_rejected():
    with pytest.raises(ValueError, match="window"):
        contact.ContactConfig(window=1)
    with pytest.raises(ValueError, match="threshold"):
        contact.ContactConfig(threshold=0.0)
    with pytest.raises(ValueError, match="tactile"):
        contact.detect_onset(np.zeros(10, np.uint8))
