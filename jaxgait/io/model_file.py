"""Gait models on disk: one HDF5 file per model or bank of models (no pickle).

Layout (``schema_version`` 2)::

    /                      attrs: format="jaxgait-model", schema_version=2, batch_shape (json),
                                  jaxgait_version, one attribute per static field of GaitModel
                                  (json: step_names, joint_names, parents, end_site_parents, fps,
                                  windows, max_duration, trained_steps, feet)
    /arrays/<field>        one dataset per array field (duration_mean, duration_variance, mean,
                           variance, offsets, end_site_offsets, source_frames,
                           stride_scale), dtype as saved

Version 2 (jaxgait 0.2) stores the models of the rig-independent feature convention (features
relative to the training data's mean pose, ``source_frames``), the duration support
(``max_duration``) and the trained step models. Version-1 files hold features of the old
per-take exponential-map convention, which cannot be converted: they are refused with a message
to retrain.

A bank (leading ``models`` axes) is stored exactly like a single model; its datasets simply
carry the extra leading axes. Extra metadata (e.g. the ``(subject, style)`` keys of a bank) go
in the ``/meta`` group as json attributes, given to :func:`save_model` as ``metadata``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .._version import __version__
from ..errors import JaxgaitError, ModelFileError, SchemaVersionError
from ..model._model import GaitModel
from ..motion._motion import Skeleton
from ._atomic import atomic_path

__all__ = ["save_model", "load_model", "load_model_metadata", "MODEL_SCHEMA_VERSION"]

MODEL_SCHEMA_VERSION = 2
"""Schema of the model files this jaxgait writes (and the newest it reads)."""

_FORMAT = "jaxgait-model"


def array_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(GaitModel) if not f.metadata.get("static", False)]


def static_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(GaitModel) if f.metadata.get("static", False)]


def save_model(
    path: str | os.PathLike, model: GaitModel, *, metadata: Mapping[str, Any] | None = None
) -> Path:
    """Write a :class:`GaitModel` (or a bank of them) to an HDF5 file, atomically.

    The file is written to a temporary file in the same folder, flushed and fsynced, then
    renamed onto ``path``: a crash never leaves a half-written model behind.

    **Arguments:**

    - `path`: destination file (conventionally ``*.h5``); its folder is created if needed.
    - `model`: a GaitModel, possibly with leading `models` axes (a bank).
    - `metadata`: optional json-serialisable values stored in the ``/meta`` group (e.g. the
      ``keys`` of a bank), read back by :func:`load_model_metadata`.

    **Returns:** the path written.

    ```python
    jaxgait.save_model("average.h5", average_model)
    model = jaxgait.load_model("average.h5")
    ```
    """
    if not isinstance(model, GaitModel):
        raise ModelFileError(f"save_model expects a GaitModel; got {type(model).__name__}")
    path = Path(path)
    arrays = {name: np.asarray(getattr(model, name)) for name in array_fields()}
    statics = {name: getattr(model, name) for name in static_fields()}
    metadata = dict(metadata or {})
    if model.training and "training" not in metadata:  # how it was trained, for jaxgait info
        metadata["training"] = json.loads(model.training)
    try:
        meta_json = {k: json.dumps(v) for k, v in metadata.items()}
    except TypeError as e:
        raise ModelFileError(f"save_model metadata must be json-serialisable: {e}") from None

    def write(tmp):
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = _FORMAT
            f.attrs["schema_version"] = MODEL_SCHEMA_VERSION
            f.attrs["batch_shape"] = json.dumps(list(model.batch_shape))
            f.attrs["jaxgait_version"] = __version__
            for name, value in statics.items():
                f.attrs[name] = json.dumps(value)
            group = f.create_group("arrays")
            for name, value in arrays.items():
                group.create_dataset(name, data=value)
            meta = f.create_group("meta")
            for k, v in meta_json.items():
                meta.attrs[k] = v
            f.flush()

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        write(tmp)
    return path


def model_from_fields(arrays: Mapping[str, Any], statics: Mapping[str, Any]) -> GaitModel:
    """A GaitModel from its array fields and its json-decoded static fields (model files and
    checkpoints store them alike)."""
    return GaitModel(
        arrays["duration_mean"],
        arrays["duration_variance"],
        arrays["mean"],
        arrays["variance"],
        fps=float(statics["fps"]),
        step_names=tuple(statics["step_names"]),
        windows=tuple(tuple(w) for w in statics["windows"]),
        offsets=arrays["offsets"],
        end_site_offsets=arrays["end_site_offsets"],
        joint_names=tuple(statics["joint_names"]),
        parents=tuple(statics["parents"]),
        end_site_parents=tuple(statics["end_site_parents"]),
        source_frames=arrays["source_frames"],
        stride_scale=arrays["stride_scale"],
        max_duration=statics["max_duration"],
        trained_steps=tuple(statics["trained_steps"]),
        feet=statics["feet"],
        training=statics.get("training", ""),
    )


def _damaged_file_errors(fn):
    """Raw h5py/json/numpy errors from a damaged file become a ModelFileError naming it."""

    @functools.wraps(fn)
    def wrapper(path, *args, **kwargs):
        try:
            return fn(path, *args, **kwargs)
        except JaxgaitError:
            raise
        except (OSError, RuntimeError, KeyError, TypeError, ValueError, IndexError) as e:
            raise ModelFileError(
                f"{path}: damaged model file ({type(e).__name__}: {e}); re-save the model"
            ) from None

    return wrapper


def _open(path: Path) -> h5py.File:
    if not path.exists():
        raise ModelFileError(f"{path}: no such model file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ModelFileError(
            f"{path}: not a readable HDF5 file (truncated or damaged?): {e}. Re-save the model."
        ) from None
    try:
        fmt = f.attrs.get("format")
        if fmt is None or (fmt.decode() if isinstance(fmt, bytes) else str(fmt)) != _FORMAT:
            name = fmt.decode() if isinstance(fmt, bytes) else str(fmt)
            hint = {"jaxgait-database": ": it is a gait database (train on it: jaxgait train, "
                    "jaxgait.train_gait_models; read it: jaxgait.GaitDatabase.open)",
                    "jaxgait-checkpoint": ": it is a training checkpoint, not a model"
                    }.get(name, "")
            raise ModelFileError(
                f"{path}: not a jaxgait model file (attribute format={fmt!r}, "
                f"expected {_FORMAT!r}){hint}"
            )
        if "schema_version" not in f.attrs:
            raise ModelFileError(f"{path}: has no schema_version attribute; re-save the model")
        try:
            version = int(f.attrs["schema_version"])
        except (TypeError, ValueError):
            raise ModelFileError(
                f"{path}: schema_version {f.attrs['schema_version']!r} is not an integer "
                "(damaged file); re-save the model"
            ) from None
        if version > MODEL_SCHEMA_VERSION:
            raise SchemaVersionError(
                f"{path}: model schema_version {version} is newer than this jaxgait reads "
                f"({MODEL_SCHEMA_VERSION}); upgrade jaxgait"
            )
        if version < MODEL_SCHEMA_VERSION:
            raise SchemaVersionError(
                f"{path}: model schema_version {version} is older than this jaxgait reads "
                f"({MODEL_SCHEMA_VERSION}): its features use the old per-take exponential-map "
                "convention and cannot be converted. Retrain the models with this jaxgait "
                "(jaxgait train / jaxgait adapt, or jaxgait.train_gait_models)"
            )
    except BaseException:
        f.close()
        raise
    return f


@_damaged_file_errors
def load_model(path: str | os.PathLike) -> GaitModel:
    """Read a :class:`GaitModel` (or a bank) written by :func:`save_model`.

    Checks the ``schema_version`` (a file from a newer jaxgait raises
    :class:`~jaxgait.errors.SchemaVersionError`), that every array field is present with
    consistent shapes, and that the static fields parse. Arrays keep their saved dtype.

    **Arguments:**

    - `path`: a file written by :func:`save_model`.

    **Returns:** the GaitModel, with the same leading `models` axes it was saved with.

    ```python
    bank = jaxgait.load_model("bank.h5")
    ```
    """
    path = Path(path)
    with _open(path) as f:
        if "arrays" not in f:
            raise ModelFileError(f"{path}: the /arrays group is missing (damaged file)")
        group = f["arrays"]
        arrays = {}
        for name in array_fields():
            if name not in group:
                raise ModelFileError(f"{path}: dataset /arrays/{name} is missing (damaged file)")
            try:
                arrays[name] = np.asarray(group[name][...])
            except (OSError, KeyError) as e:
                raise ModelFileError(f"{path}: dataset /arrays/{name} is unreadable: {e}") from None
        statics = {}
        for name in static_fields():
            if name not in f.attrs:
                raise ModelFileError(f"{path}: root attribute {name!r} is missing (damaged file)")
            try:
                statics[name] = json.loads(f.attrs[name])
            except (TypeError, ValueError) as e:
                raise ModelFileError(f"{path}: attribute {name!r} is not valid json: {e}") from None
        try:
            batch_shape = tuple(json.loads(f.attrs.get("batch_shape", "[]")))
        except (TypeError, ValueError):
            raise ModelFileError(f"{path}: attribute 'batch_shape' is not valid json") from None
    if arrays["duration_mean"].shape[: len(batch_shape)] != batch_shape:
        raise ModelFileError(
            f"{path}: duration_mean has shape {arrays['duration_mean'].shape}, which does not "
            f"start with the saved batch_shape {batch_shape}"
        )
    for name in ("offsets", "end_site_offsets", "source_frames"):
        if arrays[name].shape[: len(batch_shape)] != batch_shape:
            raise ModelFileError(
                f"{path}: {name} has shape {arrays[name].shape}; expected leading {batch_shape}"
            )
    try:
        model = model_from_fields(arrays, statics)
        first = (0,) * len(batch_shape)  # the skeleton fields must form a Skeleton
        if 0 not in batch_shape:
            Skeleton(model.joint_names, model.parents, np.asarray(model.offsets)[first],
                     model.end_site_parents, np.asarray(model.end_site_offsets)[first])
        return model
    except JaxgaitError as e:
        raise ModelFileError(f"{path}: the stored arrays do not form a GaitModel: {e}") from None
    except (TypeError, ValueError) as e:
        raise ModelFileError(f"{path}: bad static field in model file: {e}") from None


@_damaged_file_errors
def load_model_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The ``metadata`` dict given to :func:`save_model` (empty if none).

    **Arguments:**

    - `path`: a model file.

    **Returns:** dict of json values, e.g. ``{"keys": [["s01", "slow"], ...]}``.
    """
    path = Path(path)
    with _open(path) as f:
        if "meta" not in f:
            return {}
        try:
            return {k: json.loads(v) for k, v in f["meta"].attrs.items()}
        except (TypeError, ValueError) as e:
            raise ModelFileError(f"{path}: /meta attribute is not valid json: {e}") from None
