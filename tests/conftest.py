import hashlib
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture
def tiny_hdf5(tmp_path: Path) -> Path:
    from factories import make_robomimic

    return make_robomimic(tmp_path / "tiny.hdf5")
