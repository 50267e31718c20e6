"""heli_jax.studies.mc_checkpoint: the Monte Carlo's resumable state, round trip and refusals (no closed loop)."""
from __future__ import annotations

import numpy as np
import pytest

from heli_jax.studies.mc_checkpoint import Checkpoint, Progress, ResumeMismatch

SETTINGS = {"n": 10, "spec": {"seed": 3, "band": 0.05}, "chunk": 4}


def _progress(done, next_chunk, n=10):
    stats = {"ise": np.arange(n, dtype=np.float64) * 0.5, "success": np.arange(n) % 2 == 0}
    counts = np.full((3, 2, 5), done, np.int64)
    return Progress(next_chunk, done, stats, counts, [0.1] * next_chunk)


def test_saved_chunks_come_back_exactly(tmp_path):
    ck = Checkpoint(tmp_path, "paper")
    assert ck.resume(SETTINGS) is None                  # nothing saved yet
    ck.save(_progress(4, 1))
    ck.save(_progress(8, 2))                           # appends the records of chunk 2
    again = Checkpoint(tmp_path, "paper", resume=True)
    p = again.resume(SETTINGS)
    assert (p.next_chunk, p.done, again.resumed_from) == (2, 8, 2)
    want = _progress(8, 2)
    for f in want.stats:
        np.testing.assert_array_equal(p.stats[f][:8], want.stats[f][:8])
        assert p.stats[f].shape == (10,) and p.stats[f].dtype == want.stats[f].dtype
    np.testing.assert_array_equal(p.env_counts, want.env_counts)
    assert p.chunk_s == [0.1, 0.1]
    again.remove()
    assert not again.state_path.exists() and not again.records_path.exists()


def test_without_resume_a_saved_state_is_ignored(tmp_path):
    ck = Checkpoint(tmp_path, "tuned")
    ck.resume(SETTINGS)
    ck.save(_progress(4, 1))
    assert Checkpoint(tmp_path, "tuned", resume=False).resume(SETTINGS) is None


def test_other_settings_are_refused_naming_the_difference(tmp_path):
    ck = Checkpoint(tmp_path, "paper")
    ck.resume(SETTINGS)
    ck.save(_progress(4, 1))
    other = dict(SETTINGS, spec={"seed": 3, "band": 0.1})
    with pytest.raises(ResumeMismatch, match=r"spec\.band \(saved 0\.05, now 0\.1\)"):
        Checkpoint(tmp_path, "paper", resume=True).resume(other)


def test_a_truncated_record_file_is_refused(tmp_path):
    ck = Checkpoint(tmp_path, "paper")
    ck.resume(SETTINGS)
    ck.save(_progress(8, 2))
    data = ck.records_path.read_bytes()
    ck.records_path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ResumeMismatch, match="holds 4 of the 8 samples"):
        Checkpoint(tmp_path, "paper", resume=True).resume(SETTINGS)
