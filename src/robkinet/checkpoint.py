"""Checkpoint files: atomic writes and a checksum that catches any corruption on load.

File layout: ``b"RKCKPT1\\n"`` + 64 hex digits of sha256(payload) + ``b"\\n"`` + payload,
where the payload is ``torch.save`` of a plain dict (loaded with ``weights_only=True``).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from pathlib import Path

import torch

from .errors import CheckpointError

__all__ = ["atomic_write_bytes", "atomic_write_json", "save_checkpoint", "load_checkpoint",
           "remove_stale_temporaries"]

_MAGIC = b"RKCKPT1\n"


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: readers see the old
    file or the new one, never a torn one, even if the process is killed mid-write."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        # rename is atomic: a killed process leaves the old file or the new one. No fsync: it
        # guards only against power loss and made DDPG's per-epoch checkpoint (the replay
        # buffer, ~10 MB) take seconds of I/O wait per epoch on this machine.
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def remove_stale_temporaries(directory: str | Path) -> list[Path]:
    """Delete the temporary files that :func:`atomic_write_bytes` leaves in ``directory`` when its
    process is killed mid-write (never the files they were meant to replace); returns them.
    Call it only when no other process writes there (e.g. on resume)."""
    stale = [p for p in Path(directory).glob(".*.tmp") if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def atomic_write_json(path: str | Path, obj) -> None:
    """JSON (indented, sorted keys) written atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Save ``state`` (tensors, numbers, strings, lists, dicts) atomically with a checksum."""
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    digest = hashlib.sha256(payload).hexdigest().encode()
    atomic_write_bytes(path, _MAGIC + digest + b"\n" + payload)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Load a checkpoint written by :func:`save_checkpoint`; raise :class:`CheckpointError`
    naming the file if it is missing, truncated, altered or not a robkinet checkpoint."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint not found: {path}") from None
    except OSError as exc:
        raise CheckpointError(f"checkpoint {path} cannot be read ({exc.strerror})") from None
    head = len(_MAGIC) + 65
    if not raw.startswith(_MAGIC) or len(raw) < head:
        raise CheckpointError(f"{path} is not a robkinet checkpoint (bad header)")
    digest, payload = raw[len(_MAGIC) : head - 1], raw[head:]
    if hashlib.sha256(payload).hexdigest().encode() != digest:
        raise CheckpointError(f"checkpoint {path} is corrupt (checksum mismatch): "
                              "it was truncated or altered; nothing was loaded")
    try:
        state = torch.load(io.BytesIO(payload), map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file
        raise CheckpointError(f"checkpoint {path} cannot be decoded ({type(exc).__name__})"
                              ) from None
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path} does not hold a state dictionary")
    return state
