import os

# Tests never touch the network.
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("TQDM_DISABLE", "1")

import torch  # noqa: E402

import pytest  # noqa: E402
from corpus import corpus  # noqa: E402, F401 - the real-world file corpus, built once per session

# The test models are tiny: one intra-op thread is faster than two on a 2-core machine (and much faster when
# the cores are shared). The parity goldens were made with one thread too: reduction order changes the last bits.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    # a test that starts worker processes can leave torch's intra-op pool resized; put it back before each test
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    yield


@pytest.fixture()
def tiny_setup(tmp_path, monkeypatch):
    """A weights folder of tiny StereoVGGT checkpoints in the upstream formats, and a spec that builds them."""
    from tiny_specs import tiny_spec, write_tiny_weights

    weights_dir = write_tiny_weights(tmp_path / "weights")
    spec_path = tiny_spec(tmp_path / "specs", "stereovggt")
    monkeypatch.setenv("M2S_SKIP_VERIFY", "1")  # the tiny files do not have the released sizes
    monkeypatch.setenv("M2S_CACHE_DIR", str(tmp_path / "cache"))
    return weights_dir, spec_path


@pytest.fixture()
def progress_env(tmp_path):
    """The environment of a user's ``m2s`` subprocess: progress bars on (no ``TQDM_DISABLE``; tqdm reads it at
    import, so only a fresh process gets its bars back), this checkout first on ``PYTHONPATH``, and the caches
    (``M2S_CACHE_DIR``, ``HF_HOME``) in the test's folder."""
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[1])
    env = {k: v for k, v in os.environ.items() if not k.startswith("TQDM_")}
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])
    env["M2S_CACHE_DIR"] = str(tmp_path / "m2s-cache")
    env["HF_HOME"] = str(tmp_path / "hf-home")
    env.pop("HF_HUB_CACHE", None)
    return env
