"""The errors nrp reports: one base, :class:`NrpError`, carrying what is wrong and where.

Every error a user can meet is an :class:`NrpError` (or a subclass) with a ``message``
and, where it has one, a ``place`` (a path into a document such as
``states[3].supporter``, a parameter such as ``hang/search.vel``), a ``source`` (a file
name, ``"trace"``, ``"body"``) and a ``line`` and ``column``. ``str()`` joins what is set:

>>> str(NrpError("states[3].supporter", "unknown id 'Basket_9'", "demo.json"))
"demo.json: states[3].supporter: unknown id 'Basket_9'"
>>> str(InputError("", "not valid UTF-8", "upload", line=1, column=7))
'upload:1:7: not valid UTF-8'

The boundaries (the command line, the HTTP service, batch conversion) tell errors apart
by class, never by name: :class:`InputError` (a bad trace, program, scene or request: the
user can fix it; HTTP 422, exit status 2), :class:`Unavailable` (try again later; HTTP
503), any other :class:`NrpError` (nrp could not do it; HTTP 500). ``InputError`` is also
a ``ValueError``, as the errors it replaced were. Errors pickle with their attributes, so a
worker process can hand one to its parent, which tells it apart by class as well.
"""

from __future__ import annotations

__all__ = ["InputError", "NrpError", "Unavailable"]


class NrpError(Exception):
    """An error nrp reports: ``[source[:line:column]: ][place: ]message``."""

    def __init__(self, place: str = "", message: str = "", source: str | None = None,
                 line: int | None = None, column: int | None = None) -> None:
        super().__init__(place, message, source, line, column)
        self.place, self.message = place, message
        self.source, self.line, self.column = source, line, column

    def __str__(self) -> str:
        where = ":".join(str(part) for part in (self.source, self.line, self.column) if part is not None)
        return ": ".join(part for part in (where, self.place, self.message) if part)

    def __reduce__(self):  # pickled as its attributes, whatever a subclass's constructor takes
        return (_rebuilt, (type(self), self.args, self.__dict__))

    def to_json(self) -> dict[str, object]:
        """``{"type": <class name>, "message": str(self), "place": ...}`` for reports and answers."""
        out: dict[str, object] = {"type": type(self).__name__, "message": str(self)}
        if self.place:
            out["place"] = self.place
        return out


def _rebuilt(cls: type[NrpError], args: tuple, state: dict) -> NrpError:
    error = cls.__new__(cls)
    Exception.__init__(error, *args)
    error.__dict__.update(state)
    return error


class InputError(NrpError, ValueError):
    """Bad input (a trace, program, scene, option or request) that its author can fix."""


class Unavailable(NrpError):
    """A part of nrp cannot answer now (busy, restarting, stopped): try again later."""
