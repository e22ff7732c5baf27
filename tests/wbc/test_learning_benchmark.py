"""The tracking learning benchmark (benchmarks/learning.py --quick) passes its own criteria:
MPKPE on the training clips down >= 30 %, episode length up, mean step reward positive."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MOTIONS = ROOT.parent / "shared" / "data" / "motions" / "g1_moves"


@pytest.mark.slow
@pytest.mark.skipif(not MOTIONS.is_dir(), reason=f"real clips absent: {MOTIONS}")
def test_quick_learning_benchmark_shows_tracking_improving(tmp_path):
    spec = importlib.util.spec_from_file_location("learning", ROOT / "benchmarks" / "learning.py")
    learning = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(learning)
    assert learning.main(["--quick", "--out", str(tmp_path)]) == 0
