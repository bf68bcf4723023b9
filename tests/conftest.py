import os

import numpy as np
import pytest

# Compiled libraries of the test run go to a throw-away cache unless the caller chose one.
os.environ.setdefault("RIMLESS_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache",
                                                        "rimless"))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
