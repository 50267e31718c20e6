"""The resumable state of a Monte Carlo study on disk, written after every completed chunk.

:func:`heli_jax.studies.monte_carlo.evaluate` takes a ``checkpoint`` object with two
methods: ``resume(settings) -> Progress | None``, called once before the first
chunk with everything that changes the numbers, and ``save(progress)``, called
after each completed chunk. :class:`Checkpoint` keeps that state in two files
of one directory, per study ``name``:

* ``<name>.samples.bin``: the per-sample results so far, one fixed-size record
  per sample in index order (a NumPy structured dtype). Each save writes only
  the new chunk's records, at their offset, so a save costs O(chunk), not O(N);
* ``<name>.state.npz``: the settings, the number of samples done, the next
  chunk index, the envelope histogram counts and the chunk times (a few MB at
  most, whatever N), written
  atomically (:func:`heli_jax.cli.io.atomic_write_bytes`) *after* the records are
  on disk. The state is the commit point: records past its ``done`` are
  ignored and rewritten on resume, so an interrupt at any moment leaves a
  consistent state.

Resuming with settings that differ from the saved ones raises
:class:`ResumeMismatch` (a ``ValueError``) naming the first difference.
"""
from __future__ import annotations

import io as _io
import json
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..cli import io as hio

__all__ = ["Progress", "Checkpoint", "ResumeMismatch"]

FORMAT = 1  # version of the files' layout


class Progress(NamedTuple):
    """How far a study has come (host arrays).

    Attributes:
      next_chunk: index of the first chunk not yet run.
      done: samples finished, ``min(next_chunk * chunk, N)``.
      stats: field name -> (N,) array; entries ``[:done]`` are final.
      env_counts: (n_t, 2, n_bins) int64 histogram counts so far, or ``None``.
      chunk_s: wall time of each chunk run so far [s].
    """

    next_chunk: int
    done: int
    stats: dict
    env_counts: Any
    chunk_s: list


class ResumeMismatch(ValueError):
    """The saved state belongs to a study with other settings."""


def _first_difference(saved: Any, now: Any, where: str = "") -> str | None:
    if isinstance(saved, dict) and isinstance(now, dict):
        for k in sorted(set(saved) | set(now)):
            d = _first_difference(saved.get(k), now.get(k), f"{where}.{k}" if where else k)
            if d:
                return d
        return None
    return None if saved == now else f"{where} (saved {saved!r}, now {now!r})"


class Checkpoint:
    """Resumable state of one study in ``directory``, files named after ``name``.

    Args:
      directory: where the two files live (created on the first save).
      name: the study's name, e.g. its gain set (a file-name-safe string).
      resume: continue from the saved state if there is one; otherwise (the
        default) any saved state is discarded and the study starts over.
    """

    def __init__(self, directory: str | os.PathLike, name: str, resume: bool = False):
        self.directory = Path(directory)
        self.state_path = self.directory / f"{name}.state.npz"
        self.records_path = self.directory / f"{name}.samples.bin"
        self.want_resume = bool(resume)
        self.resumed_from: int | None = None  # the chunk index resumed at, if any
        self._settings: str | None = None
        self._saved = 0                      # records on disk and committed

    def resume(self, settings: dict) -> Progress | None:
        """The saved :class:`Progress` if resuming and one matches ``settings``, else ``None``.

        ``settings`` must be JSON-serialisable and hold ``"n"`` (the sample
        count).

        Raises:
          ResumeMismatch: if the saved state has other settings or format.
        """
        self._settings = json.dumps(hio.to_jsonable(settings), sort_keys=True)
        self._saved = 0
        if not (self.want_resume and self.state_path.exists()):
            return None
        with np.load(self.state_path, allow_pickle=False) as z:
            saved = json.loads(str(z["settings"]))
            fmt, done, next_chunk = int(z["format"]), int(z["done"]), int(z["next_chunk"])
            dtype = np.dtype([(f, t) for f, t in json.loads(str(z["record_dtype"]))])
            counts = z["env_counts"].astype(np.int64) if z["env_counts"].ndim else None
            chunk_s = [float(v) for v in z["chunk_s"]]
        diff = "file format" if fmt != FORMAT else _first_difference(
            saved, json.loads(self._settings))
        if diff:
            raise ResumeMismatch(f"cannot resume from {self.state_path}: it was saved with "
                                 f"other settings: {diff}")
        records = np.fromfile(self.records_path, dtype, count=done)
        if len(records) != done:
            raise ResumeMismatch(f"cannot resume from {self.state_path}: "
                                 f"{self.records_path.name} holds {len(records)} of the "
                                 f"{done} samples done")
        n = int(settings["n"])
        stats = {}
        for f in dtype.names:
            stats[f] = np.empty(n, dtype[f])
            stats[f][:done] = records[f]
        self._saved = done
        self.resumed_from = next_chunk
        return Progress(next_chunk, done, stats, counts, chunk_s)

    def save(self, progress: Progress) -> None:
        """Write the records of the samples finished since the last save, then the state."""
        if self._settings is None:
            raise RuntimeError("Checkpoint.save before Checkpoint.resume")
        fields = list(progress.stats)
        dtype = np.dtype([(f, progress.stats[f].dtype.str) for f in fields])
        rec = np.empty(progress.done - self._saved, dtype)
        for f in fields:
            rec[f] = progress.stats[f][self._saved:progress.done]
        self.directory.mkdir(parents=True, exist_ok=True)
        fresh = self._saved == 0
        with open(self.records_path, "wb" if fresh else "r+b") as fh:
            fh.seek(self._saved * dtype.itemsize)
            fh.write(rec.tobytes())
            fh.truncate()
            fh.flush()
            os.fsync(fh.fileno())
        buf = _io.BytesIO()
        # as uint32 (exact: a count is at most N < 2^32), uncompressed: compressing the
        # int64 histograms of a 10 s study (5.8 MB) took 0.1 s a chunk
        counts = np.zeros(()) if progress.env_counts is None \
            else np.asarray(progress.env_counts).astype(np.uint32)
        np.savez(buf, format=FORMAT, settings=self._settings, done=progress.done,
                 next_chunk=progress.next_chunk, env_counts=counts,
                 chunk_s=np.asarray(progress.chunk_s, np.float64),
                 record_dtype=json.dumps([[f, dtype[f].str] for f in fields]))
        hio.atomic_write_bytes(self.state_path, buf.getvalue(), staged=False)   # resume state
        self._saved = progress.done

    def remove(self) -> None:
        """Delete the two files (after the study's outputs are written)."""
        for p in (self.state_path, self.records_path):
            p.unlink(missing_ok=True)
