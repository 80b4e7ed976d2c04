"""weights.py: registry, resolution order (weights dir, HF cache), offline errors, verification."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import pytest

from mono2stereo_conv import weights
from mono2stereo_conv.errors import WeightsError


def _fake_entry(size: int | None = None, sha: str | None = None, revision: str = "main") -> weights.WeightFile:
    return weights.WeightFile(
        key="fake-model",
        repo_id="someone/fake-model",
        filename="sub/model.bin",
        revision=revision,
        size_bytes=size,
        license="test licence",
        sha256=sha,
    )


def _make_hf_cache(cache_dir, repo_id: str, filename: str, payload: bytes, commit: str, ref: str | None = "main"):
    """Build the huggingface_hub cache layout: models--a--b/{refs/<ref>, snapshots/<commit>/<file>, blobs/}."""
    repo_dir = cache_dir / ("models--" + repo_id.replace("/", "--"))
    blob = hashlib.sha256(payload).hexdigest()
    (repo_dir / "blobs").mkdir(parents=True)
    (repo_dir / "blobs" / blob).write_bytes(payload)
    target = repo_dir / "snapshots" / commit / filename
    target.parent.mkdir(parents=True)
    target.write_bytes(payload)
    if ref is not None:
        (repo_dir / "refs").mkdir()
        (repo_dir / "refs" / ref).write_text(commit)
    return target


def test_registry_has_the_required_keys_and_no_invented_hashes():
    required = {
        "vggt-1b", "vggt-1b-commercial", "moge-2-vitl-normal", "moge-2-vitl", "mono2stereo-unet", "sd2-vae-config",
        "sd2-vae", "sd2-scheduler-config", "sd2-unet-config", *weights.SD2_TEXT_ENCODER_KEYS,
    }
    assert required <= set(weights.REGISTRY)
    for key, entry in weights.REGISTRY.items():
        assert entry.key == key
        # a revision is either a branch name or a full 40-hex commit id, never a short hash
        assert entry.revision == "main" or (len(entry.revision) == 40 and int(entry.revision, 16) >= 0)
        assert entry.url == f"https://huggingface.co/{entry.repo_id}/resolve/{entry.revision}/{entry.filename}"
    assert "non-commercial" in weights.REGISTRY["vggt-1b"].license
    assert "UNVERIFIED" in weights.REGISTRY["vggt-1b-commercial"].description


def test_unknown_key_lists_known_ones():
    with pytest.raises(WeightsError, match="vggt-1b"):
        weights.get("no-such-model")


@pytest.mark.parametrize("layout", ["flat", "repo"])
def test_resolve_from_weights_dir(tmp_path, layout):
    entry = _fake_entry(size=5)
    base = tmp_path if layout == "flat" else tmp_path / entry.repo_id
    target = base / entry.filename
    target.parent.mkdir(parents=True)
    target.write_bytes(b"12345")
    assert weights.resolve(entry, weights_dir=tmp_path, allow_download=False) == target


def test_resolve_from_env_weights_dir(tmp_path, monkeypatch):
    entry = _fake_entry()
    target = tmp_path / entry.filename
    target.parent.mkdir(parents=True)
    target.write_bytes(b"x")
    monkeypatch.setenv("M2S_WEIGHTS_DIR", str(tmp_path))
    assert weights.resolve(entry, allow_download=False) == target


def test_resolve_from_hf_cache_with_pinned_revision(tmp_path):
    commit = "a" * 40
    entry = _fake_entry(revision=commit)
    target = _make_hf_cache(tmp_path / "hub", entry.repo_id, entry.filename, b"weights", commit, ref=None)
    found = weights.resolve(entry, weights_dir=tmp_path / "empty", allow_download=False, cache_dir=tmp_path / "hub")
    assert found == target and found.read_bytes() == b"weights"


def test_resolve_from_hf_cache_main_fallback(tmp_path):
    # the pinned commit is not cached, but a snapshot of `main` is: accepted (sizes still checked)
    entry = _fake_entry(size=7, revision="b" * 40)
    target = _make_hf_cache(tmp_path / "hub", entry.repo_id, entry.filename, b"weights", "c" * 40, ref="main")
    assert weights.resolve(entry, allow_download=False, cache_dir=tmp_path / "hub") == target
    with pytest.raises(WeightsError, match="7 bytes|expected 8"):
        weights.resolve(replace(entry, size_bytes=8), allow_download=False, cache_dir=tmp_path / "hub")


def test_offline_error_message_is_actionable(tmp_path):
    entry = weights.REGISTRY["vggt-1b"]
    with pytest.raises(WeightsError) as info:
        weights.resolve("vggt-1b", weights_dir=tmp_path, cache_dir=tmp_path / "hub")  # allow_download=None
    msg = str(info.value)
    assert entry.url in msg
    assert "m2s weights download vggt-1b" in msg
    assert f"{tmp_path}/facebook/VGGT-1B/model.pt" in msg
    assert "HF_HUB_OFFLINE" in msg and entry.license in msg


def _online(monkeypatch):
    """Pretend downloads are allowed (the suite runs with HF_HUB_OFFLINE=1, read by the hub at import)."""
    from huggingface_hub import constants

    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)


def _no_network(monkeypatch):
    """The Hub is unreachable: the metadata probe fails as httpx does without a route; records the calls."""
    import huggingface_hub

    calls = {"probe": 0, "download": 0}

    def probe(url, **kwargs):
        calls["probe"] += 1
        assert kwargs.get("timeout") == weights.PROBE_TIMEOUT_S and "retry_on_errors" not in kwargs
        raise ConnectionError("[Errno 101] Network is unreachable")

    def download(*args, **kwargs):
        calls["download"] += 1
        raise AssertionError("no download may start when the Hub did not answer the probe")

    monkeypatch.setattr(huggingface_hub, "get_hf_file_metadata", probe)
    monkeypatch.setattr(huggingface_hub, "hf_hub_download", download)
    return calls


def test_offline_missing_checkpoint_fails_at_once_without_network_calls(tmp_path, monkeypatch):
    # HF_HUB_OFFLINE=1 (conftest) and an empty cache: the actionable error, and no request is even tried
    calls = _no_network(monkeypatch)
    entry = weights.REGISTRY["moge-2-vitl-normal"]
    with pytest.raises(WeightsError) as info:
        weights.resolve(entry.key, weights_dir=tmp_path, cache_dir=tmp_path / "hub")
    msg = str(info.value)
    assert calls == {"probe": 0, "download": 0}
    assert "HF_HUB_OFFLINE" in msg and entry.url in msg and f"m2s weights download {entry.key}" in msg
    assert f"{tmp_path}/Ruicheng/moge-2-vitl-normal/model.pt" in msg and msg.count(entry.url) == 1


def test_unreachable_hub_fails_after_one_probe_and_hub_logs_print_once(tmp_path, monkeypatch):
    import logging

    from huggingface_hub.utils import logging as hub_logging

    _online(monkeypatch)
    calls = _no_network(monkeypatch)
    entry = _fake_entry()
    with pytest.raises(WeightsError, match="did not answer.*ConnectionError") as info:
        weights.resolve(entry, weights_dir=tmp_path, progress=False)  # allow_download=None and not offline
    assert calls == {"probe": 1, "download": 0}  # one request without retries, then the error
    assert "m2s weights download fake-model" in str(info.value)
    # a hub log line reaches the hub's own handler only, not the root logger's as well
    seen = []
    catcher = logging.Handler()
    catcher.emit = seen.append
    logging.getLogger().addHandler(catcher)
    try:
        hub_logging.get_logger("huggingface_hub.file_download").warning("Retrying in 1s")
    finally:
        logging.getLogger().removeHandler(catcher)
    assert seen == [] and hub_logging.get_logger().handlers


def test_failed_pinned_download_names_the_override(tmp_path, monkeypatch):
    """A local Hub (tests/fake_hub.py) that does not know the pinned revision: huggingface_hub's own 404 handling,
    whatever HTTP client it uses, becomes the message naming the override; the override is what is asked for."""
    from fake_hub import FakeHub
    from huggingface_hub import constants

    _online(monkeypatch)
    pinned = _fake_entry(revision="d" * 40)
    with FakeHub({(pinned.repo_id, pinned.filename): b"weights"}, missing_revisions=("d" * 40, "e" * 40)) as hub:
        monkeypatch.setattr(constants, "ENDPOINT", hub.endpoint)
        monkeypatch.setattr(constants, "HUGGINGFACE_CO_URL_TEMPLATE",
                            hub.endpoint + "/{repo_id}/resolve/{revision}/{filename}")
        with pytest.raises(WeightsError) as info:
            weights.resolve(pinned, weights_dir=tmp_path, progress=False, cache_dir=tmp_path / "hub")
        msg = str(info.value)
        asked = lambda: [path for _, path in hub.requests if "/resolve/" in path]  # noqa: E731
        assert "d" * 40 in asked()[0] and "is pinned" in msg and "RevisionNotFound" in msg
        assert "M2S_REVISION_FAKE_MODEL=main" in msg and "--revision fake-model=" in msg
        # the override is used for the request (and the local Hub has that revision)
        monkeypatch.setenv("M2S_REVISION_FAKE_MODEL", "main")
        got = weights.resolve(pinned, weights_dir=tmp_path, progress=False, cache_dir=tmp_path / "hub")
        assert got.read_bytes() == b"weights" and "/resolve/main/sub/model.bin" in asked()[-1]
        with pytest.raises(WeightsError, match="is pinned"):
            weights.resolve(pinned, weights_dir=tmp_path, progress=False, revision="e" * 40)
        assert "e" * 40 in asked()[-1]


def test_programming_errors_are_not_reported_as_failed_downloads(tmp_path, monkeypatch):
    import huggingface_hub

    _online(monkeypatch)
    monkeypatch.setattr(huggingface_hub, "get_hf_file_metadata", lambda url, **kw: None)

    def download(*args, **kwargs):
        raise TypeError("hf_hub_download() got an unexpected keyword argument 'tqdm_class'")

    monkeypatch.setattr(huggingface_hub, "hf_hub_download", download)
    with pytest.raises(TypeError, match="tqdm_class"):
        weights.resolve(_fake_entry(), weights_dir=tmp_path, progress=False)


def test_revision_override_parsing_and_env_var():
    assert weights.revision_env_var("vggt-1b") == "M2S_REVISION_VGGT_1B"
    assert weights.parse_revisions(["vggt-1b=main", "moge-2-vitl = abc"]) == {"vggt-1b": "main", "moge-2-vitl": "abc"}
    for bad in ("vggt-1b", "=main", "vggt-1b=", "nope=main"):
        with pytest.raises(WeightsError):
            weights.parse_revisions([bad])
    assert weights.revision_for("vggt-1b") == weights.REGISTRY["vggt-1b"].revision
    assert weights.revision_for("vggt-1b", "main") == "main"


def test_sizes_are_formatted_by_tqdm():
    assert weights._human(1_323_815_904) == "1.32GB"
    assert weights._human(None) == "size unknown"


def test_verify_catches_wrong_size_and_hash(tmp_path, monkeypatch):
    path = tmp_path / "model.bin"
    path.write_bytes(b"abcdef")
    good_sha = hashlib.sha256(b"abcdef").hexdigest()
    weights.verify(_fake_entry(size=6, sha=good_sha), path)
    with pytest.raises(WeightsError, match="6 bytes, expected 7"):
        weights.verify(_fake_entry(size=7), path)
    with pytest.raises(WeightsError, match="sha256"):
        weights.verify(_fake_entry(size=6, sha="0" * 64), path)
    weights.verify(_fake_entry(size=6, sha="0" * 64), path, full_hash=False)  # size-only check passes
    with pytest.raises(WeightsError, match="does not exist"):
        weights.verify(_fake_entry(), tmp_path / "missing.bin")
    monkeypatch.setenv("M2S_SKIP_VERIFY", "1")
    weights.verify(_fake_entry(size=7), path)


def test_resolve_rejects_wrong_size_in_weights_dir(tmp_path):
    entry = _fake_entry(size=100)
    target = tmp_path / entry.filename
    target.parent.mkdir(parents=True)
    target.write_bytes(b"short")
    with pytest.raises(WeightsError, match="expected 100"):
        weights.resolve(entry, weights_dir=tmp_path, allow_download=False)


# --- m2s weights -------------------------------------------------------------------------------------------------------
def test_cli_list_download_verify(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from mono2stereo_conv.cli.weights import weights_group

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    runner = CliRunner()
    listed = runner.invoke(weights_group, ["list", "--weights-dir", str(tmp_path)])
    assert listed.exit_code == 0 and "vggt-1b" in listed.output and "not downloaded" in listed.output
    failed = runner.invoke(weights_group, ["download", "moge-2-vitl-normal", "--weights-dir", str(tmp_path)])
    # missing weights exit with 2, as `m2s convert` does
    assert failed.exit_code == 2 and "m2s weights download moge-2-vitl-normal" in failed.output
    unknown = runner.invoke(weights_group, ["download", "nope"])
    assert unknown.exit_code == 2 and "unknown weights key" in unknown.output
    bad_revision = runner.invoke(weights_group, ["download", "vggt-1b", "--revision", "vggt-1b"])
    assert bad_revision.exit_code == 2 and "KEY=REV" in bad_revision.output
    overridden = runner.invoke(weights_group, ["list"], env={"M2S_REVISION_VGGT_1B": "main"})
    assert "@ main (overridden by M2S_REVISION_VGGT_1B)" in overridden.output
    # a truncated MoGe-2 file in the weights folder fails verification (the registry knows its size)
    bad = tmp_path / "Ruicheng" / "moge-2-vitl-normal" / "model.pt"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"truncated")
    verified = runner.invoke(weights_group, ["verify", "moge-2-vitl-normal", "--weights-dir", str(tmp_path)])
    assert verified.exit_code == 2 and "FAILED" in verified.output and "1,323,815,904" in verified.output
    missing = runner.invoke(weights_group, ["verify", "vggt-1b", "--weights-dir", str(tmp_path)])
    assert missing.exit_code == 2 and "MISSING" in missing.output


def test_cli_merge_without_weights_exits_2(tmp_path):
    from click.testing import CliRunner

    from mono2stereo_conv.cli.weights import merge_command

    result = CliRunner().invoke(merge_command, ["--weights-dir", str(tmp_path)])
    assert result.exit_code == 2 and "m2s weights download vggt-1b" in result.output


def test_revisions_in_the_config_reach_every_model_loader(tmp_path, monkeypatch):
    """``--revision`` / ``depth.revisions`` is part of the config (so a cluster's workers get it) and is what the
    StereoVGGT source and the Mono2Stereo filler ask the resolver for."""
    from click.testing import CliRunner

    from mono2stereo_conv.cli import main
    from mono2stereo_conv.config import ConfigError, DepthConfig, build_config
    from mono2stereo_conv.converter import StereoConverter
    from mono2stereo_conv.depth.stereovggt_source import StereoVGGTSource

    assert DepthConfig(revisions={"vggt-1b": "main"}).revisions == (("vggt-1b", "main"),)
    assert DepthConfig(revisions=["vggt-1b=abc", "moge-2-vitl-normal=def"]).revisions == (
        ("moge-2-vitl-normal", "def"), ("vggt-1b", "abc"))
    with pytest.raises(ConfigError, match="depth.revisions: unknown weights key 'nope'"):
        DepthConfig(revisions=["nope=1"])
    asked = {}

    def resolve(key, **kwargs):
        asked[weights.get(key).key] = kwargs.get("revision")
        raise WeightsError(f"{key}: not here (test)")

    monkeypatch.setattr(weights, "resolve", resolve)
    cfg = build_config(overrides={"depth": {"revisions": ["vggt-1b=abc"]}, "device": "cpu"})
    with pytest.raises(WeightsError):
        StereoVGGTSource.from_config(cfg.depth, device="cpu").load()
    assert asked == {"vggt-1b": "abc", "moge-2-vitl-normal": None}
    filling = build_config(overrides={"depth": {"source": "file", "path": str(tmp_path / "d.mkv"),
                                                "revisions": ["sd2-text-encoder-config=xyz"]},
                                      "fill": {"method": "mono2stereo"}, "device": "cpu"})
    with pytest.raises(WeightsError):
        StereoConverter(filling)._make_filler()
    assert asked["sd2-text-encoder-config"] == "xyz"  # the filler's first file
    r = CliRunner().invoke(main, ["convert", str(tmp_path / "in.mp4"), "-o", str(tmp_path / "o.mkv"),
                                  "--revision", "vggt-1b=main", "--revision", "nope=1"])
    assert r.exit_code != 0 and "unknown weights key 'nope'" in r.output
