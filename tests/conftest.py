import sys
from pathlib import Path

import pytest

# Helper modules beside the tests (factories.py, */..._helpers.py) import by name.
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture
def tiny_hdf5(tmp_path: Path) -> Path:
    from factories import make_robomimic

    return make_robomimic(tmp_path / "tiny.hdf5")
