"""Host presets: where an OpenAI-compatible chat-completions server lives and how it treats images.

One setting (``GATEWAY_OPENAI_HOST`` / ``GATEWAY_QWEN_HOST``) picks a preset; any of its values
can still be set by hand (``GATEWAY_QWEN_BASE_URL`` …), which wins over the preset.

The pixel budget is the one the *server's* image processor resizes with: Qwen2.5-VL answers
boxes in pixels of that resized image, so the gateway must resize the same way to map them back
(a 1280×960 frame resized with 1280·28² on the server but 16384·28² here puts a box edge at
x = 1010 some 110 px off).
"""

from __future__ import annotations

from dataclasses import dataclass

PATCH = 28 * 28  # pixels per Qwen-VL image token (14-px patches merged 2×2)
MAX_HF = 16384 * PATCH  # the Hugging Face processor's max_pixels (12 845 056)


@dataclass(frozen=True)
class Host:
    base_url: str
    key_env: str
    """Environment variable holding the API key; empty: the server needs none."""
    model: str
    """A default model in the host's naming style (HF repo ids, lowercase ids, Ollama tags)."""
    image_detail: str | None
    """``detail`` of image parts; None: not sent (only OpenAI defines it)."""
    min_pixels: int
    max_pixels: int
    """The server processor's pixel budget (Qwen2.5-VL boxes are in pixels of its resize)."""


HOSTS: dict[str, Host] = {
    "openai": Host(
        "https://api.openai.com/v1", "OPENAI_API_KEY", "gpt-4o", "auto", 4 * PATCH, MAX_HF
    ),
    # Alibaba Model Studio (DashScope), OpenAI-compatible mode; default budget 1280 tokens/image
    "dashscope-intl": Host(
        "https://dashscope-intl.aliyuncs.com/compatible-mode/v1",
        "DASHSCOPE_API_KEY",
        "qwen2.5-vl-72b-instruct",
        None,
        4 * PATCH,
        1280 * PATCH,
    ),
    "dashscope-cn": Host(
        "https://dashscope.aliyuncs.com/compatible-mode/v1",
        "DASHSCOPE_API_KEY",
        "qwen2.5-vl-72b-instruct",
        None,
        4 * PATCH,
        1280 * PATCH,
    ),
    # `vllm serve Qwen/Qwen2.5-VL-7B-Instruct --port 8010`: the HF processor's defaults
    "vllm": Host(
        "http://127.0.0.1:8010/v1", "", "Qwen/Qwen2.5-VL-7B-Instruct", None, 4 * PATCH, MAX_HF
    ),
    # Ollama's qwen2.5vl image processor caps at 1280 tokens
    "ollama": Host("http://127.0.0.1:11434/v1", "", "qwen2.5vl:7b", None, 4 * PATCH, 1280 * PATCH),
    # llama-server (mtmd): Qwen-VL projectors limited to 8..4096 image tokens
    "llamacpp": Host(
        "http://127.0.0.1:8080/v1", "", "qwen2.5-vl-7b-instruct", None, 8 * PATCH, 4096 * PATCH
    ),
    # LM Studio runs GGUF models on the llama.cpp engine: the same budget
    "lmstudio": Host(
        "http://127.0.0.1:1234/v1", "", "qwen2.5-vl-7b-instruct", None, 8 * PATCH, 4096 * PATCH
    ),
}
