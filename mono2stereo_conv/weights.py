"""The one place that finds, downloads and verifies model checkpoints.

Every checkpoint the package can use is a :class:`WeightFile` in :data:`REGISTRY`, keyed by a short name
(``"vggt-1b"``, ``"moge-2-vitl-normal"``, ``"sd2-vae"``, ...). :func:`resolve` turns a key into a local path,
looking in this order:

1. ``weights_dir/<filename>``, then ``weights_dir/<repo_id>/<filename>`` (an offline copy; ``weights_dir`` defaults
   to the environment variable ``M2S_WEIGHTS_DIR``). The second layout is the one the error messages suggest,
   because several SD2 files share names (``config.json``) across repositories.
2. The Hugging Face cache (``huggingface_hub.try_to_load_from_cache`` at the revision; when the pinned revision is
   a commit hash that is not cached, the cached ``main`` snapshot is accepted too, checked by size).
3. A download with ``huggingface_hub.hf_hub_download`` (resumable, into the HF cache, tqdm progress), after
   printing the size and the licence - only when downloads are allowed (``allow_download=None`` means: unless
   ``huggingface_hub.constants.HF_HUB_OFFLINE``, i.e. the ``HF_HUB_OFFLINE`` environment variable as the hub read
   it when imported). Before downloading, one metadata request without retries
   (``huggingface_hub.get_hf_file_metadata``, :data:`PROBE_TIMEOUT_S`) checks that the Hub answers, so that a
   machine without network gets the error at once instead of after the hub's retries.

A checkpoint that cannot be had raises :class:`MissingWeights` (a ``WeightsError``), whose text is a short block
(:func:`missing_block`: why, a table of checkpoint, file, size and licence, the ``m2s weights download`` command,
the URLs and where they go offline); a loader that needs several merges them into one block.

Revision override. ``M2S_REVISION_<KEY>`` (the key upper-cased, ``-`` as ``_``: ``M2S_REVISION_VGGT_1B=main``) or
the ``revision=`` argument of :func:`resolve` (``m2s weights download KEY --revision KEY=REV``) replaces an entry's
pinned revision; a failed download of a pinned revision says so and names the override.

Pinned revisions. Hugging Face commit ids cannot be looked up from the machine this was written on (no network).
Where a full commit id was found in public pages it is pinned and its source is given in the entry's description;
everything else uses ``"main"`` (the branch head at download time), as listed in each entry. No hash was invented:

* ``facebook/VGGT-1B``: ``860abec7937da0a4c03c41d3c269c366e82abdf9``, the commit that ``main`` resolved to in a public
  download log of 2026-02-26 (``.../api/resolve-cache/models/facebook/VGGT-1B/860abec…/config.json``).
* ``Ruicheng/moge-2-vitl-normal``: ``cb0e8bbd6b1e243589717c78e750b1ba4c093acf`` with sha256 ``280741fd…`` and
  1,323,815,904 bytes, as stated by a third-party byte-for-byte mirror (``Azng0/autoshade-mirror-moge-2-vitl-normal``).
* ``stabilityai/stable-diffusion-2``: ``f36c55a3e2d076358c493e274ea779288b664c64``, a commit whose public tree lists
  the ``vae`` safetensors ("Adding `safetensors` variant of this model (#35)", 2022-12-19) and the v-prediction
  scheduler config. Not known to be the current ``main``; the cache fallback above accepts a cached ``main``.
* ``facebook/VGGT-1B-Commercial``, ``Ruicheng/moge-2-vitl``, ``Two-hot/Mono2Stereo``: ``"main"`` (no full commit id
  found; the Mono2Stereo tree page shows the short head ``8fcbd70``, which is not usable as a pin).

Sizes are only given where an exact byte count is known; :func:`verify` checks the size whenever it is known and
the sha256 when it is known (the full hash is computed right after a download and by ``m2s weights verify``;
:func:`resolve` itself checks only the size, which is cheap). ``M2S_SKIP_VERIFY=1`` turns the checks off for a
file that is known to be good but differs from the recorded numbers.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .errors import WeightsError
from .util import file_sha256

__all__ = [
    "REGISTRY",
    "MissingWeights",
    "SD2_TEXT_ENCODER_KEYS",
    "WeightFile",
    "cache_root",
    "default_weights_dir",
    "find_local",
    "get",
    "missing_block",
    "parse_revisions",
    "resolve",
    "resolve_many",
    "revision_for",
    "revision_env_var",
    "verify",
    "weights_url",
]

#: Seconds the pre-download metadata request may take (one request, no retries).
PROBE_TIMEOUT_S = 5.0

_CC_BY_NC = "CC BY-NC 4.0 (non-commercial use only)"
_SD2_REPO = "stabilityai/stable-diffusion-2"
_SD2_REV = "f36c55a3e2d076358c493e274ea779288b664c64"
_SD2_LICENCE = "CreativeML Open RAIL++-M (openrail++)"


@dataclass(frozen=True)
class WeightFile:
    """One file of a Hugging Face model repository.

    Attributes:
        key: the registry key (``m2s weights download <key>``).
        repo_id: ``owner/name`` on the Hugging Face Hub.
        filename: path of the file inside the repository (may contain a sub-folder, e.g. ``vae/config.json``).
        revision: a full commit id when one is pinned, else ``"main"`` (see the module docstring for the sources).
        size_bytes: exact size when known, else None (then only the sha256, if known, is checked).
        license: the licence the user accepts by downloading it.
        sha256: hex digest when known.
        description: what the file is and any caveat about the recorded facts.
    """

    key: str
    repo_id: str
    filename: str
    revision: str
    size_bytes: int | None
    license: str
    sha256: str | None = None
    description: str = ""

    @property
    def url(self) -> str:
        """The direct download URL of the pinned revision."""
        return weights_url(self.repo_id, self.filename, self.revision)


def weights_url(repo_id: str, filename: str, revision: str = "main") -> str:
    """The download URL, ``https://huggingface.co/<repo>/resolve/<rev>/<file>`` (``huggingface_hub.hf_hub_url``,
    so ``HF_ENDPOINT`` is honoured)."""
    from huggingface_hub import hf_hub_url

    return hf_hub_url(repo_id, filename, revision=revision)


def _sd2(key: str, filename: str, description: str) -> WeightFile:
    return WeightFile(key, _SD2_REPO, filename, _SD2_REV, None, _SD2_LICENCE, None, description)


REGISTRY: dict[str, WeightFile] = {
    w.key: w
    for w in [
        WeightFile(
            "vggt-1b",
            "facebook/VGGT-1B",
            "model.pt",
            "860abec7937da0a4c03c41d3c269c366e82abdf9",
            None,  # ~5.03 GB (1,256,537,516 fp32 parameters); exact byte count not known
            _CC_BY_NC,
            None,
            "VGGT-1B bare state dict (1797 keys, fp32, ~5.03 GB). Non-commercial licence; see vggt-1b-commercial. "
            "Revision: what 'main' resolved to in a public download log of 2026-02-26.",
        ),
        WeightFile(
            "vggt-1b-commercial",
            "facebook/VGGT-1B-Commercial",
            "vggt_1B_commercial.pt",
            "main",
            None,
            "VGGT License v1 (commercial use allowed, military use excluded); gated repository: accept the form on "
            "the model page and log in (`hf auth login`) before downloading",
            None,
            "VGGT-1B commercial-licence weights. The FILE NAME IS UNVERIFIED (taken from third-party scripts); if "
            "the download fails, put the checkpoint in the weights folder under this name.",
        ),
        WeightFile(
            "moge-2-vitl-normal",
            "Ruicheng/moge-2-vitl-normal",
            "model.pt",
            "cb0e8bbd6b1e243589717c78e750b1ba4c093acf",
            1_323_815_904,
            "MIT (MoGe code licence; the model card licence was not verified)",
            "280741fd09bc3f403ccff9967784c2a391b52d2c0742ae3efdb21d9f90cc1a01",
            "MoGe-2 ViT-L with normal head, {'model_config', 'model'} (521 keys, fp32). Revision, size and sha256 "
            "as stated by a third-party byte-for-byte mirror.",
        ),
        WeightFile(
            "moge-2-vitl",
            "Ruicheng/moge-2-vitl",
            "model.pt",
            "main",
            None,
            "MIT (MoGe code licence; the model card licence was not verified)",
            None,
            "MoGe-2 ViT-L without normal head, {'model_config', 'model'} (483 keys, fp32).",
        ),
        WeightFile(
            "mono2stereo-unet",
            "Two-hot/Mono2Stereo",
            "mono2stereo.ckpt",
            "main",
            None,  # ~10.4 GB according to the repository tree page
            "not stated (the repository's LICENSE file is empty); research use",
            None,
            "Mono2Stereo stereo-generation UNet checkpoint (~10.4 GB pickle).",
        ),
        _sd2("sd2-vae-config", "vae/config.json", "Stable Diffusion 2 VAE config (diffusers AutoencoderKL)."),
        _sd2("sd2-vae", "vae/diffusion_pytorch_model.safetensors", "Stable Diffusion 2 VAE weights."),
        _sd2("sd2-scheduler-config", "scheduler/scheduler_config.json", "SD2 scheduler config (v-prediction)."),
        _sd2("sd2-unet-config", "unet/config.json", "SD2 UNet config (Mono2Stereo widens conv_in to 12 channels)."),
        _sd2("sd2-text-encoder-config", "text_encoder/config.json", "SD2 CLIP text encoder config."),
        _sd2("sd2-text-encoder", "text_encoder/model.safetensors", "SD2 CLIP text encoder weights."),
        _sd2("sd2-tokenizer-vocab", "tokenizer/vocab.json", "SD2 CLIP tokenizer vocabulary."),
        _sd2("sd2-tokenizer-merges", "tokenizer/merges.txt", "SD2 CLIP tokenizer merges."),
        _sd2("sd2-tokenizer-config", "tokenizer/tokenizer_config.json", "SD2 CLIP tokenizer config."),
        _sd2("sd2-tokenizer-special-tokens", "tokenizer/special_tokens_map.json", "SD2 CLIP special tokens."),
    ]
}

#: The files the empty-prompt embedding needs (text encoder and tokenizer).
SD2_TEXT_ENCODER_KEYS: tuple[str, ...] = (
    "sd2-text-encoder-config",
    "sd2-text-encoder",
    "sd2-tokenizer-vocab",
    "sd2-tokenizer-merges",
    "sd2-tokenizer-config",
    "sd2-tokenizer-special-tokens",
)


def get(key: str | WeightFile) -> WeightFile:
    """The registry entry of ``key`` (a WeightFile is returned unchanged).

    Raises:
        WeightsError: unknown key (the message lists the known ones).
    """
    if isinstance(key, WeightFile):
        return key
    try:
        return REGISTRY[key]
    except KeyError:
        raise WeightsError(f"unknown weights key {key!r}; known keys: {', '.join(REGISTRY)}") from None


def default_weights_dir() -> Path | None:
    """``$M2S_WEIGHTS_DIR`` when set, else None."""
    value = os.environ.get("M2S_WEIGHTS_DIR")
    return Path(value).expanduser() if value else None


def cache_root() -> Path:
    """The one cache folder of this package's derived files (the merged encoder, the empty-prompt embedding):
    ``$M2S_CACHE_DIR``, else ``$XDG_CACHE_HOME/mono2stereo_conv``, else ``~/.cache/mono2stereo_conv``."""
    value = os.environ.get("M2S_CACHE_DIR")
    if value:
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME")
    return (Path(base).expanduser() if base else Path.home() / ".cache") / "mono2stereo_conv"


def _offline() -> bool:
    from huggingface_hub import constants

    return bool(constants.HF_HUB_OFFLINE)


def _skip_verify() -> bool:
    return os.environ.get("M2S_SKIP_VERIFY", "").strip().lower() in ("1", "true", "yes", "on")


def _human(n: int | None) -> str:
    if n is None:
        return "size unknown"
    from tqdm import tqdm

    return tqdm.format_sizeof(n, "B")


def revision_env_var(key: str) -> str:
    """The environment variable that overrides the revision of ``key``: ``M2S_REVISION_VGGT_1B`` for ``vggt-1b``."""
    return "M2S_REVISION_" + "".join(c if c.isalnum() else "_" for c in key.upper())


def revision_for(key: str | WeightFile, override: str | None = None) -> str:
    """The revision to use for ``key``: ``override``, else ``$M2S_REVISION_<KEY>``, else the pinned one."""
    entry = get(key)
    if override:
        return override
    return os.environ.get(revision_env_var(entry.key), "").strip() or entry.revision


def parse_revisions(items: Iterable[str]) -> dict[str, str]:
    """``["vggt-1b=main", ...]`` (the ``--revision`` option) -> {key: revision}; keys are checked.

    Raises:
        WeightsError: an item is not ``KEY=REV`` or names an unknown key.
    """
    out: dict[str, str] = {}
    for item in items:
        key, sep, revision = item.partition("=")
        if not sep or not key.strip() or not revision.strip():
            raise WeightsError(f"--revision expects KEY=REV (e.g. vggt-1b=main), got {item!r}")
        out[get(key.strip()).key] = revision.strip()
    return out


def find_local(key: str | WeightFile, weights_dir: str | Path | None = None) -> Path | None:
    """The offline copy of ``key`` in ``weights_dir`` (either layout), or None."""
    entry = get(key)
    root = Path(weights_dir).expanduser() if weights_dir is not None else default_weights_dir()
    if root is None:
        return None
    for candidate in (root / entry.filename, root / entry.repo_id / entry.filename):
        if candidate.is_file():
            return candidate
    return None


def _find_in_hf_cache(entry: WeightFile, cache_dir: str | Path | None, revision: str | None = None) -> Path | None:
    from huggingface_hub import try_to_load_from_cache

    revision = revision or revision_for(entry)
    revisions = [revision] if revision == "main" else [revision, "main"]
    for candidate in revisions:
        found = try_to_load_from_cache(entry.repo_id, entry.filename, cache_dir=cache_dir, revision=candidate)
        if isinstance(found, str) and Path(found).is_file():  # else None or the "known not to exist" sentinel
            return Path(found)
    return None


class MissingWeights(WeightsError):
    """A checkpoint that is neither here nor downloadable now; ``str()`` is :func:`missing_block` of it alone.

    Attributes: ``entry`` (the :class:`WeightFile`), ``root`` (the weights folder, or None), ``reason`` (why it
    could not be had), ``revision`` (the one asked for), ``hub_failed`` (the Hub was asked and failed: a pinned
    revision may be wrong).
    """

    def __init__(self, entry: WeightFile, root: Path | None, reason: str, revision: str | None = None,
                 hub_failed: bool = False):
        self.entry, self.root, self.reason, self.revision = entry, root, reason, revision or entry.revision
        self.hub_failed = hub_failed
        super().__init__(missing_block([self]))

    def __reduce__(self):  # pickled to and from a cluster's workers
        return MissingWeights, (self.entry, self.root, self.reason, self.revision, self.hub_failed)


def missing_block(missing: list[MissingWeights], *, needed_by: str = "", alternative: str = "") -> str:
    """A block a person reads at a glance: what is missing and why (a table: checkpoint, file, size, licence),
    the one command that fetches it, where its files go offline (with their URLs), and ``alternative``."""
    reasons = list(dict.fromkeys(m.reason for m in missing))
    lines = [f"{needed_by} cannot find its weights:" if needed_by else f"{missing[0].entry.key} is missing:",
             "Why: " + (reasons[0] if len(reasons) == 1 else "; ".join(f"{m.entry.key}: {m.reason}" for m in missing))]
    rows = [("checkpoint", "file", "size", "licence")] + [
        (m.entry.key, f"{m.entry.repo_id}/{m.entry.filename} @ {m.revision[:12]}",
         _human(m.entry.size_bytes).replace("size unknown", "unknown"), m.entry.license) for m in missing]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)) + "  " + r[3] for r in rows]
    overrides = "".join(f" --revision {m.entry.key}={m.revision}" for m in missing if m.revision != m.entry.revision)
    lines.append(f"Fetch, on a machine with network: m2s weights download {' '.join(m.entry.key for m in missing)}"
                 f"{overrides}")
    lines.append("  (then copy its Hugging Face cache, $HF_HUB_CACHE, to this machine)")
    root = str(missing[0].root) if missing[0].root is not None else "<weights folder>"
    lines.append("Offline: download the files into a weights folder, named by --weights-dir or M2S_WEIGHTS_DIR:")
    names = [m.entry.filename for m in missing]
    for m in missing:
        flat = f"  (or {root}/{m.entry.filename})" if names.count(m.entry.filename) == 1 else ""
        lines.append(f"  {weights_url(m.entry.repo_id, m.entry.filename, m.revision)}")
        lines.append(f"    -> {root}/{m.entry.repo_id}/{m.entry.filename}{flat}")
    lines += [_pin_note(m.entry, m.revision) for m in missing if m.revision != "main" and m.hub_failed]
    if alternative:
        lines.append(alternative)
    return "\n".join(lines)


def _pin_note(entry: WeightFile, revision: str) -> str:
    """What to say when a download of a fixed revision fails: the pin may be wrong, and how to override it."""
    return (f"Revision: {entry.key}'s {revision} is pinned (source: `m2s weights list`, the README) and may be "
            f"wrong: override it with {revision_env_var(entry.key)}=main or --revision {entry.key}=<commit or "
            f"branch>")


def _network_errors() -> tuple[type[BaseException], ...]:
    """The exceptions a Hub request raises for an unreachable, refusing or missing server/file (never TypeError
    and friends: a programming error must stay loud)."""
    from huggingface_hub.errors import HfHubHTTPError

    errors: list[type[BaseException]] = [OSError, HfHubHTTPError]
    for module in ("httpx2", "httpx", "requests"):  # the HTTP client of the installed huggingface_hub
        try:
            base = getattr(importlib.import_module(module), "HTTPError", None) or importlib.import_module(
                module).RequestException
        except (ImportError, AttributeError):
            continue
        errors.append(base)
    return tuple(errors)


def _bar_class(progress: bool):
    """tqdm's own class when a bar is asked for: the hub's default bar turns itself off when stderr is no terminal
    (a piped or logged ``m2s weights download`` showed none)."""
    from tqdm.auto import tqdm as _tqdm

    return _tqdm if progress else _silent_tqdm()


def _silent_tqdm():
    from tqdm.auto import tqdm as _tqdm

    class _Silent(_tqdm):  # type: ignore[misc, valid-type]
        def __init__(self, *args, **kwargs):
            kwargs["disable"] = True
            super().__init__(*args, **kwargs)

    return _Silent


def _download(entry: WeightFile, revision: str, root: Path | None, cache_dir, progress: bool) -> Path:
    """Probe the Hub once (no retries, :data:`PROBE_TIMEOUT_S`), then ``hf_hub_download``."""
    from huggingface_hub import get_hf_file_metadata, hf_hub_download
    from huggingface_hub.utils import logging as hub_logging

    # the hub logs through its own handler; without this the root logger prints every line a second time
    hub_logging.disable_propagation()
    network = _network_errors()
    url = weights_url(entry.repo_id, entry.filename, revision)
    try:
        get_hf_file_metadata(url, timeout=PROBE_TIMEOUT_S)
    except network as exc:
        raise MissingWeights(entry, root, f"the Hub did not answer ({type(exc).__name__}: {exc})", revision,
                             hub_failed=True) from exc
    if progress:
        print(f"Downloading {entry.repo_id}/{entry.filename} @ {revision} ({_human(entry.size_bytes)}); "
              f"licence: {entry.license}", file=sys.stderr)
    try:
        return Path(hf_hub_download(entry.repo_id, entry.filename, revision=revision, cache_dir=cache_dir,
                                    tqdm_class=_bar_class(progress)))
    except network as exc:
        raise MissingWeights(entry, root, f"the Hub download failed ({type(exc).__name__}: {exc})", revision,
                             hub_failed=True) from exc


def resolve(
    key: str | WeightFile,
    *,
    weights_dir: str | Path | None = None,
    allow_download: bool | None = None,
    progress: bool = True,
    cache_dir: str | Path | None = None,
    revision: str | None = None,
) -> Path:
    """Return a local path of the checkpoint ``key``, downloading it only if allowed.

    Args:
        key: a :data:`REGISTRY` key or a :class:`WeightFile`.
        weights_dir: folder of offline copies (``<filename>`` or ``<repo_id>/<filename>``); default
            ``$M2S_WEIGHTS_DIR``.
        allow_download: True/False, or None = allowed unless ``HF_HUB_OFFLINE``.
        progress: show the tqdm download bar and print the size/licence line (to stderr).
        cache_dir: Hugging Face cache folder (default: the HF default, ``$HF_HUB_CACHE``).
        revision: override the pinned revision (default :func:`revision_for`: ``$M2S_REVISION_<KEY>`` or the pin).

    Returns:
        The path of a file whose size (when known) matches the registry.

    Raises:
        WeightsError: not found and not downloadable (the message says how to get it), the Hub is unreachable,
            or the file found fails :func:`verify`.
    """
    entry = get(key)
    root = Path(weights_dir).expanduser() if weights_dir is not None else default_weights_dir()
    revision = revision_for(entry, revision)

    local = find_local(entry, root)
    if local is not None:
        verify(entry, local, full_hash=False)
        return local

    cached = _find_in_hf_cache(entry, cache_dir, revision)
    if cached is not None:
        verify(entry, cached, full_hash=False)
        return cached

    if allow_download is None:
        allow_download = not _offline()
    if not allow_download:
        reason = "not in the weights folder or the Hugging Face cache, and downloads are off"
        if _offline():
            reason += " (HF_HUB_OFFLINE is set)"
        raise MissingWeights(entry, root, reason, revision)
    path = _download(entry, revision, root, cache_dir, progress)
    verify(entry, path, full_hash=True)
    return path


def resolve_many(keys: Iterable[str], revisions: Mapping[str, str] | None = None, **kwargs) -> list[Path]:
    """:func:`resolve` of each key, with per-key revision overrides (``--revision KEY=REV``)."""
    revisions = dict(revisions or {})
    return [resolve(key, revision=revisions.get(get(key).key), **kwargs) for key in keys]


def verify(key: str | WeightFile, path: str | Path, *, full_hash: bool = True) -> None:
    """Check ``path`` against the registry entry: size when known, sha256 when known and ``full_hash``.

    Raises:
        WeightsError: the file is missing, has the wrong size or the wrong hash (with what to do).
    """
    entry = get(key)
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{entry.key}: {path} does not exist; run `m2s weights download {entry.key}`")
    if _skip_verify():
        return
    fix = (
        f"delete it and run `m2s weights download {entry.key}` (or download {entry.url}); set M2S_SKIP_VERIFY=1 "
        "only if you know the file is good"
    )
    size = path.stat().st_size
    if entry.size_bytes is not None and size != entry.size_bytes:
        raise WeightsError(
            f"{entry.key}: {path} has {size:,} bytes, expected {entry.size_bytes:,} (truncated or a different "
            f"file); {fix}"
        )
    if full_hash and entry.sha256 is not None:
        actual = file_sha256(path)
        if actual != entry.sha256:
            raise WeightsError(f"{entry.key}: {path} has sha256 {actual}, expected {entry.sha256}; {fix}")


def status(keys: Iterable[str] | None = None, *, weights_dir: str | Path | None = None) -> list[tuple[str, Path | None]]:
    """(key, local path or None) for each key, without downloading anything."""
    out: list[tuple[str, Path | None]] = []
    for key in keys if keys is not None else REGISTRY:
        entry = get(key)
        root = Path(weights_dir).expanduser() if weights_dir is not None else default_weights_dir()
        out.append((entry.key, find_local(entry, root) or _find_in_hf_cache(entry, None)))
    return out
