"""Describe pre-contact frames with any OpenAI-compatible chat endpoint that accepts images.

One chat-completions request per episode: the paper's instructions (visible evidence only:
category, material, texture, geometry, fill-state cues; a positive and negative in-context
examples; confidence-aware hypotheses for mass, stiffness and friction) and the five pre-contact
frames as base64 ``image_url`` parts, oldest first. Nothing else about the episode is sent: the
model has to read category and material off the pixels, as in the paper.

Works with cloud APIs and local servers (vLLM, Ollama, llama.cpp) alike: the endpoint, model and
key come from `VLMConfig` or the environment (``VITACPHYS_VLM_BASE_URL``, ``VITACPHYS_VLM_MODEL``,
``VITACPHYS_VLM_API_KEY`` or ``OPENAI_API_KEY``). HTTP uses only the standard library. Transient
failures (connection refused, timeouts, 408/409/425/429/5xx) are retried with exponential backoff
(honouring ``Retry-After``); after the last attempt, or on any other HTTP error, `VLMEndpointError`
names the endpoint and the reason.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import os
import re
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Mapping

import cv2
import numpy as np

from data_pipeline.describers import PreContactView

ENV_BASE_URL = "VITACPHYS_VLM_BASE_URL"
ENV_MODEL = "VITACPHYS_VLM_MODEL"
ENV_API_KEY = "VITACPHYS_VLM_API_KEY"
ENV_TIMEOUT = "VITACPHYS_VLM_TIMEOUT_S"
ENV_RETRIES = "VITACPHYS_VLM_MAX_RETRIES"
DEFAULT_BASE_URL = "https://api.openai.com/v1"
_RETRY_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504})

SYSTEM_PROMPT = """\
You describe an object for a robot hand that is about to grasp it. You are shown five RGB frames \
from a wrist camera, oldest first, all taken strictly before the hand touches the object.

Describe only visible evidence: the object's category, material, surface texture and finish, \
geometry (shape and approximate size), and fill-state cues (for a container: how full it looks and \
whether the contents can be seen). Do not state anything that cannot be seen in these frames: no \
exact weights or dimensions read from nowhere, no brand guesses, nothing about how the object \
feels, deforms or moves when touched.

Then give confidence-aware hypotheses for the object's mass (low, medium or high), stiffness (from \
rigid to very soft) and friction coefficient against silicone fingertips (low, medium or high). \
For each, name the visual cue it rests on and a confidence (low, moderate or high); say low when \
appearance is ambiguous.

Write one plain paragraph of at most 120 words, without lists or markdown.

Example of a good description (follow it):
"A cylindrical clear plastic bottle, about 7 cm wide and 20 cm tall, with a blue screw cap. Water \
is visible inside up to roughly two thirds of its height. The surface is smooth and glossy. \
Hypotheses: mass medium (moderate confidence: a two-thirds-full bottle of this size holds several \
hundred grams of liquid); stiffness fairly rigid while full, though the thin walls may flex (low \
confidence); friction low to medium (moderate confidence: smooth glossy plastic)."

Example of a bad description (never do this):
"The bottle weighs 512 g and squashes by 3 mm when the fingers press it; it felt slippery during \
the lift."
It is bad because it states an exact mass that cannot be seen and describes contact and motion \
that happen after these frames.

Another bad description (never do this):
"It is probably a bottle."
It is bad because it gives no material, geometry or fill-state cues and no hypotheses."""

USER_PROMPT = (
    "Here are the five pre-contact frames, oldest first. Describe the object as instructed."
)


class VLMEndpointError(RuntimeError):
    """The endpoint could not be reached or gave no usable answer (the message names it)."""


@dataclasses.dataclass(frozen=True)
class VLMConfig:
    """Where and how to ask.

    Attributes:
      base_url: API root; requests go to ``<base_url>/chat/completions``.
      model: the model name the endpoint serves.
      api_key: sent as a bearer token when set (local servers usually need none).
      timeout_s: per-request socket timeout.
      max_retries: extra attempts after the first, for transient failures.
      backoff_s, max_backoff_s: waits of backoff_s * 2**attempt, capped.
      image_format: ``png`` (lossless) or ``jpeg`` (smaller requests).
      temperature, max_tokens: sent only when set (some models reject them).
    """

    base_url: str
    model: str
    api_key: str | None = dataclasses.field(default=None, repr=False)
    timeout_s: float = 60.0
    max_retries: int = 4
    backoff_s: float = 1.0
    max_backoff_s: float = 30.0
    image_format: str = "png"
    temperature: float | None = None
    max_tokens: int | None = None

    def __post_init__(self):
        if not re.match(r"^https?://[^/\s]+", self.base_url or ""):
            raise ValueError(f"VLMConfig.base_url={self.base_url!r} must be an http(s) URL")
        if not self.model:
            raise ValueError(f"VLMConfig.model={self.model!r} must be a non-empty model name")
        if not self.timeout_s > 0:
            raise ValueError(f"VLMConfig.timeout_s={self.timeout_s!r} must be > 0")
        if not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"VLMConfig.max_retries={self.max_retries!r} must be an integer >= 0")
        if self.backoff_s < 0 or self.max_backoff_s < 0:
            raise ValueError(
                f"VLMConfig.backoff_s={self.backoff_s!r} and max_backoff_s={self.max_backoff_s!r} "
                "must be >= 0"
            )
        if self.image_format not in ("png", "jpeg"):
            raise ValueError(f"VLMConfig.image_format={self.image_format!r}; expected png or jpeg")

    @property
    def endpoint(self) -> str:
        return self.base_url.rstrip("/") + "/chat/completions"

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides) -> VLMConfig:
        """Fill unset fields from the environment; ``overrides`` win."""
        env = os.environ if environ is None else environ
        values = {
            "base_url": env.get(ENV_BASE_URL) or env.get("OPENAI_BASE_URL") or DEFAULT_BASE_URL,
            "model": env.get(ENV_MODEL, ""),
            "api_key": env.get(ENV_API_KEY) or env.get("OPENAI_API_KEY") or None,
        }
        if env.get(ENV_TIMEOUT):
            values["timeout_s"] = float(env[ENV_TIMEOUT])
        if env.get(ENV_RETRIES):
            values["max_retries"] = int(env[ENV_RETRIES])
        values.update({k: v for k, v in overrides.items() if v is not None})
        if not values["model"]:
            raise ValueError(f"no VLM model configured: set {ENV_MODEL} or pass model=")
        return cls(**values)


def encode_frame(frame_HxWx3: np.ndarray, image_format: str = "png") -> str:
    """One RGB uint8 frame as a ``data:`` URL."""
    bgr = cv2.cvtColor(np.ascontiguousarray(frame_HxWx3), cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if image_format == "jpeg" else []
    ok, buf = cv2.imencode("." + ("jpg" if image_format == "jpeg" else "png"), bgr, params)
    if not ok:
        raise ValueError("could not encode a pre-contact frame")
    return f"data:image/{image_format};base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def build_request(view: PreContactView, config: VLMConfig) -> dict:
    """The chat-completions JSON body for one view (the five frames and the prompt)."""
    content = [{"type": "text", "text": USER_PROMPT}]
    content += [
        {"type": "image_url", "image_url": {"url": encode_frame(f, config.image_format)}}
        for f in view.frames
    ]
    body = {
        "model": config.model,
        "messages": [
            {"role": "system", "content": SYSTEM_PROMPT},
            {"role": "user", "content": content},
        ],
    }
    if config.temperature is not None:
        body["temperature"] = config.temperature
    if config.max_tokens is not None:
        body["max_tokens"] = config.max_tokens
    return body


def _answer_text(payload: object, endpoint: str) -> str:
    try:
        content = payload["choices"][0]["message"]["content"]  # type: ignore[index]
    except (KeyError, IndexError, TypeError):
        raise VLMEndpointError(
            f"{endpoint}: response has no choices[0].message.content: {str(payload)[:300]}"
        ) from None
    if isinstance(content, list):  # some servers return content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    if not isinstance(content, str) or not content.strip():
        raise VLMEndpointError(f"{endpoint}: empty description in response")
    return " ".join(content.split())


@dataclasses.dataclass(frozen=True)
class OpenAICompatibleDescriber:
    """`Describer` backed by an OpenAI-compatible endpoint; ``name`` is ``vlm-<model>``.

    ``sleep`` is the wait between retries (injectable so tests need not wait).
    """

    config: VLMConfig
    sleep: Callable[[float], None] = time.sleep

    @classmethod
    def from_env(
        cls, environ: Mapping[str, str] | None = None, **overrides
    ) -> OpenAICompatibleDescriber:
        return cls(VLMConfig.from_env(environ, **overrides))

    @property
    def name(self) -> str:
        return "vlm-" + re.sub(r"[^A-Za-z0-9_.-]+", "-", self.config.model).strip("-")

    def describe(self, view: PreContactView) -> str:
        body = json.dumps(build_request(view, self.config)).encode("utf-8")
        return _answer_text(self._post(body), self.config.endpoint)

    def _post(self, body: bytes) -> object:
        cfg = self.config
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if cfg.api_key:
            headers["Authorization"] = f"Bearer {cfg.api_key}"
        last = "no attempt made"
        for attempt in range(cfg.max_retries + 1):
            wait = min(cfg.backoff_s * 2**attempt, cfg.max_backoff_s)
            request = urllib.request.Request(
                cfg.endpoint, data=body, headers=headers, method="POST"
            )
            try:
                with urllib.request.urlopen(request, timeout=cfg.timeout_s) as response:
                    raw = response.read()
                try:
                    return json.loads(raw)
                except json.JSONDecodeError:
                    raise VLMEndpointError(
                        f"{cfg.endpoint}: response is not JSON: {raw[:200]!r}"
                    ) from None
            except urllib.error.HTTPError as err:
                detail = err.read()[:300].decode("utf-8", "replace")
                last = f"HTTP {err.code}: {detail}"
                if err.code not in _RETRY_STATUS:
                    raise VLMEndpointError(f"{cfg.endpoint}: {last}") from None
                retry_after = err.headers.get("Retry-After", "") if err.headers else ""
                if retry_after.strip().replace(".", "", 1).isdigit():
                    wait = min(float(retry_after), cfg.max_backoff_s)
            except urllib.error.URLError as err:
                last = f"unreachable ({err.reason})"
            except (TimeoutError, ConnectionError) as err:
                last = f"no answer within {cfg.timeout_s} s ({type(err).__name__})"
            if attempt < cfg.max_retries:
                self.sleep(wait)
        raise VLMEndpointError(
            f"VLM endpoint {cfg.endpoint} failed after {cfg.max_retries + 1} attempts: {last}"
        )
