"""Checkpoints of a simulation: DIR/checkpoint.npz, and stop requests (SIGTERM, Ctrl-C).

A cone run (:func:`dirtcone.model.dem.simulation.run_cone`) hands its whole state, a flat
mapping of arrays, to a callback after its setup, every ``checkpoint_every_s`` of wall
time, and when it stops early; :func:`write_checkpoint` stores it atomically (a run killed
while writing leaves the previous checkpoint whole), with the configuration it belongs
to. ``dirtcone simulate ... --resume`` reads it back (:func:`read_checkpoint`, which
refuses the checkpoint of another configuration) and the run continues to the same final
state as an uninterrupted one, bit for bit.

:class:`StopRequests` defers SIGTERM and Ctrl-C while a run is in progress: the run stops
at its next heat update (or settling chunk), writes its checkpoint and then raises what
the signal would have raised (:class:`~dirtcone.errors.Terminated` for SIGTERM: exit 143;
``KeyboardInterrupt`` for Ctrl-C: exit 130). A second signal acts at once (the last
checkpoint on disk stays whole).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
from pathlib import Path

import numpy as np

from dirtcone.config import to_mapping
from dirtcone.errors import ConfigError, Terminated
from dirtcone.io import atomic_path

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "checkpoint.npz"
#: configuration keys a resumed run may change (the trajectory does not depend on them)
_FREE_KEYS = frozenset({"run.n_threads"})


def _flat(mapping, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for k, v in mapping.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _config_json(cfg) -> str:
    return json.dumps(to_mapping(cfg), sort_keys=True)


def write_checkpoint(path: str | os.PathLike, state: dict[str, np.ndarray], cfg) -> Path:
    """Store ``state`` (and ``cfg``) atomically as an uncompressed .npz file."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **state, **{"checkpoint.config_json": np.array(_config_json(cfg))})
    log.info("simulate: checkpoint written to %s", path)
    return path


def read_checkpoint(path: str | os.PathLike, cfg) -> dict[str, np.ndarray]:
    """The state stored in ``path``; :class:`ConfigError` when it is unreadable or belongs
    to another configuration (naming the keys that differ)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            state = {k: z[k] for k in z.files}
        stored = json.loads(str(state.pop("checkpoint.config_json")))
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"{path}: not a readable simulation checkpoint ({exc}); delete it "
                          f"to start the run again") from exc
    mine, theirs = _flat(to_mapping(cfg)), _flat(stored)
    differ = sorted(k for k in set(mine) | set(theirs)
                    if k not in _FREE_KEYS and mine.get(k) != theirs.get(k))
    if differ:
        shown = ", ".join(f"{k} = {theirs.get(k)!r} there, {mine.get(k)!r} here"
                          for k in differ[:4])
        raise ConfigError(f"{path}: the checkpoint is of another configuration ({shown}"
                          f"{' ...' if len(differ) > 4 else ''}): resume with the same "
                          f"configuration and options, or delete the checkpoint to start "
                          f"again")
    return state


class StopRequests:
    """While active (in the main thread), SIGTERM and SIGINT only set :attr:`signum`;
    :meth:`requested` tells the run to stop, :meth:`exception` is what to raise then."""

    def __init__(self):
        self.signum: int | None = None
        self._saved: dict[int, object] = {}

    def requested(self) -> bool:
        return self.signum is not None

    def exception(self) -> BaseException:
        return Terminated() if self.signum == signal.SIGTERM else KeyboardInterrupt()

    def _handler(self, signum, frame):
        if self.signum is not None:                  # a second request: at once
            raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()
        self.signum = signum
        log.warning("simulate: %s received: stopping at the next heat update, with a "
                    "checkpoint (send it again to stop at once)",
                    signal.Signals(signum).name)

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGTERM, signal.SIGINT):
                self._saved[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._saved.items():
            signal.signal(s, h)
        self._saved.clear()
