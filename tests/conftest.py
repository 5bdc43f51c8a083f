import os

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=60, deadline=None)
settings.load_profile("ci")

# service apps in tests start cold (workers on demand) unless a test asks for warm-up (Settings(warm_up=True))
os.environ.setdefault("TRUNKPLAN_WARM_UP", "0")


@pytest.fixture(scope="session", autouse=True)
def _private_data_dir(tmp_path_factory):
    """No test writes the user's data folder: the service's store defaults to a session folder
    (tests that need a store of their own pass ``data_dir``)."""
    import os

    # nor the user's cache of built scenes (planner/scene_cache.py)
    names = {"TRUNKPLAN_DATA_DIR": "trunkplan-data", "TRUNKPLAN_SCENE_CACHE": "trunkplan-scene-cache"}
    old = {k: os.environ.get(k) for k in names}
    for k, folder in names.items():
        os.environ[k] = str(tmp_path_factory.mktemp(folder))
    yield
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


@pytest.fixture(scope="session")
def ray_cluster():
    """A Ray head and one worker node (1 CPU each, token auth) in a private network namespace.

    Test code reaches it with ``ray_cluster.call("_cluster_bodies:NAME", {...})``. Needs root
    (CI runs as root) and Ray (the [ray] extra): without them the cluster tests skip, loudly.
    """
    import os
    import shutil
    from pathlib import Path

    pytest.importorskip("ray", reason="the [ray] extra is not installed: cluster tests SKIPPED")
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        pytest.skip("cluster tests need root and unshare (a private network namespace): SKIPPED")
    from trunkplan.cluster.local import LocalCluster

    tests = str(Path(__file__).parent)
    cluster = LocalCluster(workers=1, num_cpus=1, object_store_mb=100,
                           extra_env={"PYTHONPATH": os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")])})
    cluster.start()
    try:
        yield cluster
    finally:
        cluster.stop()
