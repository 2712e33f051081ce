"""What the CLIP and the yes/no VLM scorers share about the model hub: whether a download can work at all."""

from __future__ import annotations

import os
import socket
from urllib.parse import urlparse

#: How long to try the hub's port before calling it unreachable.
HUB_PROBE_TIMEOUT_S = 3.0


def env_flag(name: str) -> bool:
    return os.environ.get(name, "").strip().upper() in {"1", "ON", "YES", "TRUE"}


def why_no_download() -> str | None:
    """A reason a download cannot work, found in well under a second; None when it may work.

    huggingface_hub retries an unreachable hub for ~25 s per file, and open_clip asks for two
    files, so a machine without network would wait close to a minute for a certain failure.
    """
    if env_flag("HF_HUB_OFFLINE"):
        return "HF_HUB_OFFLINE is set"
    try:
        from huggingface_hub import constants as hf_constants

        if hf_constants.HF_HUB_OFFLINE:
            return "huggingface_hub is in offline mode"
    except ImportError:
        return "huggingface_hub is not installed"
    if any(os.environ.get(k) for k in ("HTTPS_PROXY", "https_proxy", "ALL_PROXY", "all_proxy")):
        return None  # a proxy may reach what a direct connection cannot; let the download try
    endpoint = urlparse(os.environ.get("HF_ENDPOINT", "https://huggingface.co"))
    host, port = endpoint.hostname, endpoint.port or (80 if endpoint.scheme == "http" else 443)
    try:
        socket.create_connection((host, port), timeout=HUB_PROBE_TIMEOUT_S).close()
    except OSError as error:
        return f"cannot reach {host}:{port} ({error})"
    return None
