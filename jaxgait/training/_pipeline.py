"""The paper's training pipeline in one call (:func:`train_gait_models`): average model by
embedded EM, adaptive training, one adapted model per group.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import jax

from ..data._takes import as_training_takes
from ..errors import ConfigurationError, TrainingDataError
from ._adaptation import AdaptationConfig, adapt_all
from ._em import (
    fit_average_model,
    max_duration_for,
)
from ._sat import adaptive_training

__all__ = [
    "train_gait_models",
]


# -------------------------------------------------------------------------------- pipeline
def train_gait_models(
    database,
    *,
    average_style: str = "normal",
    by: Sequence[str] = ("subject", "style"),
    sat_iterations: int = 1,
    em_iterations: int = 10,
    max_duration: int | None = None,
    progress: bool = True,
    group_chunk: int = 8,
    em_callback: Callable | None = None,
    joints: Sequence[str] | None = None,
    feet=None,
    mesh=None,
    adaptation: AdaptationConfig | None = None,
):
    """The paper's training pipeline in one call: average model, SAT, one adapted model per group.

    1. Average model from every subject's ``average_style`` takes (embedded EM).
    2. ``sat_iterations`` of adaptive training over the same takes grouped by subject (0: off).
    3. Adaptation (CSMAPLR + durations + MAP) to every group of ``by`` (default subject x
       style), compiled once and batched over groups.

    **Arguments:**

    - `database`: a GaitDatabase or its path.
    - `max_duration`: default 2.5 x the longest uniform-split state segment over ALL takes.
    - `em_callback`: called with each EM iteration's :class:`EMProgress`.
    - `mesh`: a one-dimensional :class:`jax.sharding.Mesh`: the average model's EM E-step
      splits its takes over the devices (:mod:`jaxgait._sharding`); adaptive training and
      adaptation run on one device (their groups are chunked, ``group_chunk``).
    - `adaptation`: the :class:`AdaptationConfig` of SAT and of the adaptation (default: its
      defaults; a ``max_duration`` of ``None`` becomes this function's).

    **Returns:** ``(average_model, bank, keys)``; ``bank[i]`` is the model of ``keys[i]``.

    ```python
    average, bank, keys = jaxgait.train_gait_models("gait.h5", em_iterations=3, sat_iterations=0)
    fast_s01 = jaxgait.select_model(bank, keys, "s01", "fast")
    ```
    """
    from .._progress import progress_bar as tqdm

    takes, skeleton, fps = as_training_takes(database, style=None, joints=joints, feet=feet)
    if max_duration is None:
        max_duration = max_duration_for(takes, 5)
    fields = ("subject", "style", "take")
    for f in by:
        if f not in fields:
            raise ConfigurationError(f"by fields must be among {fields}; got {f!r}")
    avg_takes = [t for t in takes if getattr(t.key, "style", None) == average_style]
    if not avg_takes:
        styles = sorted({str(getattr(t.key, "style", None)) for t in takes})
        raise TrainingDataError(
            f"no takes of style {average_style!r} for the average model; the database has "
            f"styles {styles} (pass average_style=)")
    adaptation = AdaptationConfig() if adaptation is None else adaptation
    if isinstance(adaptation, AdaptationConfig) and adaptation.max_duration is None:
        adaptation = dataclasses.replace(adaptation, max_duration=int(max_duration))
    bar = tqdm(total=3, desc="train_gait_models", disable=not progress)
    bar.set_postfix_str("average model (EM)")
    average, _ = fit_average_model(
        avg_takes, skeleton, fps=fps, max_duration=max_duration, max_iterations=em_iterations,
        progress=progress, callback=em_callback, feet=feet, mesh=mesh,
    )
    bar.update(1)
    if sat_iterations:
        bar.set_postfix_str("adaptive training")
        sat_groups: dict = {}
        for t in avg_takes:
            sat_groups.setdefault(t.key.subject, []).append(t)
        average = adaptive_training(
            average, sat_groups, iterations=sat_iterations, group_chunk=group_chunk,
            config=adaptation,
        )
    bar.update(1)
    bar.set_postfix_str("adapting every group")
    groups: dict = {}
    for t in takes:
        groups.setdefault(tuple(getattr(t.key, f) for f in by), []).append(t)
    bank, keys = adapt_all(
        average, None, groups=groups, group_chunk=group_chunk, config=adaptation,
        # no inner bar: the outer one says "adapting every group"
    )
    jax.block_until_ready(bank)
    bar.update(1)
    bar.close()
    return average, bank, keys
