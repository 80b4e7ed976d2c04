"""Which Ray cluster a job runs on: the ``--cluster`` value, parsed, and the connection.

    local        a Ray instance on this machine with every core (and GPU)
    local:N      ... with N CPU workers
    auto         the cluster this machine belongs to (``ray start`` ran here; RAY_ADDRESS)
    HOST:PORT    a running cluster's GCS address (``ray start --head --port PORT`` on HOST)
    ray://HOST:PORT   a Ray Client server (needs ``ray[client]``)

Every node must see the same files under the same paths: the inputs, the ``--depth`` file and the output
folder (where the work folder lives), e.g. an NFS or Lustre mount. Ray is imported only here and in the driver.
A ``local`` instance listens on the loopback interface only.

The workers get the driver's settings that decide which model files are used (:func:`forwarded_environment`):
``M2S_*`` (the weights folder, revision overrides, cache, verification) and the Hugging Face hub's location and
offline switch. Without them a worker on another node would look for the weights elsewhere, download them, or
load another revision than the driver planned with. Access tokens are not forwarded: a worker that must download
gated weights needs its own ``huggingface-cli login`` (or the weights folder).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

from ..errors import ConfigError


@dataclass(frozen=True)
class ClusterSpec:
    """``kind``: ``local`` | ``auto`` | ``address``; ``cpus`` for local; ``address`` for the others."""

    kind: str
    cpus: int | None = None
    address: str | None = None


def parse_cluster(value: str) -> ClusterSpec:
    """Parse a ``--cluster`` value; ConfigError names what is accepted."""
    text = value.strip()
    if text == "local":
        return ClusterSpec("local")
    match = re.fullmatch(r"local:(\d+)", text)
    if match and int(match.group(1)) >= 1:
        return ClusterSpec("local", cpus=int(match.group(1)))
    if text.startswith("local:"):
        raise ConfigError(f"--cluster {value!r}: local:N needs a number of workers N >= 1")
    if text == "auto":
        return ClusterSpec("auto", address="auto")
    if re.fullmatch(r"(ray://)?[A-Za-z0-9_.\-\[\]:]+:\d+", text):
        return ClusterSpec("address", address=text)
    raise ConfigError(f"--cluster {value!r}: expected local, local:N (N >= 1), auto, HOST:PORT or ray://HOST:PORT")


#: Hugging Face settings forwarded to the workers (where the hub and its cache are, and whether to go online).
HF_SETTINGS = ("HF_HOME", "HF_HUB_CACHE", "HF_HUB_OFFLINE", "HF_ENDPOINT", "HF_HUB_ETAG_TIMEOUT",
               "HF_HUB_DOWNLOAD_TIMEOUT", "HUGGINGFACE_HUB_CACHE")


def forwarded_environment(environ: dict[str, str] | None = None) -> dict[str, str]:
    """The variables of ``environ`` (default: this process's) that the workers must share with the driver."""
    environ = dict(os.environ if environ is None else environ)
    return {k: v for k, v in sorted(environ.items()) if k.startswith("M2S_") or k in HF_SETTINGS}


def connect(spec: ClusterSpec):
    """Connect this process to the cluster (an existing connection is kept); returns the ``ray`` module."""
    if spec.kind == "local":
        # Ray's switch for a single-machine instance: node address 127.0.0.1, every server bound to loopback
        # (read when Ray is first imported)
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise ConfigError("--cluster needs Ray: pip install 'mono2stereo-conv[cluster]'") from None
    if ray.is_initialized():
        return ray
    runtime_env = {"env_vars": forwarded_environment()}
    if spec.kind == "local":
        ray.init(num_cpus=spec.cpus, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
    else:
        try:
            ray.init(address=spec.address, log_to_driver=False, runtime_env=runtime_env)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConfigError(f"--cluster {spec.address}: cannot connect to a Ray cluster ({exc})") from None
    return ray
