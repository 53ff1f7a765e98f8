"""One base for batches of per-sample columns (samples, firmware estimates, estimator outputs).

A column batch is a frozen dataclass whose fields are numpy arrays with the
samples along the first axis.  Each field is declared with :func:`column`,
which records its dtype and trailing shape, so that :meth:`ColumnBatch.empty`
can build a batch of zero rows and ``concat([])`` works for every kind.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, Self

import numpy as np


def column(dtype: Any = np.float64, *shape: int) -> Any:
    """A dataclass field holding one column of ``dtype`` and trailing ``shape``."""
    return dataclasses.field(metadata={"dtype": np.dtype(dtype), "shape": tuple(shape)})


class ColumnBatch:
    """Mixin for frozen dataclasses of per-sample arrays: ``len``, ``select``, ``concat``, ``empty``."""

    __slots__ = ()

    def __len__(self) -> int:
        first = dataclasses.fields(self)[0]  # type: ignore[arg-type]
        return int(getattr(self, first.name).shape[0])

    def select(self, index: np.ndarray | slice) -> Self:
        """The rows at ``index`` (a slice, a boolean mask or integer positions)."""
        return type(self)(*(getattr(self, f.name)[index] for f in dataclasses.fields(self)))  # type: ignore[arg-type]

    @classmethod
    def empty(cls) -> Self:
        """A batch of zero rows with every column's dtype and shape."""
        return cls(*(np.zeros((0, *f.metadata["shape"]), f.metadata["dtype"])
                     for f in dataclasses.fields(cls)))  # type: ignore[arg-type]

    @classmethod
    def concat(cls, parts: Sequence[Self]) -> Self:
        """The rows of ``parts`` one after the other; ``concat([])`` is :meth:`empty`."""
        if not parts:
            return cls.empty()
        if len(parts) == 1:
            return parts[0]
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts])
                     for f in dataclasses.fields(cls)))  # type: ignore[arg-type]
