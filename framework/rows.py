"""The per-frame rows of a run (``frames.csv``), stored as columns so that a long take
does not grow the process by a Python dict per frame.

``RowStore`` behaves as the list of row dicts it replaces: ``append(row)``, ``len``,
iteration and indexing give ``{key: value}`` dicts with exactly the keys the row was
given (a key a row lacks stays missing, it does not become NaN). Numbers are kept as
float64 (9 bytes a value with the missing-key mask); any other value (a string) keeps its
column as Python objects.
"""

from __future__ import annotations

from array import array
from collections.abc import Iterator, Mapping
from typing import Any


class RowStore:
    """A list of ``{column: value}`` rows kept column by column (module doc)."""

    def __init__(self, rows: Any = ()) -> None:
        self._n = 0
        self._values: dict[str, array | list] = {}  # column -> value per row
        self._has: dict[str, array] = {}  # column -> 1 where the row has the key
        for row in rows:
            self.append(row)

    def append(self, row: Mapping[str, Any]) -> None:
        """Add one row (any mapping of column -> value)."""
        for key, value in row.items():
            if key not in self._values:  # a new column: missing in every earlier row
                self._values[key] = array("d", bytes(8 * self._n))
                self._has[key] = array("B", bytes(self._n))
            col = self._values[key]
            if isinstance(col, array) and not _is_number(value):
                col = self._values[key] = list(col)  # an object column from now on
            col.append(float(value) if isinstance(col, array) else value)
        for key, col in self._values.items():
            if len(col) == self._n:  # the row lacks this column
                col.append(0.0 if isinstance(col, array) else None)
                self._has[key].append(0)
            else:
                self._has[key].append(1)
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def _row(self, i: int) -> dict[str, Any]:
        return {k: col[i] for k, col in self._values.items() if self._has[k][i]}

    def __getitem__(self, i: int | slice) -> dict[str, Any] | list[dict[str, Any]]:
        if isinstance(i, slice):
            return [self._row(k) for k in range(*i.indices(self._n))]
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(i)
        return self._row(i)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for i in range(self._n):
            yield self._row(i)

    def keys(self) -> list[str]:
        """Every column any row has, in the order they first appeared."""
        return list(self._values)

    def column(self, key: str) -> list[Any]:
        """The values of ``key`` in the rows that have it, in row order."""
        has, col = self._has.get(key), self._values.get(key)
        if col is None:
            return []
        return [v for v, h in zip(col, has, strict=True) if h]

    def __eq__(self, other: object) -> bool:
        try:
            return list(self) == list(other)  # type: ignore[call-overload]
        except TypeError:
            return NotImplemented

    def __repr__(self) -> str:
        return f"RowStore({self._n} rows, {len(self._values)} columns)"


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) or \
        type(value).__module__ == "numpy" and hasattr(value, "dtype") and \
        value.dtype.kind in "fiu"
