"""Statements compiled once per dialect and run through the driver: a day write's own
statements (decision 0008).

On every call ``Connection.execute`` walks a statement to compute its cache key, looks its
compiled form up, builds an execution context that converts each parameter, and wraps the rows
in a typed result. For the wide statements of the recommendation path (a union of twelve
columns, a seventeen-column ``INSERT ... SELECT``) that cost more than the database's own work.
A :class:`Prepared` statement compiles once per dialect and keeps its parameters' bind
processors and its columns' result processors, so a call converts the values, runs the SQL with
``Connection.exec_driver_sql`` (SQLAlchemy's connection, events and error wrapping, without the
statement machinery) and converts the rows back.

Expanding ``IN`` parameters are not supported (their SQL depends on the values): give each
element its own parameter.
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Callable, Mapping, Sequence
from typing import Any, cast

from sqlalchemy import Connection
from sqlalchemy.engine import Dialect
from sqlalchemy.sql.compiler import SQLCompiler
from sqlalchemy.sql.elements import ClauseElement, ColumnElement


class _Compiled:
    """One statement's SQL for one dialect, with its parameter order and converters."""

    def __init__(
        self, stmt: ClauseElement, dialect: Dialect, columns: Sequence[ColumnElement[Any]]
    ) -> None:
        compiled = cast(SQLCompiler, stmt.compile(dialect=dialect))
        if "POSTCOMPILE" in compiled.string:
            raise ValueError("expanding IN parameters cannot be prepared")
        self.sql = compiled.string
        self.construct = compiled.construct_params
        self.names = list(compiled.positiontup or ()) if compiled.positional else None
        self.bind: dict[str, Callable[[Any], Any]] = {}
        for name, param in compiled.binds.items():
            processor = param.type.dialect_impl(dialect).bind_processor(dialect)
            if processor is not None:
                self.bind[name] = processor
        self.dialect = dialect
        self.columns = columns
        self.result: list[tuple[int, Any]] | None = None  # on the first rows

    def result_processors(self, description: Sequence[Any]) -> list[tuple[int, Any]]:
        """The columns' converters, given the driver's description of a result (the type codes
        some converters depend on), computed once."""
        if self.result is None:
            found: list[tuple[int, Any]] = []
            for i, column in enumerate(self.columns):
                impl = column.type.dialect_impl(self.dialect)
                processor = impl.result_processor(self.dialect, description[i][1])
                if processor is not None:
                    found.append((i, processor))
            self.result = found
        return self.result

    def parameters(self, values: Mapping[str, Any]) -> tuple[Any, ...] | dict[str, Any]:
        # every bind, the literals' values included (a fresh dict)
        params = cast(dict[str, Any], self.construct(values))
        for name, processor in self.bind.items():
            params[name] = processor(params[name])
        if self.names is None:
            return params
        return tuple(params[name] for name in self.names)


class Prepared:
    """A statement prepared per dialect on first use; see the module docstring.

    ``columns`` are the result's columns (a select's ``selected_columns`` by default); rows come
    back as named tuples with those columns' keys, converted as SQLAlchemy would convert them.
    """

    def __init__(
        self, stmt: ClauseElement, columns: Sequence[ColumnElement[Any]] | None = None
    ) -> None:
        self.stmt = stmt
        if columns is None:
            columns = list(getattr(stmt, "selected_columns", ()))
        self.columns = list(columns)
        keys = [c.key or f"c{i}" for i, c in enumerate(self.columns)]
        self.row: Any = namedtuple("Row", keys)  # type: ignore[misc]
        self._by_dialect: dict[str, _Compiled] = {}

    def _compiled(self, connection: Connection) -> _Compiled:
        dialect = connection.dialect
        found = self._by_dialect.get(dialect.name)
        if found is None:
            found = self._by_dialect[dialect.name] = _Compiled(self.stmt, dialect, self.columns)
        return found

    def rows(self, connection: Connection, values: Mapping[str, Any]) -> list[Any]:
        """Run with ``values`` (bind name -> value); the result's rows, converted."""
        c = self._compiled(connection)
        result = connection.exec_driver_sql(c.sql, c.parameters(values))
        processors = c.result
        if processors is None:  # the driver builds its description anew on each access
            processors = c.result_processors(result.cursor.description)
        raw = result.fetchall()
        if not processors:
            return [self.row._make(r) for r in raw]
        out = []
        for r in raw:
            row = list(r)
            for i, processor in processors:
                row[i] = processor(row[i])
            out.append(self.row._make(row))
        return out

    def scalar(self, connection: Connection, values: Mapping[str, Any]) -> Any:
        """The first column of the first row, or None without rows."""
        found = self.rows(connection, values)
        return found[0][0] if found else None

    def execute(self, connection: Connection, values: Mapping[str, Any]) -> None:
        """Run once with ``values`` (no result)."""
        c = self._compiled(connection)
        connection.exec_driver_sql(c.sql, c.parameters(values))

    def execute_many(self, connection: Connection, rows: Sequence[Mapping[str, Any]]) -> None:
        """Run once per parameter set, as one ``executemany`` (no result)."""
        c = self._compiled(connection)
        connection.exec_driver_sql(c.sql, [c.parameters(r) for r in rows])
