import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from synthetic import dot_dataset  # noqa: E402


@pytest.fixture(scope="session")
def dot_data():
    from training import as_training_data
    return as_training_data(dot_dataset(30, 8, seed=0))


@pytest.fixture(scope="session")
def dot_ctx_data():
    from training import as_training_data
    return as_training_data(dot_dataset(30, 8, seed=1, n_contexts=3))


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory, dot_data):
    from training import profile, train
    out = tmp_path_factory.mktemp("bundle") / "dot"
    train(dot_data, out, profile("tiny"), progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_ctx_bundle(tmp_path_factory, dot_ctx_data):
    from training import profile, train
    out = tmp_path_factory.mktemp("bundle") / "dot_ctx"
    train(dot_ctx_data, out, profile("tiny", use_context=True), progress=False)
    return out
