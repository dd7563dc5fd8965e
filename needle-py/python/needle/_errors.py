"""The exceptions needle raises (every typed error of the Rust library is one of them)."""


class NeedleError(Exception):
    """A typed error of needle's solvers.

    ``kind`` names the Rust error variant (``InvalidArgument``, ``InvalidWeight``,
    ``NamesMismatch``, ``Diverged``, ...), so that a caller can tell them apart.
    """

    def __init__(self, message: str, kind: str = ""):
        super().__init__(message)
        self.kind = kind


class ModelError(NeedleError):
    """A mistake in a model's or cost's text: where it is and what is wrong.

    ``line`` and ``column`` count from 1 in the text (for a model built from parts, in
    the expression ``location`` names, e.g. ``"drift of omega"``); ``text`` is the
    offending text; ``errors`` lists every mistake found as (message, line, column,
    text, location).
    """

    def __init__(self, message, line=0, column=0, text="", location="", errors=()):
        super().__init__(message, "ModelError")
        self.line = line
        self.column = column
        self.text = text
        self.location = location
        self.errors = list(errors)

    def __reduce__(self):
        return (type(self), (str(self), self.line, self.column, self.text, self.location, self.errors))
