"""``python tests/cluster_driver.py ADDRESS ARGS``: ``m2s ARGS --cluster ADDRESS`` as a separate driver process
connected to the test's Ray instance, its workers instrumented like the test's (tests/cluster_hooks.py)."""

import os
import sys
from pathlib import Path

import ray

from mono2stereo_conv.cli import main

ROOT = Path(__file__).resolve().parents[1]
address, args = sys.argv[1], sys.argv[2:]
env = {"PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")]), "OMP_NUM_THREADS": "1",
       "TQDM_DISABLE": "1", "M2S_TEST_HASH_DIR": os.environ.get("M2S_TEST_HASH_DIR", "")}
env |= {k: os.environ[k] for k in ("M2S_SKIP_VERIFY", "M2S_CACHE_DIR") if k in os.environ}  # tiny checkpoints
ray.init(address=address, log_to_driver=False,
         runtime_env={"env_vars": env, "worker_process_setup_hook": "cluster_hooks.setup"})
sys.exit(main([*args, "--cluster", address]))
