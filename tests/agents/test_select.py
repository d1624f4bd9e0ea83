from pathlib import Path

import pytest

from racing.agents.select import CheckpointScore, best_checkpoint


def _score(name: str, steps: int, mean_m: float, min_m: float) -> CheckpointScore:
    return CheckpointScore(Path(name), steps, mean_m, min_m, tracks_lapped=0, tracks=3)


def test_best_checkpoint_ranks_by_mean_then_min_then_fewer_steps():
    early, late = _score("early", 100, 2000.0, 50.0), _score("late", 200, 2000.0, 50.0)
    assert best_checkpoint([_score("short", 50, 1999.0, 900.0), late, early]) is early
    assert best_checkpoint([early, _score("steadier", 300, 2000.0, 60.0)]).path == Path("steadier")
    with pytest.raises(ValueError, match="no checkpoints"):
        best_checkpoint([])
