"""Describers see only the pre-contact view; the scene describer and the VLM describer.

The VLM describer is exercised against a small HTTP server on loopback that this file starts: it
records every request and answers from a script (success, transient errors, slow answers).
"""

from __future__ import annotations

import base64
import dataclasses
import http.server
import json
import socket
import threading
import time

import cv2
import h5py
import numpy as np
import pytest

from data_pipeline import dataset_format as fmt
from data_pipeline.describers import (
    Describer,
    PreContactView,
    make_describer,
    objects_by_id,
    read_precontact_view,
)
from data_pipeline.scene_describer import SceneDescriber, color_name, fill_fraction
from data_pipeline.vlm_describer import (
    SYSTEM_PROMPT,
    OpenAICompatibleDescriber,
    VLMConfig,
    VLMEndpointError,
)

T, CONTACT = 12, 6


def _object(object_id, mass, ood="pair-a", **appearance):
    return {
        "object_id": object_id,
        "name": f"name of {object_id}",
        "category": "bottles",
        "mass_g_mean": mass,
        "mass_g_std": 1.0,
        "stiffness_n_per_mm_mean": 3.0,
        "stiffness_n_per_mm_std": 0.1,
        "friction_mean": 0.6,
        "friction_std": 0.02,
        "sim_mass_g": mass,
        "sim_stiffness_n_per_mm": 3.0,
        "sim_friction": 0.6,
        "ood_pair": ood,
        **{f"appearance_{k}": v for k, v in appearance.items()},
    }


LOOK = {
    "shape": "cylinder",
    "size_mm": "70x70x210",
    "color": "0.1,0.2,0.8",
    "material": "plastic",
    "finish": "glossy",
    "fill": 0.66,
}


def make_dataset(root, seed=0):
    """Two look-alike objects (same appearance, different mass), two episodes each."""
    rng = np.random.default_rng(seed)
    fmt.write_objects_table(
        root, [_object("bottle-light", 150.0, **LOOK), _object("bottle-heavy", 900.0, **LOOK)]
    )
    frames = {}
    for object_id in ("bottle-light", "bottle-heavy"):
        for trial in range(2):
            eid = fmt.default_episode_id(object_id, "vertical", trial)
            rgb = rng.integers(0, 256, (T, 90, 160, 3), dtype=np.uint8)
            pre = rng.integers(0, 256, (5, 90, 160, 3), dtype=np.uint8)
            fmt.write_episode(
                fmt.episode_path(root, eid),
                rgb=rgb,
                precontact_rgb=pre,
                tactile=rng.integers(0, 256, (T, 180, 40), dtype=np.uint8),
                timestamps=np.arange(T) / 30.0,
                compression=None,
                attrs={
                    "episode_id": eid,
                    "object_id": object_id,
                    "protocol": "vertical",
                    "embodiment": "human",
                    "trial": trial,
                    "contact_index": CONTACT,
                    "fps": 30.0,
                },
            )
            frames[eid] = (pre, rgb)
    return frames


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    return root, make_dataset(root)


# ------------------------------------------------------------------------------ the view


def test_view_reads_only_precontact_frames(dataset, monkeypatch):
    root, frames = dataset
    touched = []
    original = h5py.Group.__getitem__

    def spy(self, name):
        touched.append(name)
        return original(self, name)

    monkeypatch.setattr(h5py.Group, "__getitem__", spy)
    eid = next(iter(frames))
    view = read_precontact_view(root, eid)
    monkeypatch.undo()
    # "/" is the root group, opened for its attributes; no other dataset is touched.
    assert "precontact_rgb" in touched and set(touched) <= {"/", "precontact_rgb"}
    np.testing.assert_array_equal(view.frames, frames[eid][0])


def test_view_holds_no_label_contact_or_identity(dataset):
    root, frames = dataset
    objects = objects_by_id(root)
    view = read_precontact_view(root, next(iter(frames)), objects)
    names = {f.name for f in dataclasses.fields(PreContactView)}
    assert names == {
        "episode_id",
        "category",
        "protocol",
        "embodiment",
        "trial",
        "frames",
        "appearance",
    }
    assert set(view.appearance) == {f"appearance_{k}" for k in LOOK}
    text = repr({n: getattr(view, n) for n in names - {"frames"}}).lower()
    for leak in (
        "mass",
        "stiff",
        "friction",
        "sim_",
        "ood",
        "object_id",
        "contact",
        "150.0",
        "900.0",
    ):
        assert leak not in text, leak
    with pytest.raises(ValueError, match="read-only"):
        view.frames[0, 0, 0, 0] = 1
    with pytest.raises(TypeError):
        view.appearance["appearance_color"] = "red"


def test_view_refuses_forbidden_fields_and_wrong_frames():
    ok = np.zeros((5, 90, 160, 3), np.uint8)
    base = {
        "episode_id": "e", "category": "cups", "protocol": "vertical", "embodiment": "human",
        "trial": 0,
    }  # fmt: skip
    for key in ("mass_g_mean", "appearance_mass_hint", "appearance_sim_friction", "sim_mass_g"):
        with pytest.raises(ValueError, match=key):
            PreContactView(**base, frames=ok, appearance={key: 1.0})
    for bad in (np.zeros((6, 90, 160, 3), np.uint8), np.zeros((5, 90, 160, 3), np.float32)):
        with pytest.raises(ValueError, match="precontact frames"):
            PreContactView(**base, frames=bad)


def test_malformed_precontact_array_is_named(tmp_path, dataset):
    root, frames = dataset
    eid = next(iter(frames))
    (tmp_path / "episodes").mkdir()
    (tmp_path / "objects.csv").write_bytes((root / "objects.csv").read_bytes())
    with h5py.File(fmt.episode_path(tmp_path, eid), "w") as f:
        f["precontact_rgb"] = np.zeros((4, 90, 160, 3), np.uint8)
        for k, v in {
            "episode_id": eid,
            "object_id": "bottle-light",
            "protocol": "vertical",
            "embodiment": "human",
            "trial": 0,
        }.items():
            f.attrs[k] = v
    with pytest.raises(fmt.DatasetError, match=r"precontact_rgb.*\(5, 90, 160, 3\)"):
        read_precontact_view(tmp_path, eid)
    with pytest.raises(fmt.DatasetError, match="missing"):
        read_precontact_view(tmp_path, "no-such-episode")


# ------------------------------------------------------------------------------ scene describer


def test_scene_descriptions_are_deterministic_and_cover_the_prompt(dataset):
    root, frames = dataset
    objects = objects_by_id(root)
    views = [read_precontact_view(root, e, objects) for e in frames]
    texts = [SceneDescriber().describe(v) for v in views]
    assert texts == [SceneDescriber().describe(v) for v in views]
    assert len(set(texts)) > 1  # templated variation across episodes
    for text in texts:
        low = text.lower()
        for cue in (
            "bottles",
            "cylindrical",
            "blue",
            "plastic",
            "glossy",
            "full",
            "mass",
            "stiffness",
            "friction",
            "confidence",
        ):
            assert cue in low or (cue == "confidence" and "guess" in low or "likely" in low), cue
        assert "7 x 7 x 21 cm" in text
    assert isinstance(SceneDescriber(), Describer) and make_describer("scene").name == "scene"


def test_scene_descriptions_ignore_property_columns(dataset, tmp_path):
    root, frames = dataset
    before = {e: SceneDescriber().describe(read_precontact_view(root, e)) for e in frames}
    rows = fmt.read_objects_table(root)
    for row, mass in zip(rows, (5000.0, 1.0)):
        for key in list(row):
            if key.startswith(("mass_g", "sim_", "stiffness", "friction")):
                row[key] = mass
    fmt.write_objects_table(root, rows)
    try:
        after = {e: SceneDescriber().describe(read_precontact_view(root, e)) for e in frames}
    finally:
        make_dataset(root)
    assert after == before


def test_scene_describer_reads_the_simulated_catalogue():
    """The simulator's appearance vocabulary is understood: materials map to stiffness cues."""
    catalogue = pytest.importorskip("vitacphys_jax.sim.catalogue")
    frames = np.zeros((5, 90, 160, 3), np.uint8)
    specs = catalogue.make_catalogue(0)
    texts = [
        SceneDescriber().describe(
            PreContactView(
                episode_id=f"{s.object_id}-vertical-00",
                category=s.category,
                protocol="vertical",
                embodiment="human",
                trial=0,
                frames=frames,
                appearance=s.appearance,
            )
        )
        for s in specs
    ]
    unclear = [t for t in texts if "stiffness unclear" in t or "mass hard to judge" in t]
    assert len(unclear) <= len(texts) // 10, unclear[:3]
    assert not any("_" in t for t in texts)


def test_appearance_parsers():
    assert color_name("#ff0000") == "red" and color_name("0.1, 0.2, 0.8") == "blue"
    assert color_name((20, 160, 60)) == "green" and color_name("navy blue") == "navy blue"
    assert fill_fraction("half") == 0.5 and fill_fraction("75") == 0.75
    assert fill_fraction(0.2) == 0.2 and fill_fraction("") is None and fill_fraction("n/a") is None


# ------------------------------------------------------------------------------ VLM describer


class _Server:
    """Loopback chat-completions endpoint: records requests, replies from a script."""

    def __init__(self):
        self.requests, self.script = [], []
        owner = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self):
                body = self.rfile.read(int(self.headers["Content-Length"]))
                owner.requests.append((self.path, dict(self.headers), json.loads(body)))
                status, payload, headers, delay = (
                    owner.script.pop(0) if owner.script else (200, _answer("ok"), {}, 0.0)
                )
                time.sleep(delay)
                data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
                try:
                    self.send_response(status)
                    for k, v in headers.items():
                        self.send_header(k, v)
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()


def _answer(text):
    return {"choices": [{"index": 0, "message": {"role": "assistant", "content": text}}]}


@pytest.fixture(scope="module")
def server():
    s = _Server()
    yield s
    s.httpd.shutdown()
    s.httpd.server_close()


@pytest.fixture()
def fresh(server):
    server.requests.clear()
    server.script.clear()
    return server


def _describer(url, sleeps, **kw):
    cfg = VLMConfig(base_url=url, model="tiny-vlm:1b", api_key="sk-test", backoff_s=1.0, **kw)
    return OpenAICompatibleDescriber(cfg, sleep=sleeps.append)


def test_request_carries_five_precontact_frames_and_the_prompt(fresh, dataset):
    root, frames = dataset
    eid = next(iter(frames))
    fresh.script.append((200, _answer("  A blue plastic\nbottle.  "), {}, 0.0))
    d = _describer(fresh.url, [])
    assert d.name == "vlm-tiny-vlm-1b"
    assert d.describe(read_precontact_view(root, eid)) == "A blue plastic bottle."
    ((path, headers, body),) = fresh.requests
    assert path == "/v1/chat/completions" and headers["Authorization"] == "Bearer sk-test"
    assert body["model"] == "tiny-vlm:1b"
    system, user = body["messages"]
    assert system == {"role": "system", "content": SYSTEM_PROMPT}
    for phrase in (
        "visible evidence",
        "category",
        "material",
        "texture",
        "geometry",
        "fill-state",
        "mass",
        "stiffness",
        "friction",
        "confidence",
        "good description",
        "bad description",
        "strictly before",
    ):
        assert phrase in SYSTEM_PROMPT.lower(), phrase
    images = [p for p in user["content"] if p["type"] == "image_url"]
    assert len(images) == 5
    pre, rgb = frames[eid]
    for k, part in enumerate(images):
        url = part["image_url"]["url"]
        assert url.startswith("data:image/png;base64,")
        png = np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8)
        decoded = cv2.cvtColor(cv2.imdecode(png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(decoded, pre[k])
        assert not any(np.array_equal(decoded, post) for post in rgb[CONTACT:])
    dumped = json.dumps(body)
    for leak in (
        eid,
        "bottle-light",
        "bottle-heavy",
        "mass_g",
        "150.0",
        "900.0",
        "appearance_",
        "bottles",
        "cylinder",
    ):
        assert leak not in dumped


def test_transient_errors_are_retried_with_backoff(fresh, dataset):
    root, frames = dataset
    view = read_precontact_view(root, next(iter(frames)))
    fresh.script += [
        (503, b"busy", {}, 0.0),
        (500, b"oops", {}, 0.0),
        (429, b"slow down", {"Retry-After": "0.5"}, 0.0),
        (200, _answer("fine"), {}, 0.0),
    ]
    sleeps = []
    assert _describer(fresh.url, sleeps).describe(view) == "fine"
    assert sleeps == [1.0, 2.0, 0.5] and len(fresh.requests) == 4


def test_client_errors_fail_at_once_naming_the_endpoint(fresh, dataset):
    root, frames = dataset
    view = read_precontact_view(root, next(iter(frames)))
    fresh.script.append((401, b'{"error": "bad key"}', {}, 0.0))
    with pytest.raises(
        VLMEndpointError, match=r"127\.0\.0\.1.*/chat/completions.*HTTP 401.*bad key"
    ):
        _describer(fresh.url, []).describe(view)
    assert len(fresh.requests) == 1
    fresh.script.append((200, b"not json", {}, 0.0))
    with pytest.raises(VLMEndpointError, match="not JSON"):
        _describer(fresh.url, []).describe(view)
    fresh.script.append((200, {"choices": []}, {}, 0.0))
    with pytest.raises(VLMEndpointError, match="choices"):
        _describer(fresh.url, []).describe(view)


def test_slow_endpoint_times_out(fresh, dataset):
    root, frames = dataset
    view = read_precontact_view(root, next(iter(frames)))
    fresh.script += [(200, _answer("late"), {}, 1.0)]
    d = _describer(fresh.url, [], timeout_s=0.2, max_retries=0)
    with pytest.raises(VLMEndpointError, match=r"1 attempts.*(no answer within 0\.2 s|timed out)"):
        d.describe(view)


def test_unreachable_endpoint_error_names_it(dataset):
    root, frames = dataset
    view = read_precontact_view(root, next(iter(frames)))
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sleeps = []
    d = _describer(f"http://127.0.0.1:{port}/v1", sleeps, max_retries=2)
    with pytest.raises(
        VLMEndpointError,
        match=rf"127\.0\.0\.1:{port}/v1/chat/completions failed "
        r"after 3 attempts: unreachable",
    ):
        d.describe(view)
    assert sleeps == [1.0, 2.0]


def test_describers_module_exposes_both_describers():
    from data_pipeline import describers

    assert describers.OpenAICompatibleDescriber is OpenAICompatibleDescriber
    assert describers.SceneDescriber is SceneDescriber
    with pytest.raises(AttributeError):
        describers.NoSuchDescriber  # noqa: B018


def test_config_from_environment():
    env = {
        "VITACPHYS_VLM_BASE_URL": "http://localhost:8000/v1",
        "VITACPHYS_VLM_MODEL": "m",
        "OPENAI_API_KEY": "sk-secret",
        "VITACPHYS_VLM_TIMEOUT_S": "5",
    }
    cfg = VLMConfig.from_env(env)
    assert (cfg.endpoint, cfg.model, cfg.api_key, cfg.timeout_s) == (
        "http://localhost:8000/v1/chat/completions",
        "m",
        "sk-secret",
        5.0,
    )
    assert "sk-secret" not in repr(cfg)
    assert VLMConfig.from_env(env, model="other").model == "other"
    with pytest.raises(ValueError, match="VITACPHYS_VLM_MODEL"):
        VLMConfig.from_env({})
    with pytest.raises(ValueError, match="base_url"):
        VLMConfig(base_url="localhost:8000", model="m")
    with pytest.raises(ValueError, match="max_retries"):
        VLMConfig(base_url="http://x", model="m", max_retries=-1)
