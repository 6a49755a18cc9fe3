"""Checkpoints of long training runs: the model, the iteration, the history, extra state.

The file format lives in ``io/`` with the other file formats; it sits in the training layer
(docs/architecture.md), as it stores the EM's progress reports.

One HDF5 file, written atomically (temporary file in the same folder, fsync, ``os.replace``), so
a run killed while checkpointing leaves the previous checkpoint complete. Layout
(``schema_version`` 1)::

    /                 attrs: format="jaxgait-checkpoint", schema_version=1, iteration,
                             history (json list of EMProgress fields)
    /model            the model, laid out like a model file (jaxgait.io.model_file): attrs
                      batch_shape and the static fields (json); /model/arrays/<field> datasets
    /extra            attrs: json values; datasets: numpy arrays (e.g. an optimiser state)

Resuming the EM: the model of a checkpoint taken after ``k`` iterations, passed as ``init`` to
:func:`jaxgait.training._em.fit_average_model` with ``max_iterations = n - k``, continues the same
deterministic iteration: the result equals an uninterrupted run of ``n`` iterations.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..errors import JaxgaitError, ModelFileError, SchemaVersionError
from ..model._model import GaitModel
from ..training._em import EMProgress
from ._atomic import atomic_path
from .model_file import array_fields, model_from_fields, static_fields

__all__ = ["Checkpoint", "save_checkpoint", "load_checkpoint", "CHECKPOINT_SCHEMA_VERSION"]

CHECKPOINT_SCHEMA_VERSION = 2
_FORMAT = "jaxgait-checkpoint"


@dataclass(frozen=True)
class Checkpoint:
    """What :func:`load_checkpoint` returns."""

    model: GaitModel
    iteration: int
    history: list[EMProgress] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


def _history_json(history) -> str:
    out = []
    for h in history or []:
        out.append(asdict(h) if isinstance(h, EMProgress) else dict(h))
    return json.dumps(out)


def _history_from_json(text: str) -> list[EMProgress]:
    return [
        EMProgress(
            iteration=int(h["iteration"]), log_likelihood=float(h["log_likelihood"]),
            per_frame=float(h["per_frame"]), relative_improvement=float(h["relative_improvement"]),
            empty_states=tuple((str(m), int(s)) for m, s in h["empty_states"]),
            failed_takes=int(h["failed_takes"]),
            unconverged_durations=int(h.get("unconverged_durations", 0)),
        )
        for h in json.loads(text)
    ]


def save_checkpoint(
    path: str | os.PathLike,
    *,
    model: GaitModel,
    iteration: int,
    history=(),
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write a training checkpoint atomically (a crash keeps the previous one complete).

    **Arguments:**

    - `path`: the checkpoint file (replaced atomically).
    - `model`: the current :class:`jaxgait.GaitModel` (or bank).
    - `iteration`: how many iterations produced `model`.
    - `history`: the :class:`EMProgress` reports so far.
    - `extra`: json values or numpy arrays to keep (seeds, configuration, optimiser state).

    **Returns:** the path written.

    ```python
    hist = []
    model = train_average_model("gait.h5", max_iterations=2, callback=hist.append, progress=False)
    save_checkpoint("run.ckpt.h5", model=model, iteration=len(hist), history=hist,
                    extra={"seed": 0})
    ```
    """
    if not isinstance(model, GaitModel):
        raise ModelFileError(f"save_checkpoint expects a GaitModel; got {type(model).__name__}")
    path = Path(path)
    arrays = {name: np.asarray(getattr(model, name)) for name in array_fields()}
    statics = {name: json.dumps(getattr(model, name)) for name in static_fields()}
    extra = dict(extra or {})
    try:
        history_text = _history_json(history)
        extra_json = {k: json.dumps(v) for k, v in extra.items() if not isinstance(v, np.ndarray)}
    except TypeError as e:
        raise ModelFileError(f"checkpoint history/extra must be json-serialisable: {e}") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = _FORMAT
            f.attrs["schema_version"] = CHECKPOINT_SCHEMA_VERSION
            f.attrs["iteration"] = int(iteration)
            f.attrs["history"] = history_text
            g = f.create_group("model")
            g.attrs["batch_shape"] = json.dumps(list(model.batch_shape))
            for name, value in statics.items():
                g.attrs[name] = value
            a = g.create_group("arrays")
            for name, value in arrays.items():
                a.create_dataset(name, data=value)
            e = f.create_group("extra")
            for k, v in extra.items():
                if isinstance(v, np.ndarray):
                    e.create_dataset(k, data=v)
                else:
                    e.attrs[k] = extra_json[k]
            f.flush()
    return path


def load_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint` (schema version checked).

    **Arguments:**

    - `path`: the checkpoint file.

    **Returns:** a :class:`Checkpoint` (``model``, ``iteration``, ``history``, ``extra``).

    **Raises:** :class:`jaxgait.ModelFileError` (or :class:`jaxgait.SchemaVersionError`) naming
    the file for a missing, damaged or foreign file.

    ```python
    save_checkpoint("run.ckpt.h5", model=average, iteration=3)   # e.g. written by an EM callback
    ckpt = load_checkpoint("run.ckpt.h5")
    train, skeleton, fps = jaxgait.internal.convert_takes(takes, step_names=STEP_MODELS,
                                                          model=ckpt.model)
    model, _ = fit_average_model(train, skeleton, fps=fps, init=ckpt.model,
                                 max_iterations=5 - ckpt.iteration)
    ```
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such checkpoint file")
    try:
        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format")
            fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
            if fmt != _FORMAT:
                raise ModelFileError(
                    f"{path}: not a jaxgait checkpoint (format={fmt!r}, expected {_FORMAT!r})"
                )
            version = int(f.attrs["schema_version"])
            if version != CHECKPOINT_SCHEMA_VERSION:
                why = ("its model uses the old per-take exponential-map features and cannot "
                       "be converted: restart the training" if version < CHECKPOINT_SCHEMA_VERSION
                       else "upgrade jaxgait")
                raise SchemaVersionError(
                    f"{path}: checkpoint schema_version {version}; this jaxgait reads "
                    f"{CHECKPOINT_SCHEMA_VERSION} ({why})"
                )
            g = f["model"]
            arrays = {n: np.asarray(g["arrays"][n][...]) for n in array_fields()}
            statics = {n: json.loads(g.attrs[n]) for n in static_fields()}
            batch_shape = tuple(json.loads(g.attrs["batch_shape"]))
            iteration = int(f.attrs["iteration"])
            history = _history_from_json(f.attrs["history"])
            extra: dict[str, Any] = {k: json.loads(v) for k, v in f["extra"].attrs.items()}
            extra.update({k: np.asarray(d[...]) for k, d in f["extra"].items()})
        model = model_from_fields(arrays, statics)
        if model.batch_shape != batch_shape:
            raise ModelFileError(f"{path}: model shape {model.batch_shape} != {batch_shape}")
    except JaxgaitError as e:
        if str(path) in str(e):
            raise
        raise ModelFileError(f"{path}: damaged checkpoint: {e}") from None
    except (OSError, RuntimeError, KeyError, TypeError, ValueError, IndexError) as e:
        raise ModelFileError(
            f"{path}: damaged checkpoint ({type(e).__name__}: {e}); use an older checkpoint"
        ) from None
    return Checkpoint(model, iteration, history, extra)
