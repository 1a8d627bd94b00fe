"""The base of the errors that carry their parts as attributes (file, line, key, problem ...)."""

from __future__ import annotations


class PartsError(ValueError):
    """A ValueError built from named parts, kept as attributes of the same names (``_parts``, in
    the constructor's order), so that it pickles by them: raised in a worker process (``layers
    experiment --jobs``, the solvers' pools) it crosses to the parent intact."""

    _parts: tuple[str, ...] = ()

    def __reduce__(self):
        return (type(self), tuple(getattr(self, name) for name in self._parts))
